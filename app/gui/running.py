"""The acting side of the viewer: positioning, the batch of trials, tracking, scripts.

:class:`RunFeatures` is a part of :class:`app.gui.app.App` (mixed into it),
as :class:`app.gui.learning.LearnFeatures` is: handlers read the controls and
submit a job; jobs call :mod:`app.experiments` on the worker thread.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from .learnability_view import report_picture
from .plots import TrackHistory, histogram_marked
from .rates import RateMeter
from .scene_view import ViewFrame
from .status import (
    DOF_INDEX,
    batch_summary,
    insert_status,
    position_status,
    short,
    track_done_status,
    track_step_status,
)
from .widgets import DISP_LABELS, Controls, trials_label

__all__ = ["RunFeatures"]

GUI_CLEARANCE_M = 1e-4  # the "Insert" button's clearance: the paper's peg, 0.1 mm


class _ObservedWorld:
    """The worker's world, seen through the experiment: each move and image is also drawn.

    ``run_trial`` teleports the robot; this wrapper animates each move for the
    viewer (joint interpolation, ``animate_s`` per move) and publishes every
    image the experiment takes. It changes nothing the experiment sees.
    """

    def __init__(self, world: Any, app: Any, animate_s: float) -> None:
        self._world = world
        self._app = app
        self._animate_s = animate_s

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)

    def move_to(self, q: Any, **kwargs: Any) -> None:
        before = self._world.joint_positions()
        self._world.move_to(q, **kwargs)
        after = self._world.joint_positions()
        self._app.animate_joints(before, after, self._animate_s)

    def window(self) -> NDArray[np.uint8]:
        image = self._world.window()
        self._app._publish_world(self._world, window=image, capture_rgb=False)
        return image


class RunFeatures:
    """ "Position", "Run N trials", "Start tracking" / "Stop tracking", scripted runs."""

    # The app's, shared with this part (see App).
    _lock: threading.RLock
    state: Any
    world: Any
    options: Any
    server: Any
    runner: Any
    controls: Controls
    history: TrackHistory
    view: Any
    scene_view: Any
    _submit: Any
    _status: Any
    _notify: Any
    _progress_fn: Any
    _publish_world: Any
    _job_load_scene: Any
    _world_fits: Any
    show: Any

    @property
    def realtime(self) -> bool:
        """The "Real time" box: tracking (the viewer's own, a script's) paced to the wall clock."""
        return bool(self.controls.realtime_check.value)

    # --------------------------------------------------------------------------- positioning
    def on_position(self) -> bool:
        """ "Position": displace the robot, locate the image, move by minus the estimate."""
        with self._lock:
            loaded = self.state.loaded
            index = self.state.trial_index
            self.state.trial_index += 1
        if loaded is None:
            self._notify("No model", "Train or load a model first.", error=True)
            return False
        q_start = None
        if not self.controls.random_check.value:
            # the engine's full pose: (x, y, z, theta), or all seven DOFs on the arm
            q_start = np.zeros(4 if all(DOF_INDEX[d] < 4 for d in loaded.config.dofs) else 7)
            for d, h in self.controls.disp_sliders.items():
                if d in loaded.config.dofs:
                    q_start[DOF_INDEX[d]] = float(h.value) * DISP_LABELS[d][1]
        robust = bool(self.controls.robust_check.value)
        return self._submit(
            "Position",
            lambda c: self._job_position(loaded, index, q_start, c, robust),
            phase="positioning",
        )

    def _job_position(
        self,
        loaded: Any,
        index: int,
        q_start: NDArray[np.float64] | None,
        cancel: threading.Event,
        robust: bool = False,
    ) -> None:
        from app.experiments.config import PositionConfig
        from app.experiments.positioning import run_trial

        if not self._world_fits(loaded.config):
            self._job_load_scene(cancel, loaded.config)
        pcfg = PositionConfig(trials=1, seed=self.options.seed, workers=1, robust=robust)
        self.last_position_config = pcfg
        observed = _ObservedWorld(self.world, self, animate_s=0.6)
        rec = run_trial(observed, loaded.model, loaded.config, pcfg, index, q_start=q_start)
        self._publish_world(self.world, capture_rgb=True)
        self._status(position_status(rec, loaded.config.dofs))

    # --------------------------------------------------------------------------- insertion
    def on_insert(self) -> bool:
        """ "Insert": from where the hand is, the taught approach and the insertion in physics."""
        with self._lock:
            loaded = self.state.loaded
        if loaded is None:
            self._notify("No model", "Train or load a model first.", error=True)
            return False
        return self._submit("Insert", lambda c: self._job_insert(c), phase="positioning")

    def _job_insert(self, cancel: threading.Event) -> None:
        from app.experiments.insertion import Inserter
        from rig.frames import pose_from_matrix, xyzw_to_wxyz

        world = self.world
        ins = getattr(self, "_inserter", None)
        if ins is None or ins.world is not world:
            if ins is not None:
                ins.close()
            ins = self._inserter = Inserter(world)
        T_tip = ins.tip_pose()
        result = ins.insert(GUI_CLEARANCE_M)
        task = ins.cell(GUI_CLEARANCE_M).task
        # the part replayed along its simulated descent (its frame at its centre)
        centre = T_tip[:3, 3] + T_tip[:3, :3] @ [0.0, 0.0, task.part_height_m / 2]
        _, xyzw = pose_from_matrix(T_tip)
        pose = {"position": tuple(centre), "wxyz": tuple(xyzw_to_wxyz(xyzw))}
        colour = (214, 140, 48)
        if task.shape == "cylinder":
            node = self.server.scene.add_cylinder("/rig/insert/part", radius=task.part_m[0],
                                                  height=task.part_height_m, color=colour,
                                                  **pose)  # fmt: skip
        else:
            dims = (2 * task.part_m[0], 2 * task.part_m[1], task.part_height_m)
            node = self.server.scene.add_box("/rig/insert/part", dimensions=dims, color=colour,
                                             **pose)  # fmt: skip
        t_prev = 0.0
        for t, s in zip(result.times_s, result.descent_m, strict=True):
            if cancel.is_set():
                break
            time.sleep(max(0.0, t - t_prev))  # at the simulated pace
            t_prev = t
            node.position = tuple(centre - np.array([0.0, 0.0, s]))
        self._status(insert_status(result, task, GUI_CLEARANCE_M))

    def on_batch(self) -> bool:
        """ "Run N trials": the paper's positioning batch; then the histogram and summary."""
        with self._lock:
            loaded = self.state.loaded
        if loaded is None:
            self._notify("No model", "Train or load a model first.", error=True)
            return False
        n = int(self.controls.trials_number.value)
        robust = bool(self.controls.robust_check.value)
        return self._submit(
            trials_label(n), lambda c: self._job_batch(loaded, n, c, robust), phase="batch"
        )

    def _job_batch(
        self, loaded: Any, n: int, cancel: threading.Event, robust: bool = False
    ) -> None:
        from app.experiments.config import PositionConfig
        from app.experiments.positioning import position

        pcfg = PositionConfig(
            trials=n, seed=self.options.seed, workers=self.options.workers, robust=robust
        )
        self.last_position_config = pcfg
        result = position(loaded, pcfg, progress=self._progress_fn("Trials"), cancel=cancel)
        report = result.to_json()
        with self._lock:
            self.state.batch_json = report
        errs = result.translation_errors_mm
        if errs.size:
            self.controls.hist_plot.data = histogram_marked(errs, bins=30)
        learned = loaded.model.metadata.get("learnability")
        if learned:  # the bound beside the batch's predicted and measured std
            self.controls.learnability_image.image = report_picture(learned, loaded.config, report)
        text = batch_summary(report)
        self.controls.summary_md.content = text
        self._status(text)

    # --------------------------------------------------------------------------- tracking
    def on_start_tracking(self) -> bool:
        """ "Start tracking": follow the object on the turntable until "Stop tracking"."""
        with self._lock:
            loaded = self.state.loaded
        if loaded is None:
            self._notify("No model", "Train or load a model first.", error=True)
            return False
        speed = float(self.controls.speed_slider.value) * 1e-2
        robust = bool(self.controls.robust_check.value)
        return self._submit(
            "Tracking", lambda c: self._job_track(loaded, speed, c, robust), phase="tracking"
        )

    def on_stop_tracking(self) -> bool:
        """ "Stop tracking"."""
        with self._lock:
            tracking = self.state.phase == "tracking"
        return tracking and self.runner.cancel()

    def _job_track(
        self, loaded: Any, speed_m_s: float, cancel: threading.Event, robust: bool = False
    ) -> None:
        from app.experiments.config import TrackConfig
        from app.experiments.events import Cancelled
        from app.experiments.tracking import track, turntable_radius_m

        if not self._world_fits(loaded.config):
            self._job_load_scene(cancel, loaded.config)
        world = self.world
        # As in the paper: the turntable turns the object through 90 deg (then it would
        # leave the arm's reach), unless stopped sooner.
        radius = turntable_radius_m(world)
        arc_s = (math.pi / 2 * radius) / speed_m_s if speed_m_s > 0 else math.inf
        duration = min(self.options.track_duration_s, arc_s)
        tcfg = TrackConfig(
            speed_m_s=speed_m_s, duration_s=duration, seed=self.options.seed, robust=robust
        )
        self.last_track_config = tcfg
        self.history.clear()
        rate = RateMeter()
        self.loop_rate = rate
        clients = self.server.get_clients
        realtime = self.realtime
        wall0: list[float] = []
        view_period = 1.0 / max(1.0, self.options.view_hz)
        next_view = [0.0]

        def on_step(step: Any) -> None:
            rate.tick()
            if realtime:
                # Viewer pacing only (simulated time at wall-clock speed); off for measurements.
                if not wall0:
                    wall0.append(time.perf_counter() - step.t_s)
                lag = wall0[0] + step.t_s - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
            self.history.append(step.t_s, step.desired, step.actual, step.error_m)
            self.view.plot_dirty.set()
            status = track_step_status(step, rate.hz)
            now = time.perf_counter()
            # Hand a frame over only as often as the viewer draws, and only if someone looks.
            if now >= next_view[0] and clients():
                next_view[0] = now + view_period
                self.show(ViewFrame.of_world(world, step.window), model=loaded.model, status=status)

        try:
            result = track(loaded, tcfg, on_step=on_step, cancel=cancel, world=world)
            self._status(track_done_status(result.to_json(), rate.hz))
        except Cancelled:
            self._status(f"Tracking stopped after {rate.n} frames · loop {rate.hz:.1f} Hz")
        with self._lock:
            self.state.loop_hz = rate.hz
        if self.world is not None:
            self._publish_world(self.world, capture_rgb=True)

    # --------------------------------------------------------------------------- script
    def play_script(self, path: str) -> bool:
        """Play a scripted run (``eigenservo run`` TOML) on the worker, with progress."""

        def job(cancel: threading.Event) -> None:
            from app.experiments.script import run_script

            from .script_view import ScriptMirror

            # Browsers watch it in 3-D: the engine's steps replayed in the viewer's world.
            mirror = ScriptMirror(cast(Any, self), path, cancel)  # an App: a ViewerHost
            self.script_mirror = mirror

            def on_result(summary: Any) -> None:
                self.controls.summary_md.content = f"Script step done: `{short(summary)}`"
                mirror.on_result(summary)

            result = run_script(
                path,
                progress=self._progress_fn("Script"),
                cancel=cancel,
                on_step=mirror.on_step,
                on_result=on_result,
            )
            if self.world is not None:
                self._publish_world(self.world, capture_rgb=True)
            self._status(f"Script `{path}` finished: results in `{result.folder.path}`")

        return self._submit(f"Run {Path(path).name}", job, phase="batch")
