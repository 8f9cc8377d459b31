"""``eigenservo serve --run``: a viewer watching a scripted run sees it in 3-D.

A real viser server, the real rig and engine, and a real websocket client
(:mod:`app.gui.wsclient`, in its own process) so that the server has a
viewer to draw for. Ground truth: the engine's own steps.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from gui_harness import socket_script

SCRIPT = socket_script(
    "gui-watch",
    track_s=1.0,
    extra="""
[[steps]]
kind = "position"
trials = 3
mode = "closed_loop"
workers = 1
""",
)


def _drawn_spy(app: Any) -> dict[str, list[Any]]:
    """Record what the view thread hands to the 3-D scene."""
    seen: dict[str, list[Any]] = {"frames": [], "projections": []}
    view = app.scene_view
    update, project = view.update, view.set_projection

    def spy_update(frame: Any, **kw: Any) -> None:
        seen["frames"].append(frame)
        update(frame, **kw)

    def spy_project(f: Any) -> None:
        seen["projections"].append(np.array(view.eigen.marker.position))
        project(f)

    view.update = spy_update  # type: ignore[method-assign]
    view.set_projection = spy_project  # type: ignore[method-assign]
    return seen


def test_a_watched_script_moves_the_robot_turntable_and_marker(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from app.gui.app import App, GuiOptions
    from app.gui.browser import free_port
    from app.gui.script_view import ScriptMirror
    from app.gui.wsclient import spawn

    monkeypatch.chdir(tmp_path)  # the run folder goes under ./runs
    script = tmp_path / "watch.toml"
    script.write_text(SCRIPT)
    mirrored: list[tuple[Any, np.ndarray, np.ndarray]] = []
    on_step = ScriptMirror.on_step

    def spy(self: ScriptMirror, step: Any) -> None:
        n = self.n_shown
        on_step(self, step)
        if self.n_shown > n:  # handed to the viewer: the viewer's world then
            mirrored.append((step, self._app.world.hand_q(), self._app.world.target_q()))

    monkeypatch.setattr(ScriptMirror, "on_step", spy)
    # (t_s, the wall clock when the pacing released the frame, the step's wall origin)
    paced: list[tuple[float, float, float]] = []
    pace = ScriptMirror._pace

    def pace_spy(self: ScriptMirror, t_s: float) -> None:
        pace(self, t_s)
        assert self._wall0 is not None
        paced.append((t_s, time.perf_counter(), self._wall0[1]))

    monkeypatch.setattr(ScriptMirror, "_pace", pace_spy)
    app = App(GuiOptions(scene="pcb", workers=1, view_hz=30.0), port=free_port())
    client = None
    try:
        assert app.wait_idle(60)
        client = spawn(f"ws://127.0.0.1:{app.port}")
        deadline = time.monotonic() + 30
        while not app.server.get_clients():
            assert time.monotonic() < deadline, "the websocket client never counted as connected"
            time.sleep(0.05)
        seen = _drawn_spy(app)
        assert app.play_script(str(script))
        assert app.wait_idle(300)
        assert not app.state.errors, app.state.errors
        mirror = app.script_mirror
        assert mirror.models_shown == ["socket"], "the learned model's scene and manifold"
        assert app.world.config.scene == "socket" and app.state.loaded is not None
        assert app.scene_view.eigen_view is not None
        tracks = [m for m in mirrored if hasattr(m[0], "desired")]
        trials = [m for m in mirrored if not hasattr(m[0], "desired")]
        assert len(tracks) >= 3 and len(trials) >= 1, (len(tracks), len(trials))
        # "Real time" is ticked (the default): the track was paced to the wall clock, so no
        # frame was released before its simulated time since the step's first frame (a
        # lower bound, so the times of the draws after the pacing do not enter it; the
        # wait may end a microsecond early on the clock's rounding)
        sim = paced[-1][0] - paced[0][0]
        assert len(paced) >= 3 and sim > 0.5, (len(paced), sim)
        late = [wall - (origin + t) for t, wall, origin in paced]
        assert min(late) >= -1e-4, min(late)
        # The viewer's world took the engine's state: turntable exactly, hand within the
        # rig's repeatability.
        for step, hand, target in tracks:
            np.testing.assert_allclose(target[[0, 1, 3]], step.desired, atol=1e-9)
            np.testing.assert_allclose(hand[[0, 1, 3]], step.actual, atol=2e-4)
        for step, hand, _ in trials:
            np.testing.assert_allclose(hand, step.q_after, atol=2e-4)
        # ... and the 3-D scene drew it: the object turned, the robot moved, the marker moved.
        script_frames = [f for f in seen["frames"] if f.object_pose is not None]
        angles = {
            round(float(f.desired_pose[3]), 4) for f in script_frames if f.desired_pose is not None
        }
        assert len(angles) >= 3, f"the turntable did not turn in the viewer: {angles}"
        joints = {tuple(round(v, 5) for v in f.joints.values()) for f in script_frames}
        assert len(joints) >= 3, "the robot did not move in the viewer"
        marks = np.array(seen["projections"])
        assert len(marks) >= 3 and np.ptp(marks, axis=0).max() > 1e-4, "marker never moved"
        assert "finished" in app.controls.status_md.content
    finally:
        if client is not None:
            client.terminate()
            client.communicate(timeout=20)
        app.stop()
