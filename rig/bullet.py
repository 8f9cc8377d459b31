"""pybullet, imported without the build-time banner its C module prints on stderr.

Every command that touches the rig would otherwise start with
``pybullet build time: ...`` on stderr (once per worker process, too), which
buries a one-line error message under noise.
"""

from __future__ import annotations

import contextlib
import os
import sys
from types import ModuleType

__all__ = ["pybullet"]


def _import_quietly() -> ModuleType:
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # no real stderr (captured, closed)
        import pybullet as module

        return module
    sys.stderr.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
            with contextlib.suppress(Exception):
                import pybullet as module
    finally:
        os.dup2(saved, fd)
        os.close(saved)
    import pybullet as module  # cached if the quiet import worked; raises if it did not

    return module


pybullet = _import_quietly()
