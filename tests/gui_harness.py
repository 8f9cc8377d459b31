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


def socket_script(name: str, *, track_s: float, speed: str = "2cm/s", extra: str = "") -> str:
    """A scripted run (``eigenservo run`` TOML): learn a tiny socket model, track it for
    ``track_s`` simulated seconds at ``speed``, then the steps in ``extra``."""
    return f"""
name = "{name}"

[[steps]]
kind = "learn"
name = "sock"
scene = "socket"
dofs = "x,y,theta"
range = "5mm,5mm,5deg"
grid = "3,3,3"
window = 32
dims = 3
workers = 1

[[steps]]
kind = "track"
model = "sock"
speed = "{speed}"
duration = "{track_s:g}s"
{extra}"""
