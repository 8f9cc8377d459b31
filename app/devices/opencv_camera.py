"""A real or recorded camera through OpenCV: :class:`OpenCVCamera`.

``cv2.VideoCapture`` on a device index (``0``), a video file or a stream URL
(``rtsp://...``, ``http://...``); each frame becomes grey as the recorded
learning sets' images do (OpenCV's ``BGR2GRAY``), and the fixed window is
cut out of it, centred at ``window_at_px`` (default: the frame's centre).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from app.experiments.errors import ConfigError

from .protocols import DeviceError, Frame
from .window import WindowCut

__all__ = ["CameraEnded", "OpenCVCamera", "parse_source"]


@contextlib.contextmanager
def _native_stderr_silenced() -> Iterator[None]:
    """Point file descriptor 2 at /dev/null (what C libraries write there is dropped)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class CameraEnded(DeviceError):
    """A video file has no more frames (the normal end of an offline run)."""


def parse_source(source: str | int) -> int | str:
    """A ``--camera`` value -> what ``cv2.VideoCapture`` opens.

    Digits are a device index, a value with ``://`` a stream URL, anything
    else a video file, which must exist (a ``ConfigError`` otherwise).
    """
    if isinstance(source, int):
        return source
    text = source.strip()
    if text.isdigit():
        return int(text)
    if "://" in text:
        return text
    if not Path(text).is_file():
        raise ConfigError(
            f"camera {source!r}: no such video file (give a device index such as 0, a video "
            "file or a stream URL)"
        )
    return text


class OpenCVCamera:
    """A :class:`~app.devices.Camera` over ``cv2.VideoCapture``.

    Parameters
    ----------
    source : int or str
        Device index, video file or stream URL (:func:`parse_source`).
    window_px : int or (height, width)
        The window's size (a model's ``image_shape``).
    window_at_px : (x, y), optional
        The window's centre in frame pixels (column, row); default the frame's centre.
    flush_frames : int, optional
        Frames :meth:`window` drops before it takes one (default 4 for a
        device or a stream, 0 for a file): a live capture buffers frames, and
        the window taken after a robot's move must show where it stopped.
        :meth:`grab` (tracking, a stream of frames) drops none.

    Raises
    ------
    ConfigError
        A source that does not exist or that OpenCV cannot open, or a window
        that does not fit in the frames.

    Notes
    -----
    ``Frame.time_s`` is ``frame index / fps`` for a video file (its own
    clock, so an offline run is reproducible) and ``time.monotonic()`` for a
    device or a stream.  A file that ends raises :class:`CameraEnded`; a
    device or stream that stops giving frames, :class:`DeviceError`.
    """

    def __init__(
        self,
        source: int | str,
        *,
        window_px: int | tuple[int, int],
        window_at_px: tuple[int, int] | None = None,
        flush_frames: int | None = None,
    ) -> None:
        self.source = parse_source(source)
        self.is_file = isinstance(self.source, str) and "://" not in self.source
        if flush_frames is not None and flush_frames < 0:
            raise ValueError(f"flush_frames must be >= 0, got {flush_frames}")
        #: frames :meth:`window` drops first (OpenCV's V4L2 capture keeps 4 by default)
        self.flush_frames = (0 if self.is_file else 4) if flush_frames is None else flush_frames
        self._cut = WindowCut(window_px, window_at_px)
        self.window_shape = self._cut.window_shape
        self.window_at_px = window_at_px
        # a source that cannot be opened is reported in one line: OpenCV's and FFmpeg's
        # own warnings about it (several lines, written by C code) are dropped while opening
        with _native_stderr_silenced():
            self._cap = cv2.VideoCapture(self.source)
            opened = self._cap.isOpened()
        if not opened:
            raise ConfigError(f"camera {source!r}: OpenCV cannot open it")
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        #: frames per second the source reports (0 if it does not say)
        self.fps = fps if np.isfinite(fps) and fps > 0 else 0.0
        #: frames grabbed so far
        self.frames = 0
        fw = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        fh = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        if fw > 0 and fh > 0:  # a window that does not fit fails before the first frame
            try:
                self._cut.check((fh, fw))
            except ConfigError:
                self._cap.release()
                raise

    def grab(self) -> Frame:
        """The next frame: window (H, W) uint8 grey, its time and the full frame (RGB)."""
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            if self.is_file:
                raise CameraEnded(f"the video {self.source!r} ended after {self.frames} frames")
            raise DeviceError(f"camera {self.source!r} gave no frame after {self.frames}")
        t = self.frames / self.fps if self.is_file and self.fps else time.monotonic()
        self.frames += 1
        if bgr.ndim == 3 and bgr.shape[2] == 3:
            grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
            full = np.ascontiguousarray(bgr[:, :, ::-1])
        else:
            grey = bgr if bgr.ndim == 2 else bgr[:, :, 0]
            full = grey
        if grey.dtype != np.uint8:
            raise DeviceError(f"camera {self.source!r} gives {grey.dtype} pixels, not 8-bit")
        return Frame(self._cut(grey.astype(np.uint8, copy=False)), float(t),
                     np.asarray(full, dtype=np.uint8))  # fmt: skip

    def window(self) -> NDArray[np.uint8]:
        """The window now: of the first frame after the ``flush_frames`` buffered ones."""
        for _ in range(self.flush_frames):
            if not self._cap.grab():
                break  # the read below reports the stopped source
        return self.grab().window

    def close(self) -> None:
        self._cap.release()

    def __enter__(self) -> OpenCVCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
