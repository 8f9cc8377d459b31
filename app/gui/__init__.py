"""app.gui: the browser viewer (viser) — a thin face of :mod:`app.experiments`.

``App(GuiOptions(...), host=..., port=...)`` starts the server with the
default scene loaded; ``eigenservo serve`` (:mod:`app.gui.server`) is its
command line. Importing this package does not import viser; ``App`` does.
"""

from __future__ import annotations

from typing import Any

__all__ = ["App", "GuiOptions"]


def __getattr__(name: str) -> Any:
    if name in ("App", "GuiOptions"):
        from . import app

        return getattr(app, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
