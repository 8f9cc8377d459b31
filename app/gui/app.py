"""The viewer application: one viser server, the shared state, one worker thread.

Threads
-------
* viser's own threads run the GUI callbacks; a callback only reads controls
  and :meth:`JobRunner.submit`\\ s a job, so it never blocks the page.
* the **worker** thread (:class:`JobRunner`) owns the rig's ``World`` (a
  pybullet client belongs to its thread) and runs the experiment functions of
  :mod:`app.experiments`, one job at a time, with the same configs the CLI
  builds. It hands what the viewer should draw to the view's slot (O(1), a
  newer frame replaces an older one), so the control loop never waits on the GUI.
* the **view** thread (:class:`app.gui.view.ViewLoop`) takes the newest frame
  and updates the viser handles, at most ``view_hz`` times a second.

The app is assembled from its parts: the controls (:mod:`app.gui.widgets`),
the learning features (:mod:`app.gui.learning`), the acting features
(:mod:`app.gui.running`), the view thread (:mod:`app.gui.view`), the status
texts (:mod:`app.gui.status`), the access checks (:mod:`app.gui.access`) and
the files folder (:mod:`app.gui.files`). This module holds the shared state,
the job plumbing, and the small public interface other parts use
(:meth:`App.show`, :meth:`App.adopt_model`, :meth:`App.has_viewers`,
:attr:`App.view_hz`).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.insertion import INSERTION_SCENES

from .access import AccessPolicy, start_viser
from .files import DEFAULT_FOLDER, FilesFolder
from .framing import CameraDirector
from .jobs import Job, JobRunner
from .learning import LearnFeatures
from .plots import TrackHistory
from .running import RunFeatures
from .scene_view import SceneView, ViewFrame
from .state import BUTTONS, Availability, Phase, Snapshot, availability
from .status import StatusLine
from .uploads import check_uploaded_mesh
from .view import LiveFrame, ViewLoop
from .widgets import build_controls, trials_label

__all__ = ["App", "GuiOptions", "LiveFrame", "check_uploaded_mesh"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GuiOptions:
    """Initial settings of the page (the controls start with these).

    Attributes
    ----------
    scene : str
        One of ``rig.SCENES``; loaded at start so the robot is seen at once.
    robot : str
        One of ``rig.ROBOTS``: the arm carrying the camera at start.
    grid : int or None
        Samples per DOF of the learning grid (None: the scene's paper default).
    window_px, dims : int or None
        Window side [px] and eigenspace dimension (None: paper defaults).
    trials : int
        Trials of the "Run N trials" batch (1000 as in the paper).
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
    robot: str = "scara"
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


class App(LearnFeatures, RunFeatures):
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
        if self.options.robot not in rig.ROBOTS:
            raise ValueError(
                f"unknown robot {self.options.robot!r} (choose one of {', '.join(rig.ROBOTS)})"
            )
        self._lock = threading.RLock()
        self.state = _State(scene=self.options.scene)
        self.world: Any = None  # touched on the worker thread only
        self.history = TrackHistory()
        self.files = FilesFolder.at(self.options.files_dir)
        self.access = access if access is not None else AccessPolicy.for_host(host)
        self.server = start_viser(host, port, self.access, verbose=verbose)
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.scene_view = SceneView(
            self.server, rig.urdf_path(self.options.robot), shadows=self.options.shadows
        )
        self.controls = build_controls(self.server, self.options)
        self.status_line = StatusLine(self.controls.status_md)
        self._bind_callbacks()
        self.view = ViewLoop(
            self.server,
            self.controls,
            self.scene_view,
            self.history,
            self.status_line,
            view_hz=self.options.view_hz,
            image_hz=self.options.image_hz,
        )
        self.director = CameraDirector(self.server, self.scene_view.eigen.drawn_bounds)
        self.server.on_client_connect(self._on_client_connect)
        self.runner = JobRunner(
            on_start=self._on_job_start, on_finish=self._on_job_finish, on_error=self._on_job_error
        )
        self.view.start()
        self._submit("Load scene", self._job_load_scene, phase="loading")

    # =========================================================================== lifecycle
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def view_stats(self) -> list[float]:
        """Frames drawn, seconds spent drawing, CPU seconds of the view thread drawing them."""
        return self.view.stats

    def stop(self, wait_s: float = 15.0) -> None:
        """Stop the worker and view threads, close the world and the server.

        A running job is cancelled and waited for up to ``wait_s``; one that does not
        end by then (a scene still loading: one long call) is left to its daemon
        thread, which dies with the process, and the world is not closed under it.
        Ctrl-C on ``eigenservo serve`` passes a short wait: the user wants out.
        """
        self.runner.cancel()
        done = threading.Event()

        def _close(cancel: threading.Event) -> None:
            if self.world is not None:
                self.world.close()
                self.world = None
            done.set()

        if self.runner.wait_idle(wait_s) and self.runner.submit(
            Job("Close", _close, cancellable=False)
        ):
            done.wait(wait_s)
        self.runner.stop(timeout=min(wait_s, 10.0))
        self.view.stop()
        self.server.stop()

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Wait until no job runs and the viewer has drawn the last frame (for tests and scripts)."""
        t_end = time.monotonic() + timeout
        if not self.runner.wait_idle(timeout):
            return False
        while self.view.busy:
            if time.monotonic() > t_end:
                return False
            time.sleep(0.01)
        return True

    # =========================================================================== the public interface of parts
    @property
    def view_hz(self) -> float:
        """Most viewer frames per second."""
        return float(self.options.view_hz)

    def has_viewers(self) -> bool:
        """A browser is connected (frames for nobody are not worth making)."""
        return bool(self.server.get_clients())

    def show(self, frame: ViewFrame, *, model: Any = None, status: str | None = None) -> None:
        """Offer a frame to the viewer (any thread; a newer one replaces it if not drawn yet)."""
        self.view.slot.put(
            LiveFrame(frame, model=model, status=status, status_seq=self.status_line.seq)
        )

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
                can_insert=self.world is not None and self.world.config.scene in INSERTION_SCENES,
            )

    def availability(self) -> Availability:
        snap = self.snapshot()
        return availability(Snapshot(**{**snap.__dict__, "has_world": self.world is not None}))

    def _set_phase(self, phase: Phase) -> None:
        with self._lock:
            self.state.phase = phase
        self._refresh_controls()

    def _refresh_controls(self) -> None:
        self.controls.apply(self.availability())

    def _status(self, text: str) -> None:
        with self._lock:
            self.state.last_status = text
        self.status_line.set(text)  # older frames' status lines no longer apply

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
        self.controls.progress.value = 0.0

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
            self.controls.progress.value = 100.0 * p.fraction
            self.controls.progress_md.content = f"{label}: {p.done} / {p.total} {p.message}".strip()

        return progress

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
        self.view.slot.put(
            LiveFrame(
                frame,
                model=model,
                status=status,
                rgb_fresh=rgb is not None,
                status_seq=self.status_line.seq,
            )
        )

    def animate_joints(
        self, before: dict[str, float], after: dict[str, float], seconds: float
    ) -> None:
        """Show a move as a joint-space interpolation over ``seconds`` (viewer only)."""
        if seconds <= 0:
            return
        n = max(2, int(seconds * self.options.view_hz))
        for s in np.linspace(0.0, 1.0, n)[1:]:
            joints = {k: (1 - s) * before[k] + s * after[k] for k in after}
            self.view.slot.put(LiveFrame(ViewFrame(joints=joints)))
            time.sleep(seconds / n)

    # =========================================================================== callbacks
    def _bind_callbacks(self) -> None:
        c = self.controls
        handlers = {
            "Collect learning images": self.on_collect,
            "Cancel": self.runner_cancel,
            "Train": self.on_train,
            "Save model": self.on_save,
            "Load model": self.on_load,
            "Position": self.on_position,
            "Insert": self.on_insert,
            "Run trials": self.on_batch,
            "Start tracking": self.on_start_tracking,
            "Stop tracking": self.on_stop_tracking,
        }
        assert set(handlers) == set(BUTTONS)
        for label, fn in handlers.items():
            c.buttons[label].on_click(lambda _ev, fn=fn: self._guarded(fn))
        c.scene_dropdown.on_update(lambda _ev: self._guarded(self._on_scene_change))
        c.robot_dropdown.on_update(lambda _ev: self._guarded(self._on_robot_change))
        c.dofs_text.on_update(lambda _ev: self._guarded(self._on_dofs_change))
        c.sampling_dropdown.on_update(lambda _ev: self._guarded(self._on_sampling_change))
        c.colour_dropdown.on_update(lambda _ev: self._guarded(self._on_colour_change))
        c.upload.on_upload(lambda _ev: self._guarded(self._on_upload))
        c.random_check.on_update(lambda _ev: self._refresh_controls())
        c.trials_number.on_update(lambda _ev: self._on_trials_change())
        c.view_dropdown.on_update(lambda _ev: self._guarded(lambda: self.frame_view(animate=True)))

    def _on_trials_change(self) -> None:
        """The batch button says how many trials it runs."""
        self.controls.buttons["Run trials"].label = trials_label(
            int(self.controls.trials_number.value)
        )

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

    def frame_view(self, *, animate: bool) -> None:
        """Point the 3-D cameras at what the "View" control asks for (rig, manifold or both)."""
        self.director.frame(self._view_choice(), animate=animate)

    def _view_choice(self) -> Any:
        return str(self.controls.view_dropdown.value)

    def _on_client_connect(self, client: Any) -> None:
        self.view.redraw_for_new_client()
        self.director.frame_client(client, self._view_choice())
