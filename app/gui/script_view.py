"""Watching a scripted run (``eigenservo serve --run EXPERIMENT.toml``) in the 3-D viewer.

The script runs on the experiment engine in its own rig worlds (and, for the
batch of trials, in worker processes), which the viewer cannot see. The
engine reports each positioning step (:class:`TrialStep`) and each tracking
frame (:class:`TrackStep`) through ``on_step``; :class:`ScriptMirror` replays
those states in the viewer's own world of the same scene (worker thread):

* tracking frame: the turntable at the frame's angle (``desired`` theta) and
  the hand at ``actual``; the frame's own window is shown and projected;
* positioning step: the hand at the displacement after the move
  (``q_after``); the window is rendered there;
* after a learn step (and at the first step that uses another model): the
  model's scene is loaded and its manifold drawn.

It hands over at most ``view_hz`` frames a second and only while a browser
looks, so an unwatched script runs at full speed. While one looks and the
viewer's "Real time" box is ticked, a tracking step is paced to the wall clock
as the viewer's own tracking is: unpaced, a short track is over in a fraction
of a second, a handful of frames no one can follow. The pacing only waits; the
simulated run and its results are the same either way.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .scene_view import ViewFrame

__all__ = ["ScriptMirror", "ViewerHost"]


class ViewerHost(Protocol):
    """What the mirror needs of the viewer (:class:`app.gui.app.App` is one)."""

    world: Any  # the viewer's rig world (worker thread)

    @property
    def view_hz(self) -> float: ...

    @property
    def realtime(self) -> bool: ...

    def has_viewers(self) -> bool: ...

    def show(self, frame: ViewFrame, *, model: Any = None, status: str | None = None) -> None: ...

    def adopt_model(self, loaded: Any, cancel: Any) -> None: ...


class ScriptMirror:
    """``on_step`` / ``on_result`` of :func:`app.experiments.script.run_script` for the viewer.

    Parameters
    ----------
    app : ViewerHost
        The viewer (its world and :meth:`ViewerHost.show` are used on the worker thread).
    path : str or Path
        The script (its steps tell which model each step uses).
    cancel : threading.Event
        The job's cancel flag (passed to scene loads).

    Attributes
    ----------
    n_shown : int
        Frames handed to the viewer.
    models_shown : list of str
        Scene of each model adopted (its manifold drawn), in order.
    """

    def __init__(self, app: ViewerHost, path: str | Path, cancel: Any) -> None:
        from app.experiments.script import load_script

        self._app = app
        self._cancel = cancel
        self._base = Path(path).parent
        self._steps: list[dict[str, Any]] = list(load_script(path)["steps"])
        self._index = 0  # the step running now (0-based)
        self._learned: dict[str, Path] = {}  # learn step name -> its model file
        self._last_learned: Path | None = None
        self._prepared = -1  # the step whose model is shown
        self._loaded: Any = None
        self._next = 0.0
        self._wall0: tuple[int, float] | None = None  # (step index, wall time at t = 0)
        self.n_shown = 0
        self.models_shown: list[str] = []

    # ---- engine callbacks (worker thread) -------------------------------------------
    def on_result(self, summary: dict[str, Any]) -> None:
        """A step finished: after a learn step, show its scene and manifold."""
        st = self._steps[self._index] if self._index < len(self._steps) else {}
        if summary.get("kind") == "learn" and summary.get("model"):
            model = Path(str(summary["model"]))
            self._learned[str(st.get("name", summary.get("name")))] = model
            self._last_learned = model
            self._adopt(model)
        self._index += 1

    def on_step(self, step: Any) -> None:
        """A positioning step or tracking frame: mirror it in the viewer's world."""
        app = self._app
        if not app.has_viewers():
            return
        if self._prepared != self._index:  # before the pacing starts its clock
            self._prepared = self._index
            model = self._model_of(self._index)
            if model is not None:
                self._adopt(model)
        if hasattr(step, "desired") and app.realtime:
            self._pace(float(step.t_s))
        now = time.perf_counter()
        if now < self._next:
            return
        self._next = now + 1.0 / max(1.0, app.view_hz)
        world = app.world
        if world is None or self._loaded is None:
            return
        import rig

        try:
            if hasattr(step, "desired"):  # TrackStep
                world.set_turntable_angle(float(step.desired[2]))
                a = np.asarray(step.actual, dtype=np.float64)
                world.move_to(np.array([a[0], a[1], 0.0, a[2]]), teleport=True)
                window = step.window
                status = (
                    f"Script step {self._index + 1} (track): t = {step.t_s:.2f} s · "
                    f"d = {step.distance:.4g} · error {step.error_m * 1e3:.3f} mm"
                    f"{' · **LOST**' if step.lost else ''}"
                )
            else:  # TrialStep
                world.set_turntable_angle(0.0)
                world.move_to(np.asarray(step.q_after, dtype=np.float64), teleport=True)
                window = world.window()
                err = float(np.linalg.norm(np.asarray(step.q_after)[:3])) * 1e3
                status = (
                    f"Script step {self._index + 1} (position): trial {step.trial + 1}, "
                    f"move {step.iteration + 1} · d = {step.distance:.4g} · "
                    f"{'in range' if step.in_range else 'out of range'} · error {err:.3f} mm"
                )
        except (rig.Unreachable, ValueError):
            return  # a state the viewer's arm cannot take: skip the frame
        app.show(ViewFrame.of_world(world, window), model=self._loaded.model, status=status)
        self.n_shown += 1

    # ---- helpers ------------------------------------------------------------------------
    def _pace(self, t_s: float) -> None:
        """Wait until the wall clock has gone ``t_s`` since this step's first frame."""
        if self._wall0 is None or self._wall0[0] != self._index:
            self._wall0 = (self._index, time.perf_counter() - t_s)
        lag = self._wall0[1] + t_s - time.perf_counter()
        if lag > 0:
            self._cancel.wait(lag)  # a cancelled job does not sit out the wait

    def _model_of(self, index: int) -> Path | None:
        if index >= len(self._steps):
            return None
        st = self._steps[index]
        if st.get("kind") not in ("position", "track"):
            return None
        ref = st.get("model")
        if ref is None:
            return self._last_learned
        if str(ref) in self._learned:
            return self._learned[str(ref)]
        p = Path(str(ref))
        return p if p.is_absolute() else self._base / p

    def _adopt(self, model_path: Path) -> None:
        """Load the model, its scene in the viewer's world, and draw its manifold."""
        from app.experiments.learning import load_model

        app = self._app
        if self._loaded is not None and self._loaded.path == model_path:
            return
        loaded = load_model(model_path)
        app.adopt_model(loaded, self._cancel)
        self._loaded = loaded
        self.models_shown.append(loaded.config.scene)
