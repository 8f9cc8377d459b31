"""The view thread: newest frame from the slot -> viser handles, at most ``view_hz`` a second.

The worker hands :class:`LiveFrame` s to a :class:`~app.gui.slots.LatestSlot`
(a newer frame replaces an older one), so the control loop never waits on
the viewer. :class:`ViewLoop` takes the newest, composes the camera panel's
images (:mod:`app.gui.compositing`) and updates the 3-D scene; with no
browser connected it keeps the 3-D state current and skips the images.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eigenspace.errors import ImageError

from .compositing import model_view, outline_quad, outline_window, paste_window, to_u8
from .plots import TrackHistory
from .scene_view import SceneView, ViewFrame
from .slots import LatestSlot
from .status import StatusLine
from .widgets import Controls

__all__ = ["LiveFrame", "ViewLoop"]

log = logging.getLogger(__name__)


@dataclass
class LiveFrame:
    """What the worker hands the view thread (newest replaces older)."""

    view: ViewFrame
    model: Any = None  # the eigenspace model the window should be projected with
    status: str | None = None
    rgb_fresh: bool = False
    status_seq: int = -1  # App.status_seq when made; its status shows only if still current


class ViewLoop:
    """The view thread of the app (start with :meth:`start`, end with :meth:`stop`).

    Parameters
    ----------
    server : viser.ViserServer
    controls : Controls
        The camera panel's images, the status line and the tracking plot.
    scene_view : SceneView
        The 3-D scene.
    history : TrackHistory
        The tracking series drawn in the plot.
    status_line : StatusLine
        The page's status line; a frame's status is offered to it (a newer one wins).
    view_hz, image_hz : float
        Most frames and most image updates per second.

    Attributes
    ----------
    stats : list of float
        Frames drawn, seconds spent drawing, CPU seconds of the view thread drawing them.
    """

    def __init__(
        self,
        server: Any,
        controls: Controls,
        scene_view: SceneView,
        history: TrackHistory,
        status_line: StatusLine,
        *,
        view_hz: float,
        image_hz: float,
    ) -> None:
        self.server = server
        self.controls = controls
        self.scene_view = scene_view
        self.history = history
        self.slot: LatestSlot[LiveFrame] = LatestSlot()
        self._status_line = status_line
        self._view_hz = view_hz
        self._image_hz = image_hz
        self._stopped = threading.Event()
        self.plot_dirty = threading.Event()
        self.drawing = threading.Event()
        self.stats: list[float] = [0, 0.0, 0.0]
        self.last_item: LiveFrame | None = None
        self._last_rgb: NDArray[np.uint8] | None = None
        self._last_box: tuple[float, float, float, float] | None = None
        self._next_image = 0.0  # time.monotonic() of the next image update
        self._thread = threading.Thread(target=self._loop, name="eigenservo-gui-view", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stopped.set()
        self._thread.join(5.0)

    @property
    def busy(self) -> bool:
        """A frame waits or is being drawn."""
        return self.slot.pending or self.drawing.is_set()

    def redraw_for_new_client(self) -> None:
        """A new tab sees the shared handles at once; images skipped while nobody looked
        are drawn again from the last frame (unless a newer one waits)."""
        last = self.last_item
        self._next_image = 0.0  # its images are due at once
        self.plot_dirty.set()  # and the tracking plot, skipped while nobody looked
        if last is not None and not self.slot.pending:
            self.slot.put(last)

    # ------------------------------------------------------------------ thread
    def _loop(self) -> None:
        period = 1.0 / max(1.0, self._view_hz)
        next_plot = 0.0
        while not self._stopped.is_set():
            if not self.slot.wait(0.2):
                self.plot_tracking(force=False)
                continue
            self.drawing.set()
            item = self.slot.take()
            t0 = time.monotonic()
            c0 = time.thread_time()
            if item is not None:
                try:
                    # One frame's updates leave as one batch: viser wakes its event loop
                    # (a self-pipe write and a thread switch under the GIL) once per
                    # frame instead of once per changed handle (~13 a frame).
                    with self.server.atomic():
                        self.draw(item)
                except Exception:
                    log.warning("drawing a frame failed", exc_info=True)
                self.stats[0] += 1
                self.stats[1] += time.monotonic() - t0
                self.stats[2] += time.thread_time() - c0
            self.drawing.clear()
            if t0 >= next_plot:
                self.plot_tracking(force=False)
                next_plot = t0 + 0.25
            spare = period - (time.monotonic() - t0)
            if spare > 0:
                self._stopped.wait(spare)

    def plot_tracking(self, *, force: bool) -> None:
        """Send the tracking series if they changed (and someone looks, unless ``force``)."""
        if not (self.plot_dirty.is_set() or force):
            return
        if not force and not self.server.get_clients():
            return  # nobody looks: a client that connects gets it (redraw_for_new_client)
        self.plot_dirty.clear()
        arrays = self.history.arrays()
        if arrays[0].size >= 2:
            self.controls.track_plot.data = arrays

    def draw(self, item: LiveFrame) -> None:
        """Update the handles from one frame (view thread)."""
        c = self.controls
        frame = item.view
        if frame.window is not None:
            self.last_item = item
        have_clients = bool(self.server.get_clients())
        live = None
        if frame.rgb is not None and frame.window_box is not None:
            rgb = outline_window(frame.rgb, frame.window_box)
            self._last_rgb = rgb
            self._last_box = frame.window_box
            live = rgb
        elif frame.window is not None:
            live = np.repeat(np.asarray(frame.window)[:, :, None], 3, axis=2)
        if not have_clients:
            # Nothing to show it to: keep the 3-D state current (cheap), skip the images.
            self.scene_view.update(frame)
            self._offer_status(item)
            return
        # Images (the heavy part: encoding, bytes on the wire) at most image_hz;
        # a fresh full capture (a job's start or end) always.
        now = time.monotonic()
        images = item.rgb_fresh or now >= self._next_image
        if images and live is not None:
            self._next_image = now + 1.0 / max(0.5, self._image_hz)
        self.scene_view.update(frame, live_image=live if images else None)
        camera = self._last_rgb if item.rgb_fresh else None
        if frame.window is not None:
            win = np.asarray(frame.window)
            if images and not item.rgb_fresh and self._last_rgb is not None and self._last_box:
                # Between full captures: the live window pasted into the last full image.
                camera = paste_window(self._last_rgb, self._last_box, win)
            if images:
                quad = None
                try:
                    # a window that follows the object: the window it found, outlined too
                    shown, quad = model_view(item.model, win)
                    c.window_image.image = to_u8(shown)
                except ImageError:  # an image the model cannot take: the window as it is
                    log.debug("the model's view of a frame failed", exc_info=True)
                    c.window_image.image = to_u8(win.astype(np.float64))
                except ValueError:  # no unit-energy form (constant under a high-pass)
                    c.window_image.image = np.zeros(win.shape, np.uint8)
                if quad is not None and self._last_box:
                    base = camera if camera is not None else self._last_rgb
                    if base is not None:
                        camera = outline_quad(base, self._last_box, quad, win.shape[:2])
            if item.model is not None:
                try:
                    # one projection (eq. 14) serves the marker and the reconstruction,
                    # which is shown min-max scaled, so its brightness scale does not matter
                    f = item.model.project(win)
                    if images:
                        c.recon_image.image = to_u8(item.model.reconstruct(f))
                    self.scene_view.set_projection(f)
                except Exception:
                    log.debug("projection of a frame failed", exc_info=True)
        if camera is not None:
            c.camera_image.image = camera
        self._offer_status(item)

    def _offer_status(self, item: LiveFrame) -> None:
        if item.status:
            self._status_line.offer(item.status, item.status_seq)
