"""The viewer application: one viser server, the shared state, one worker thread.

Threads
-------
* viser's own threads run the GUI callbacks; a callback only reads controls
  and :meth:`JobRunner.submit`\\ s a job, so it never blocks the page.
* the **worker** thread (:class:`JobRunner`) owns the rig's ``World`` (a
  pybullet client belongs to its thread) and runs the experiment functions of
  :mod:`app.experiments`, one job at a time, with the same configs the CLI
  builds. It hands what the viewer should draw to a :class:`LatestSlot`
  (O(1), a newer frame replaces an older one), so the control loop never
  waits on the GUI.
* the **view** thread takes the newest frame from the slot and updates the
  viser handles (images are encoded there), at most ``view_hz`` times a
  second; with no browser connected it skips the images altogether.

The GUI holds no experiment logic: collecting, training, positioning, the
batch of trials and tracking are calls into :mod:`app.experiments`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .access import AccessPolicy, start_viser
from .files import DEFAULT_FOLDER, MODEL_SUFFIXES, FileRefused, FilesFolder
from .jobs import Job, JobRunner
from .manifold_view import EigenView, manifold_geometry
from .plots import TRACK_SERIES, TrackHistory, histogram_steps, spectrum_series
from .scene_view import EIGEN_ORIGIN, EIGEN_SIZE_M, SceneView, ViewFrame
from .slots import LatestSlot
from .state import BUTTONS, Availability, Phase, Snapshot, availability
from .uploads import check_uploaded_mesh

__all__ = ["App", "GuiOptions", "LiveFrame", "check_uploaded_mesh"]

log = logging.getLogger(__name__)

DOF_LABELS = {
    "x": ("x range (± mm)", 1e-3),
    "y": ("y range (± mm)", 1e-3),
    "z": ("z range (± mm)", 1e-3),
    "theta": ("theta range (± deg)", math.pi / 180),
}
DISP_LABELS = {
    "x": ("Displacement x (mm)", 1e-3),
    "y": ("Displacement y (mm)", 1e-3),
    "theta": ("Displacement theta (deg)", math.pi / 180),
}
DOF_INDEX = {"x": 0, "y": 1, "z": 2, "theta": 3}


@dataclass(frozen=True)
class GuiOptions:
    """Initial settings of the page (the controls start with these).

    Attributes
    ----------
    scene : str
        One of ``rig.SCENES``; loaded at start so the robot is seen at once.
    grid : int or None
        Samples per DOF of the learning grid (None: the scene's paper default).
    window_px, dims : int or None
        Window side [px] and eigenspace dimension (None: paper defaults).
    trials : int
        Trials of the "Run 1000 trials" batch (1000 as in the paper).
    workers : int or None
        Processes for acquisition and the batch (None: the engine's default).
    model_path : str
        Default file name of "Save model" / "Load model" (in ``files_dir``).
    files_dir : str
        The one folder the GUI reads and writes (models, uploaded meshes);
        names typed in the page are names in it, never paths
        (:class:`app.gui.files.FilesFolder`).
    view_hz : float
        Most viewer updates per second (frames in between are dropped): robot,
        camera pose, object, projection marker, status line.
    image_hz : float
        Most image updates per second (live camera, normalised window,
        reconstruction, the frustum's image), the viewer's heaviest elements;
        a job's final frame always shows its images.
    shadows : bool
        Let the 3-D scene's lights cast shadows (off: cheaper for a browser
        that renders WebGL in software).
    track_duration_s : float
        Longest tracking run (simulated seconds) before it stops by itself.
    seed : int
        Seed of the positioning displacements and sensor noise.
    """

    scene: str = "pcb"
    grid: int | None = None
    window_px: int | None = None
    dims: int | None = None
    trials: int = 1000
    workers: int | None = None
    model_path: str = "eigenservo-model.npz"
    files_dir: str = DEFAULT_FOLDER
    view_hz: float = 15.0
    image_hz: float = 7.5
    shadows: bool = False
    track_duration_s: float = 60.0
    seed: int = 0


@dataclass
class LiveFrame:
    """What the worker hands the view thread (newest replaces older)."""

    view: ViewFrame
    model: Any = None  # the eigenspace model the window should be projected with
    status: str | None = None
    rgb_fresh: bool = False
    status_seq: int = -1  # App._status_seq when made; its status shows only if still current


@dataclass
class _State:
    """Mutable shared state, guarded by ``App._lock``."""

    phase: Phase = "starting"
    scene: str = "pcb"
    mesh_path: str | None = None
    images: NDArray[np.uint8] | None = None
    images_config: Any = None  # LearnConfig the images were collected with
    loaded: Any = None  # experiments LoadedModel (model + LearnConfig)
    learn_s: float | None = None
    trial_index: int = 0
    last_status: str = "Starting…"
    loop_hz: float | None = None
    batch_json: dict[str, Any] | None = None
    can_track: bool = False
    errors: list[str] = field(default_factory=list)


class _ObservedWorld:
    """The worker's world, seen through the experiment: each move and image is also drawn.

    ``run_trial`` teleports the robot; this wrapper animates each move for the
    viewer (joint interpolation, ``animate_s`` per move) and publishes every
    image the experiment takes. It changes nothing the experiment sees.
    """

    def __init__(self, world: Any, app: App, animate_s: float) -> None:
        self._world = world
        self._app = app
        self._animate_s = animate_s

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)

    def move_to(self, q: Any, **kwargs: Any) -> None:
        before = self._world.joint_positions()
        self._world.move_to(q, **kwargs)
        after = self._world.joint_positions()
        self._app._animate_joints(before, after, self._animate_s)

    def window(self) -> NDArray[np.uint8]:
        image = self._world.window()
        self._app._publish_world(self._world, window=image, capture_rgb=False)
        return image


class App:
    """The eigenservo viewer: a viser server with the rig, the eigenspace and the controls.

    Parameters
    ----------
    options : GuiOptions
        Initial settings.
    host, port : str, int
        Where viser listens (loopback by default; other addresses only when asked).
    access : AccessPolicy, optional
        Which origins and which token the server accepts
        (default ``AccessPolicy.for_host(host)``: a generated token beyond loopback).
    verbose : bool
        Let viser print its banner.

    Notes
    -----
    Every browser tab sees the same state (the handles live on the server).
    :meth:`stop` ends the worker and view threads and the server.
    """

    def __init__(
        self,
        options: GuiOptions | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        access: AccessPolicy | None = None,
        verbose: bool = False,
    ) -> None:
        import rig

        self.options = options if options is not None else GuiOptions()
        if self.options.scene not in rig.SCENES:
            raise ValueError(
                f"unknown scene {self.options.scene!r} (choose one of {', '.join(rig.SCENES)})"
            )
        self._lock = threading.RLock()
        self.state = _State(scene=self.options.scene)
        self.world: Any = None  # touched on the worker thread only
        self.history = TrackHistory()
        self.slot: LatestSlot[LiveFrame] = LatestSlot()
        self._stopped = threading.Event()
        self._last_rgb: NDArray[np.uint8] | None = None
        self._last_item: LiveFrame | None = None
        self._last_box: tuple[float, float, float, float] | None = None
        self._next_image = 0.0  # view thread: time.monotonic() of the next image update
        self._plot_dirty = threading.Event()
        self._drawing = threading.Event()
        self._status_seq = 0
        # frames drawn, seconds spent drawing, CPU seconds of the view thread drawing them
        self.view_stats: list[float] = [0, 0.0, 0.0]
        self.files = FilesFolder.at(self.options.files_dir)
        self.access = access if access is not None else AccessPolicy.for_host(host)
        self.server = start_viser(host, port, self.access, verbose=verbose)
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.scene_view = SceneView(self.server, rig.urdf_path(), shadows=self.options.shadows)
        self._build_gui()
        self.server.on_client_connect(self._on_client_connect)
        self.runner = JobRunner(
            on_start=self._on_job_start, on_finish=self._on_job_finish, on_error=self._on_job_error
        )
        self._view_thread = threading.Thread(
            target=self._view_loop, name="eigenservo-gui-view", daemon=True
        )
        self._view_thread.start()
        self._submit("Load scene", self._job_load_scene, phase="loading")

    # =========================================================================== lifecycle
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def stop(self) -> None:
        """Stop the worker and view threads, close the world and the server."""
        self._stopped.set()
        self.runner.cancel()
        done = threading.Event()

        def _close(cancel: threading.Event) -> None:
            if self.world is not None:
                self.world.close()
                self.world = None
            done.set()

        self.runner.wait_idle(15.0)
        if self.runner.submit(Job("Close", _close, cancellable=False)):
            done.wait(10.0)
        self.runner.stop()
        self._view_thread.join(5.0)
        self.server.stop()

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Wait until no job runs and the viewer has drawn the last frame (for tests and scripts)."""
        t_end = time.monotonic() + timeout
        if not self.runner.wait_idle(timeout):
            return False
        while self.slot.pending or self._drawing.is_set():
            if time.monotonic() > t_end:
                return False
            time.sleep(0.01)
        return True

    # =========================================================================== state
    def snapshot(self) -> Snapshot:
        with self._lock:
            s = self.state
            return Snapshot(
                phase=s.phase,
                has_world=self.world is not None or s.phase == "loading",
                has_images=s.images is not None,
                has_model=s.loaded is not None,
                can_track=s.can_track,
            )

    def availability(self) -> Availability:
        snap = self.snapshot()
        return availability(Snapshot(**{**snap.__dict__, "has_world": self.world is not None}))

    def _set_phase(self, phase: Phase) -> None:
        with self._lock:
            self.state.phase = phase
        self._refresh_controls()

    def _refresh_controls(self) -> None:
        a = self.availability()
        for label in BUTTONS:
            self.buttons[label].disabled = not a.enabled(label)
        for handle in self._settings_handles:
            handle.disabled = not a.settings
        with self._lock:
            user_disp = not self.random_check.value
        for handle in self._disp_sliders.values():
            handle.disabled = not (a.enabled("Position") and user_disp)
        self.random_check.disabled = not a.enabled("Position")
        self.speed_slider.disabled = not a.settings
        self.trials_number.disabled = not a.settings
        self.model_path_text.disabled = not a.settings

    def _status(self, text: str) -> None:
        with self._lock:
            self.state.last_status = text
            self._status_seq += 1  # older frames' status lines no longer apply
        self.status_md.content = text

    def _notify(self, title: str, body: str, *, error: bool = False) -> None:
        for client in self.server.get_clients().values():
            try:
                client.add_notification(
                    title, body, color="red" if error else "blue", auto_close_seconds=12.0
                )
            except Exception:  # a client that just left
                log.debug("notification to a leaving client failed", exc_info=True)

    # =========================================================================== jobs
    def _submit(self, name: str, fn: Any, *, phase: Phase, cancellable: bool = True) -> bool:
        def run(cancel: threading.Event) -> None:
            self._set_phase(phase)
            fn(cancel)

        ok = self.runner.submit(Job(name, run, cancellable=cancellable))
        if not ok:
            self._notify("Busy", f"“{name}” must wait: another job is running.")
        return ok

    def _on_job_start(self, job: Job) -> None:
        self._status(f"**{job.name}** …")

    def _on_job_finish(self, job: Job) -> None:
        with self._lock:
            self.state.phase = "idle"
        self._refresh_controls()
        self.progress.value = 0.0

    def _on_job_error(self, job: Job, exc: BaseException, tb: str) -> None:
        import rig
        from app.experiments.events import Cancelled

        if isinstance(exc, Cancelled | rig.Cancelled):
            self._status(f"**{job.name}**: cancelled.")
            return
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        with self._lock:
            self.state.errors.append(f"{job.name}: {msg}")
        self._status(f"**{job.name}** failed: {msg}")
        self._notify(f"{job.name} failed", msg, error=True)

    def _progress_fn(self, label: str) -> Any:
        last = [0.0]

        def progress(p: Any) -> None:
            now = time.monotonic()
            if now - last[0] < 0.1 and p.done < p.total:
                return
            last[0] = now
            self.progress.value = 100.0 * p.fraction
            self.progress_md.content = f"{label}: {p.done} / {p.total} {p.message}".strip()

        return progress

    # --------------------------------------------------------------------------- scene
    def learn_config(self) -> Any:
        """The :class:`app.experiments.LearnConfig` the controls describe now.

        The scene's defaults (``learn_config_for_scene``: its prefilter and the
        held-out threshold) with the ranges, grid, window and dims of the controls.
        """
        from app.experiments.learning import learn_config_for_scene

        with self._lock:
            scene = self.state.scene
            mesh = self.state.mesh_path
        dofs = self._dofs_for(scene)
        half = tuple(float(self._range_sliders[d].value) * DOF_LABELS[d][1] for d in dofs)
        n = int(self.grid_number.value)
        return learn_config_for_scene(
            scene,
            dofs=dofs,
            half_range=half,
            grid=(n,) * len(dofs),
            window_px=int(self.window_number.value),
            dims=int(self.dims_number.value),
            workers=self.options.workers,
            seed=self.options.seed,
            mesh_path=mesh,
        )

    @staticmethod
    def _dofs_for(scene: str) -> tuple[str, ...]:
        import rig

        return tuple(rig.scene_defaults(scene).dofs)

    def _job_load_scene(self, cancel: threading.Event) -> None:
        import rig
        from app.experiments.learning import rig_config

        cfg = self.learn_config()
        if self.world is not None:
            self.world.close()
            self.world = None
        world = rig.World(rig_config(cfg))
        self.world = world
        try:
            self.scene_view.set_scene_parts(_scene_parts(world), world.object_pose())
        except Exception:  # a mesh or texture viser cannot take: show what the camera sees
            log.warning("drawing the scene's meshes failed; showing a decal", exc_info=True)
            cap = world.capture()  # at rest, q = 0: the camera looks straight down
            self.scene_view.set_object_decal(
                cap.rgb, world.camera(), world.metres_per_pixel(), world.object_pose()
            )
        center, _radius = _turntable_circle(world)
        with self._lock:
            self.state.can_track = center is not None
        self.scene_view.set_grid_points(None)
        rest = world.tool_pose() - world.hand_q()  # the desired pose at rest (world)
        self._add_gizmo(rest)
        self._publish_world(world, capture_rgb=True)
        self._status(
            f"Scene **{cfg.scene}** loaded: DOFs {', '.join(cfg.dofs)}. "
            "Next: “Collect learning images”."
        )

    def _publish_world(
        self,
        world: Any,
        *,
        window: NDArray[np.uint8] | None = None,
        capture_rgb: bool = False,
        status: str | None = None,
    ) -> None:
        """Read the rig's state (worker thread) and offer it to the viewer."""
        rgb = None
        box = None
        if capture_rgb:
            cap = world.capture()
            window, rgb, box = cap.window, cap.rgb, cap.window_box
        elif window is None:
            window = world.window()
        frame = ViewFrame.of_world(world, window, rgb=rgb, window_box=box)
        with self._lock:
            model = self.state.loaded.model if self.state.loaded is not None else None
        self.slot.put(
            LiveFrame(
                frame,
                model=model,
                status=status,
                rgb_fresh=rgb is not None,
                status_seq=self._status_seq,
            )
        )

    def _animate_joints(
        self, before: dict[str, float], after: dict[str, float], seconds: float
    ) -> None:
        """Show a move as a joint-space interpolation over ``seconds`` (viewer only)."""
        if seconds <= 0:
            return
        n = max(2, int(seconds * self.options.view_hz))
        for s in np.linspace(0.0, 1.0, n)[1:]:
            joints = {k: (1 - s) * before[k] + s * after[k] for k in after}
            self.slot.put(LiveFrame(ViewFrame(joints=joints)))
            time.sleep(seconds / n)

    # --------------------------------------------------------------------------- learning
    def on_collect(self) -> bool:
        """ "Collect learning images": acquire the window over the learning grid."""
        try:
            cfg = self.learn_config()
        except ValueError as exc:
            self._notify("Invalid settings", str(exc), error=True)
            return False
        return self._submit(
            "Collect learning images", lambda c: self._job_collect(cfg, c), phase="collecting"
        )

    def _job_collect(self, cfg: Any, cancel: threading.Event) -> None:
        from app.experiments import learning as L

        if self.world is None or self.world.config.scene != cfg.scene:
            self._job_load_scene(cancel)
        progress = self._progress_fn("Learning images")
        t0 = time.perf_counter()
        images = L.acquire_images(cfg, progress=progress, cancel=cancel)
        elapsed = time.perf_counter() - t0
        with self._lock:
            self.state.images = images
            self.state.images_config = cfg
        # The learning grid's tool positions (world): rest pose + each displacement.
        world = self.world
        rest = world.tool_pose() - world.hand_q()
        qs = L.to_full_q(L.grid_points(cfg), cfg.dofs)
        self.scene_view.set_grid_points(rest[:3] + qs[:, :3])
        self._status(
            f"Collected **{len(images)}** learning images ({'×'.join(map(str, cfg.grid))}, "
            f"{cfg.window_px} px window) in {elapsed:.1f} s. Next: “Train”."
        )

    def on_train(self) -> bool:
        """ "Train": fit the eigenspace and the manifold to the collected images."""
        with self._lock:
            images, icfg = self.state.images, self.state.images_config
        if images is None:
            self._notify("Nothing to train on", "Collect learning images first.", error=True)
            return False
        try:
            cfg = self.learn_config()
        except ValueError as exc:
            self._notify("Invalid settings", str(exc), error=True)
            return False
        # Only the eigenspace settings may differ from the collection's.
        cfg = type(cfg)(**{**icfg.__dict__, "dims": cfg.dims, "prefilter": cfg.prefilter})
        return self._submit(
            "Train", lambda c: self._job_train(cfg, images, c), phase="training", cancellable=False
        )

    def _job_train(self, cfg: Any, images: NDArray[np.uint8], cancel: threading.Event) -> None:
        from app.experiments import learning as L

        t0 = time.perf_counter()
        result = L.fit_images(cfg, images)
        loaded = L.LoadedModel(result.model, cfg, None)
        self._set_model(loaded)
        ev = np.asarray(result.model.explained_variance)
        self._status(
            f"Trained a **{result.model.dims}-D** eigenspace on {len(images)} images in "
            f"{time.perf_counter() - t0:.1f} s (explains {100 * float(ev.sum() if ev.size else 0):.1f} % "
            "of the variance). Next: “Position”."
        )

    def _set_model(self, loaded: Any) -> None:
        """Adopt a model: manifold in the eigenspace view, spectrum plot, projection marker."""
        model = loaded.model
        with self._lock:
            self.state.loaded = loaded
        view = EigenView.fit(model.manifold_points, origin=EIGEN_ORIGIN, size_m=EIGEN_SIZE_M)
        geom = manifold_geometry(
            model.manifold_points,
            model.manifold_q,
            view,
            half_range=np.asarray(loaded.config.half_range),
        )
        self.scene_view.set_manifold(geom, view)
        k, frac = spectrum_series(model.eigenvalues)
        self.spectrum_plot.data = (k, frac)
        if self.world is not None:
            self._publish_world(self.world, capture_rgb=True)

    def on_save(self) -> bool:
        """ "Save model": write the model file (``.npz``, with its LearnConfig) in the files folder.

        A refused name (a path, ``..``, a link out of the folder, another
        suffix) is said in the status line and nothing is written.
        """
        try:
            path = self.files.path_for(str(self.model_path_text.value), suffixes=MODEL_SUFFIXES)
        except FileRefused as exc:
            self._status(f"**Save model** refused: {exc}")
            return False

        def job(cancel: threading.Event) -> None:
            with self._lock:
                loaded = self.state.loaded
            if loaded is None:
                raise ValueError("no model to save: train or load one first")
            self.files.ensure()
            saved = Path(loaded.model.save(path))
            with self._lock:
                self.state.loaded = type(loaded)(loaded.model, loaded.config, saved)
            self._status(f"Saved the model to `{saved.name}` (in `{self.files.root}`).")

        return self._submit("Save model", job, phase="loading", cancellable=False)

    def on_load(self) -> bool:
        """ "Load model": read a model file of the files folder and adopt its scene and settings."""
        try:
            path = self.files.path_for(
                str(self.model_path_text.value), suffixes=MODEL_SUFFIXES, must_exist=True
            )
        except (FileRefused, FileNotFoundError) as exc:
            self._status(f"**Load model** refused: {exc}")
            return False

        def job(cancel: threading.Event) -> None:
            from app.experiments.learning import load_model

            loaded = load_model(path)
            cfg = loaded.config
            with self._lock:
                self.state.scene = cfg.scene
                self.state.images = None
                self.state.images_config = None
            self._apply_config_to_controls(cfg)
            if self.world is None or self.world.config.scene != cfg.scene:
                self._job_load_scene(cancel)
            self._set_model(loaded)
            self._status(
                f"Loaded `{path.name}`: scene **{cfg.scene}**, {loaded.model.dims}-D eigenspace."
            )

        return self._submit("Load model", job, phase="loading")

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
        if not self.random_check.value:
            q_start = np.zeros(4)
            for d, h in self._disp_sliders.items():
                if d in loaded.config.dofs:
                    q_start[DOF_INDEX[d]] = float(h.value) * DISP_LABELS[d][1]
        robust = bool(self.robust_check.value)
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

        if self.world is None or self.world.config.scene != loaded.config.scene:
            self._job_load_scene(cancel)
        pcfg = PositionConfig(trials=1, seed=self.options.seed, workers=1, robust=robust)
        self.last_position_config = pcfg
        observed = _ObservedWorld(self.world, self, animate_s=0.6)
        kwargs = {"q_start": q_start} if q_start is not None else {}
        rec = run_trial(observed, loaded.model, loaded.config, pcfg, index, **kwargs)
        self._publish_world(self.world, capture_rgb=True)
        first = rec.steps[0] if rec.steps else None
        lines = []
        if first is not None:
            est = ", ".join(_fmt_q(first.q_estimate, loaded.config.dofs))
            start = ", ".join(_fmt_q(_pick(rec.q_start, loaded.config.dofs), loaded.config.dofs))
            lines.append(f"Start: {start}")
            lines.append(
                f"Estimate: {est} · d = {first.distance:.4g} · "
                f"{'in range' if first.in_range else '**out of learned range** (not acted on)'}"
            )
        err = f"Error after {rec.iterations} move(s): **{rec.translation_error_m * 1e3:.3f} mm**"
        if "theta" in loaded.config.dofs:
            err += f", {math.degrees(rec.rotation_error_rad):.3f} deg"
        lines.append(err)
        if rec.rejected_fractions:
            lines.append(_robust_note(rec.rejected_fractions[0]))
        self._status("  \n".join(lines))

    def on_batch(self) -> bool:
        """ "Run 1000 trials": the paper's positioning batch; then the histogram and summary."""
        with self._lock:
            loaded = self.state.loaded
        if loaded is None:
            self._notify("No model", "Train or load a model first.", error=True)
            return False
        n = int(self.trials_number.value)
        robust = bool(self.robust_check.value)
        return self._submit(
            "Run 1000 trials", lambda c: self._job_batch(loaded, n, c, robust), phase="batch"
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
            x, y, _ = histogram_steps(errs, bins=30)
            self.hist_plot.data = (x, y)
        t = report["translation_error_mm"]
        text = (
            f"**{report['trials']} trials** ({report['mode'].replace('_', '-')}): error "
            f"mean {_f(t.get('mean'))} mm, std {_f(t.get('std'))} mm, median {_f(t.get('median'))} mm, "
            f"max {_f(t.get('max'))} mm; out of range {report['out_of_range']}; "
            f"locate {_f(report['locate_ms'].get('median'))} ms"
        )
        if "rotation_error_deg" in report:
            r = report["rotation_error_deg"]
            text += f"; theta mean {_f(r.get('mean'))} deg, std {_f(r.get('std'))} deg"
        rej = report.get("rejected_fraction")
        if rej and rej.get("mean") is not None:
            text += f"; {_robust_note(rej['mean'], 'on average ')}"
        self.summary_md.content = text
        self._status(text)

    # --------------------------------------------------------------------------- tracking
    def on_start_tracking(self) -> bool:
        """ "Start tracking": follow the object on the turntable until "Stop tracking"."""
        with self._lock:
            loaded = self.state.loaded
        if loaded is None:
            self._notify("No model", "Train or load a model first.", error=True)
            return False
        speed = float(self.speed_slider.value) * 1e-2
        robust = bool(self.robust_check.value)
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

        if self.world is None or self.world.config.scene != loaded.config.scene:
            self._job_load_scene(cancel)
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
        rate = _RateMeter()
        self.loop_rate = rate
        clients = self.server.get_clients
        realtime = bool(self.realtime_check.value)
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
            self._plot_dirty.set()
            est = ", ".join(_fmt_q(np.asarray(step.estimate), ("x", "y", "theta")))
            status = (
                f"Tracking: estimate {est} · d = {step.distance:.4g} · "
                f"{'**LOST: out of learned range** (holding)' if step.lost else 'in range'} · "
                f"error {step.error_m * 1e3:.3f} mm · loop {rate.hz:.1f} Hz"
            )
            now = time.perf_counter()
            # Hand a frame over only as often as the viewer draws, and only if someone looks.
            if now >= next_view[0] and clients():
                next_view[0] = now + view_period
                frame = ViewFrame.of_world(world, step.window)
                self.slot.put(
                    LiveFrame(frame, model=loaded.model, status=status, status_seq=self._status_seq)
                )

        try:
            result = track(loaded, tcfg, on_step=on_step, cancel=cancel, world=world)
            summary = result.to_json()
            done = (
                f"Tracking done: RMS error {_f(summary.get('rms_distance_error_mm'))} mm, "
                f"lost frames {summary.get('lost_frames')}, loop {rate.hz:.1f} Hz"
            )
            rej = summary.get("rejected_fraction")
            if rej:
                done += f"; {_robust_note(rej['mean'], 'on average ')}"
            self._status(done)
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
            mirror = ScriptMirror(self, path, cancel)
            self.script_mirror = mirror

            def on_result(summary: Any) -> None:
                self.summary_md.content = f"Script step done: `{_short(summary)}`"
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

    # =========================================================================== GUI
    def _build_gui(self) -> None:
        import rig

        gui = self.server.gui
        d = rig.scene_defaults(self.options.scene)
        gui.add_markdown(
            "**eigenservo** — learn an object's appearance from the hand camera, then position "
            "and track by appearance alone (Nayar, Murase & Nene)."
        )
        self.status_md: Any = gui.add_markdown("Starting…")
        # Not animated: the striped animation repaints the panel continuously (about 0.1 core
        # of a software-rendering browser, measured), even at 0 %.
        self.progress: Any = gui.add_progress_bar(0.0, animated=False)
        self.progress_md: Any = gui.add_markdown(" ")
        self.buttons: dict[str, Any] = {}
        self._settings_handles: list[Any] = []

        with gui.add_folder("Scene and learning set-up"):
            self.scene_dropdown: Any = gui.add_dropdown(
                "Scene", rig.SCENES, initial_value=self.options.scene
            )
            self.upload: Any = gui.add_upload_button(
                "Upload mesh", hint="An OBJ/STL/PLY/GLB part to learn instead"
            )
            self._range_sliders: dict[str, Any] = {}
            for dof, (label, unit) in DOF_LABELS.items():
                hi = 30.0
                h0 = dict(zip(d.dofs, d.half_range, strict=True)).get(dof)
                self._range_sliders[dof] = gui.add_slider(
                    label,
                    min=0.5,
                    max=hi,
                    step=0.5,
                    initial_value=round(h0 / unit, 3) if h0 is not None else 10.0,
                    visible=dof in d.dofs,
                )
            self.grid_number: Any = gui.add_number(
                "Grid size",
                self.options.grid or d.grid,
                min=3,
                max=129,
                step=1,
                hint="samples per DOF",
            )
            self.window_number: Any = gui.add_number(
                "Window size",
                self.options.window_px or d.window_px,
                min=16,
                max=512,
                step=8,
                hint="pixels",
            )
            self.dims_number: Any = gui.add_number(
                "Eigenspace dims", self.options.dims or d.dims, min=1, max=64, step=1
            )
            self._settings_handles += [
                self.scene_dropdown,
                self.upload,
                self.grid_number,
                self.window_number,
                self.dims_number,
                *self._range_sliders.values(),
            ]

        with gui.add_folder("Learn"):
            for label in ("Collect learning images", "Cancel", "Train"):
                self.buttons[label] = gui.add_button(label, disabled=True)
            self.model_path_text: Any = gui.add_text("Model file", self.options.model_path)
            for label in ("Save model", "Load model"):
                self.buttons[label] = gui.add_button(label, disabled=True)

        with gui.add_folder("Position"):
            self.random_check: Any = gui.add_checkbox(
                "Random displacement",
                True,
                hint="off: displace by the sliders below (or drag the gizmo at the desired pose)",
            )
            self.robust_check: Any = gui.add_checkbox(
                "Robust projection",
                False,
                hint="locate with outlier rejection (occluders, highlights): slower; an "
                "untrusted image is not acted on. Used by Position, the trials and tracking",
            )
            self._disp_sliders: dict[str, Any] = {}
            for dof, (label, _unit) in DISP_LABELS.items():
                lim = 30.0
                self._disp_sliders[dof] = gui.add_slider(
                    label,
                    min=-lim,
                    max=lim,
                    step=0.1,
                    initial_value=0.0,
                    disabled=True,
                    visible=dof in d.dofs,
                )
            self.buttons["Position"] = gui.add_button("Position", disabled=True)
            self.trials_number: Any = gui.add_number(
                "Trials", self.options.trials, min=1, max=100000, step=1
            )
            self.buttons["Run 1000 trials"] = gui.add_button("Run 1000 trials", disabled=True)

        with gui.add_folder("Track"):
            self.speed_slider: Any = gui.add_slider(
                "Turntable speed (cm/s)", min=0.0, max=10.0, step=0.1, initial_value=5.0
            )
            self.realtime_check: Any = gui.add_checkbox(
                "Real time",
                True,
                hint="pace the simulation to the wall clock (off: as fast as it runs)",
            )
            for label in ("Start tracking", "Stop tracking"):
                self.buttons[label] = gui.add_button(label, disabled=True)

        handlers = {
            "Collect learning images": self.on_collect,
            "Cancel": self.runner_cancel,
            "Train": self.on_train,
            "Save model": self.on_save,
            "Load model": self.on_load,
            "Position": self.on_position,
            "Run 1000 trials": self.on_batch,
            "Start tracking": self.on_start_tracking,
            "Stop tracking": self.on_stop_tracking,
        }
        for label, fn in handlers.items():
            self.buttons[label].on_click(lambda _ev, fn=fn: self._guarded(fn))
        self.scene_dropdown.on_update(lambda _ev: self._guarded(self._on_scene_change))
        self.upload.on_upload(lambda _ev: self._guarded(self._on_upload))
        self.random_check.on_update(lambda _ev: self._refresh_controls())

        # Camera window panel.
        cam_panel = gui.add_panel()
        with cam_panel.add_tab("Camera window"):
            blank = np.zeros((96, 128, 3), np.uint8)
            self.camera_image: Any = gui.add_image(
                blank, label="Live camera (learning window outlined)", format="jpeg"
            )
            self.window_image: Any = gui.add_image(
                np.zeros((64, 64), np.uint8), label="Normalised window", format="png"
            )
            self.recon_image: Any = gui.add_image(
                np.zeros((64, 64), np.uint8), label="Eigenspace reconstruction", format="png"
            )
        from viser import uplot

        with cam_panel.add_tab("Plots"):
            self.spectrum_plot: Any = gui.add_uplot(
                (np.arange(1.0, 3.0), np.zeros(2)),
                (uplot.Series(label="k"), uplot.Series(label="λk / Σλ", stroke="#3b5bdb", width=2)),
                title="Eigenvalue spectrum",
                scales={"x": uplot.Scale(time=False), "y": uplot.Scale(distr=3)},
                aspect=1.6,
            )
            self.hist_plot: Any = gui.add_uplot(
                (np.array([0.0, 1.0]), np.zeros(2)),
                (
                    uplot.Series(label="error (mm)"),
                    uplot.Series(
                        label="trials", stroke="#e8590c", fill="rgba(232,89,12,0.3)", width=1
                    ),
                ),
                title="Positioning error histogram",
                scales={"x": uplot.Scale(time=False)},
                aspect=1.6,
            )
            self.summary_md: Any = gui.add_markdown("No batch yet.")
            colors = ("#1c7ed6", "#1c7ed6", "#2f9e44", "#2f9e44", "#ae3ec9", "#ae3ec9", "#e03131")
            series = [uplot.Series(label="t (s)")]
            for (name, unit_name), c in zip(TRACK_SERIES, colors, strict=True):
                s = uplot.Series(label=f"{name} ({unit_name})", stroke=c, width=1.5)
                if name.startswith("desired"):
                    s["dash"] = (6.0, 4.0)
                series.append(s)
            self.track_plot: Any = gui.add_uplot(
                tuple(np.zeros(2) for _ in range(len(series))),
                tuple(series),
                title="Tracking: desired (dashed) vs actual",
                scales={"x": uplot.Scale(time=False)},
                aspect=1.2,
            )
        cam_panel.dock_left()
        cam_panel.set_width(340)
        self.server.initial_camera.position = (0.7, -1.2, 0.9)
        self.server.initial_camera.look_at = (0.62, 0.1, 0.12)

    def runner_cancel(self) -> bool:
        """ "Cancel": stop the running job at its next check."""
        return self.runner.cancel()

    def _guarded(self, fn: Any) -> Any:
        """Run a GUI callback; an exception becomes a notification, never a crash."""
        try:
            return fn()
        except Exception as exc:
            log.warning("GUI callback failed", exc_info=True)
            self._notify("Error", str(exc) or type(exc).__name__, error=True)
            return None

    def _apply_config_to_controls(self, cfg: Any) -> None:
        self.scene_dropdown.value = cfg.scene
        for dof, h in self._range_sliders.items():
            h.visible = dof in cfg.dofs
        for dof, hr in zip(cfg.dofs, cfg.half_range, strict=True):
            self._range_sliders[dof].value = round(hr / DOF_LABELS[dof][1], 3)
        for dof, h in self._disp_sliders.items():
            h.visible = dof in cfg.dofs
        self.grid_number.value = int(cfg.grid[0])
        self.window_number.value = int(cfg.window_px)
        self.dims_number.value = int(cfg.dims)

    def _on_scene_change(self) -> None:

        scene = str(self.scene_dropdown.value)
        if scene == "mesh":
            return  # chosen by an upload, which loads it
        with self._lock:
            if scene == self.state.scene and self.state.mesh_path is None:
                return
            self.state.scene = scene
            self.state.mesh_path = None
            self.state.images = None
            self.state.images_config = None
            keep = self.state.loaded is not None and self.state.loaded.config.scene == scene
            if not keep:
                self.state.loaded = None
        if not keep:
            self.scene_view.set_manifold(None, None)
        self._apply_scene_defaults(scene)
        self._submit("Load scene", self._job_load_scene, phase="loading")

    def _apply_scene_defaults(self, scene: str) -> None:
        """Set the learning controls to the paper's defaults for ``scene`` (``rig.scene_defaults``)."""
        import rig

        d = rig.scene_defaults(scene)
        for dof, h in self._range_sliders.items():
            h.visible = dof in d.dofs
        for dof, hr in zip(d.dofs, d.half_range, strict=True):
            self._range_sliders[dof].value = round(hr / DOF_LABELS[dof][1], 3)
        for dof, h in self._disp_sliders.items():
            h.visible = dof in d.dofs
        self.grid_number.value = d.grid
        self.window_number.value = d.window_px
        self.dims_number.value = d.dims

    def _on_upload(self) -> None:
        f = self.upload.value
        try:
            path = check_uploaded_mesh(f.name, f.content, self.files)
        except FileRefused as exc:
            self._status(f"**Upload mesh** refused: {exc}")
            raise  # and a notification (App._guarded)
        import rig

        with self._lock:
            self.state.scene = "mesh"
            self.state.mesh_path = str(path)
            self.state.images = None
            self.state.images_config = None
            self.state.loaded = None
        self.scene_view.set_manifold(None, None)
        self.scene_dropdown.options = (*rig.SCENES, "mesh")
        self.scene_dropdown.value = "mesh"  # its update handler ignores "mesh"
        self._apply_scene_defaults("mesh")
        self._submit("Load scene", self._job_load_scene, phase="loading")

    def _add_gizmo(self, rest: NDArray[np.float64]) -> None:
        """A drag handle at the desired pose: dragging it sets the displacement sliders."""
        import viser.transforms as tf

        gizmo = self.server.scene.add_transform_controls(
            "/rig/displacement_gizmo",
            scale=0.08,
            active_axes=(True, True, False),
            disable_sliders=True,
            position=rest[:3] + np.array([0.0, 0.0, 0.005]),
            wxyz=tf.SO3.from_z_radians(float(rest[3])).wxyz,
        )

        @gizmo.on_update
        def _(_event: Any) -> None:
            d = np.asarray(gizmo.position)[:2] - rest[:2]
            from rig.frames import angle_difference_rad

            yaw_world = float(tf.SO3(np.asarray(gizmo.wxyz)).as_rpy_radians().yaw)
            yaw = float(angle_difference_rad(yaw_world, rest[3]))
            values = {"x": d[0] * 1e3, "y": d[1] * 1e3, "theta": math.degrees(yaw)}
            for dof, handle in self._disp_sliders.items():
                handle.value = float(np.clip(round(values[dof], 1), handle.min, handle.max))
            self.random_check.value = False
            self._refresh_controls()

        self.gizmo = gizmo

    def _on_client_connect(self, client: Any) -> None:
        # A new tab sees the shared handles at once; images skipped while nobody
        # looked are drawn again from the last frame (unless a newer one waits).
        last = self._last_item
        self._next_image = 0.0  # its images are due at once
        self._plot_dirty.set()  # and the tracking plot, skipped while nobody looked
        if last is not None and not self.slot.pending:
            self.slot.put(last)

    # =========================================================================== view thread
    def _view_loop(self) -> None:
        period = 1.0 / max(1.0, self.options.view_hz)
        next_plot = 0.0
        while not self._stopped.is_set():
            if not self.slot.wait(0.2):
                self._maybe_plot_tracking(force=False)
                continue
            self._drawing.set()
            item = self.slot.take()
            t0 = time.monotonic()
            c0 = time.thread_time()
            if item is not None:
                try:
                    # One frame's updates leave as one batch: viser wakes its event loop
                    # (a self-pipe write and a thread switch under the GIL) once per
                    # frame instead of once per changed handle (~13 a frame).
                    with self.server.atomic():
                        self._draw(item)
                except Exception:
                    log.warning("drawing a frame failed", exc_info=True)
                self.view_stats[0] += 1
                self.view_stats[1] += time.monotonic() - t0
                self.view_stats[2] += time.thread_time() - c0
            self._drawing.clear()
            if t0 >= next_plot:
                self._maybe_plot_tracking(force=False)
                next_plot = t0 + 0.25
            spare = period - (time.monotonic() - t0)
            if spare > 0:
                self._stopped.wait(spare)

    def _maybe_plot_tracking(self, *, force: bool) -> None:
        if not (self._plot_dirty.is_set() or force):
            return
        if not force and not self.server.get_clients():
            return  # nobody looks: a client that connects gets it (_on_client_connect)
        self._plot_dirty.clear()
        arrays = self.history.arrays()
        if arrays[0].size >= 2:
            self.track_plot.data = arrays

    def _draw(self, item: LiveFrame) -> None:
        import cv2

        frame = item.view
        if frame.window is not None:
            self._last_item = item
        have_clients = bool(self.server.get_clients())
        live = None
        if frame.rgb is not None and frame.window_box is not None:
            rgb = np.ascontiguousarray(frame.rgb).copy()
            u0, v0, w, h = (round(v) for v in frame.window_box)
            cv2.rectangle(
                rgb, (u0, v0), (u0 + w - 1, v0 + h - 1), (255, 60, 40), max(1, rgb.shape[1] // 256)
            )
            self._last_rgb = rgb
            self._last_box = frame.window_box
            live = rgb
        elif frame.window is not None:
            live = np.repeat(np.asarray(frame.window)[:, :, None], 3, axis=2)
        if not have_clients:
            # Nothing to show it to: keep the 3-D state current (cheap), skip the images.
            self.scene_view.update(frame)
            if item.status and item.status_seq == self._status_seq:
                self.status_md.content = item.status
            return
        # Images (the heavy part: encoding, bytes on the wire) at most image_hz;
        # a fresh full capture (a job's start or end) always.
        now = time.monotonic()
        images = item.rgb_fresh or now >= self._next_image
        if images and live is not None:
            self._next_image = now + 1.0 / max(0.5, self.options.image_hz)
        self.scene_view.update(frame, live_image=live if images else None)
        if item.rgb_fresh and self._last_rgb is not None:
            self.camera_image.image = self._last_rgb
        if frame.window is not None:
            win = np.asarray(frame.window)
            if (
                images
                and not item.rgb_fresh
                and self._last_rgb is not None
                and self._last_box is not None
            ):
                # Between full captures: the live window pasted into the last full image.
                rgb = self._last_rgb.copy()
                u0, v0, w, h = (round(v) for v in self._last_box)
                patch = cv2.resize(win, (w, h), interpolation=cv2.INTER_AREA)
                rgb[v0 : v0 + h, u0 : u0 + w] = patch[:, :, None]
                cv2.rectangle(
                    rgb,
                    (u0, v0),
                    (u0 + w - 1, v0 + h - 1),
                    (255, 60, 40),
                    max(1, rgb.shape[1] // 256),
                )
                self.camera_image.image = rgb
            if images:
                norm = win.astype(np.float64)
                energy = float(np.linalg.norm(norm))
                if energy > 0:
                    norm = norm / energy  # eq. (3): unit energy
                self.window_image.image = _to_u8(norm)
            if item.model is not None:
                try:
                    # one projection (eq. 14) serves the marker and the reconstruction,
                    # which is shown min-max scaled, so its brightness scale does not matter
                    f = item.model.project(win)
                    if images:
                        self.recon_image.image = _to_u8(item.model.reconstruct(f))
                    self.scene_view.set_projection(f)
                except Exception:
                    log.debug("projection of a frame failed", exc_info=True)
        if item.status and item.status_seq == self._status_seq:
            self.status_md.content = item.status


class _RateMeter:
    """Frames per second of the control loop over the last second or so."""

    def __init__(self) -> None:
        self.n = 0
        self._t: list[float] = []
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.cpu_first = 0.0
        self.cpu_last = 0.0

    def tick(self) -> None:
        now = time.perf_counter()
        cpu = time.thread_time()  # CPU of the loop's own thread (not other processes')
        self.n += 1
        if self.t_first is None:
            self.t_first = now
            self.cpu_first = cpu
        self.t_last = now
        self.cpu_last = cpu
        self._t.append(now)
        if len(self._t) > 64:
            del self._t[:32]

    @property
    def hz(self) -> float:
        recent = [t for t in self._t if t >= self._t[-1] - 1.0] if self._t else []
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0])

    @property
    def cpu_ms_per_frame(self) -> float:
        """CPU time of the loop thread per frame [ms] (insensitive to other processes)."""
        return 0.0 if self.n < 2 else 1e3 * (self.cpu_last - self.cpu_first) / (self.n - 1)

    @property
    def mean_hz(self) -> float:
        if self.t_first is None or self.t_last is None or self.n < 2:
            return 0.0
        return (self.n - 1) / (self.t_last - self.t_first)


def _to_u8(image: NDArray[np.floating]) -> NDArray[np.uint8]:
    """Linear map of an image's [min, max] to [0, 255] for display."""
    a = np.asarray(image, dtype=np.float64)
    lo, hi = float(a.min()), float(a.max())
    if hi <= lo:
        return np.zeros(a.shape, np.uint8)
    return np.clip((a - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)


def _pick(q4: NDArray[np.float64], dofs: tuple[str, ...]) -> NDArray[np.float64]:
    return np.array([q4[DOF_INDEX[d]] for d in dofs])


def _fmt_q(q: NDArray[np.floating], dofs: tuple[str, ...]) -> list[str]:
    out = []
    for d, v in zip(dofs, np.asarray(q, dtype=np.float64), strict=False):
        if not np.isfinite(v):
            out.append(f"{d} = –")
        elif d == "theta":
            out.append(f"θ = {math.degrees(v):+.3f} deg")
        else:
            out.append(f"{d} = {v * 1e3:+.3f} mm")
    return out


def _f(v: Any) -> str:
    return "–" if v is None else f"{float(v):.3f}"


def _robust_note(fraction: float, qualifier: str = "") -> str:
    """The status-line note of a robust locate, e.g. "robust: 12% of the window rejected"."""
    if fraction <= 0:
        return "robust: no pixels rejected"
    return f"robust: {qualifier}{100 * fraction:.0f}% of the window rejected"


def _scene_parts(world: Any) -> list[Any]:
    """The rig's bodies to draw (worker thread): which ride on the turntable is found by
    turning it by 0.5 rad and back."""
    from .scene_view import scene_parts

    a0 = float(world.turntable_angle)
    visuals = world.object_visuals()
    pose = world.object_pose()
    try:
        world.set_turntable_angle(a0 + 0.5)
        turned = world.object_visuals()
    finally:
        world.set_turntable_angle(a0)
    return scene_parts(visuals, turned, pose)


def _turntable_circle(world: Any) -> tuple[NDArray[np.float64] | None, float]:
    """Centre (3,) [m, world] and radius [m] of the desired pose's circle, or (None, 0) if no turntable.

    Found as the engine finds the radius: turn the table by 90 deg and back
    (worker thread only); p1 = c + R(90 deg)(p0 - c) gives the centre c.
    """
    from app.experiments.errors import ModelMismatch
    from app.experiments.tracking import turntable_radius_m

    try:
        radius = turntable_radius_m(world)
    except ModelMismatch:
        return None, 0.0
    a0 = float(world.turntable_angle)
    rest = world.tool_pose() - world.hand_q()  # the desired pose at rest, world
    try:
        world.set_turntable_angle(a0)
        p0 = rest[:2] + np.asarray(world.target_q())[:2]
        world.set_turntable_angle(a0 + math.pi / 2)
        p1 = rest[:2] + np.asarray(world.target_q())[:2]
    finally:
        world.set_turntable_angle(a0)
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    c = np.linalg.solve(np.eye(2) - R, p1 - R @ p0)
    return np.array([c[0], c[1], 0.0]), float(radius)


def _short(summary: Any, limit: int = 400) -> str:
    text = str(summary)
    return text if len(text) <= limit else text[: limit - 1] + "…"
