"""Steps the backend GUI tests share (imported by the test modules beside it)."""

from __future__ import annotations

from typing import Any


def collect_and_train(app: Any) -> None:
    """Press "Collect learning images", then "Train", on an ``app.gui.App``; no errors."""
    assert app.on_collect()
    assert app.wait_idle(60)
    assert app.on_train()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
