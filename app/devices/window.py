"""The fixed window cut out of a camera's frames (shared by the OpenCV and TCP cameras)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from app.experiments.errors import ConfigError

__all__ = ["WindowCut"]


class WindowCut:
    """Cuts an (H, W) window centred at ``centre_px`` (default the frame's centre).

    The box is fixed by the first frame; a frame of another size later is a
    :class:`ConfigError` (a camera that changed its resolution).

    Parameters
    ----------
    window_px : int or (height, width)
    centre_px : (x, y), optional
        The window's centre in frame pixels (column, row).
    """

    def __init__(
        self, window_px: int | tuple[int, int], centre_px: tuple[int, int] | None = None
    ) -> None:
        h, w = (window_px, window_px) if isinstance(window_px, int) else window_px
        self.window_shape = (int(h), int(w))
        self.centre_px = centre_px
        self._frame_shape: tuple[int, int] | None = None
        self._origin = (0, 0)

    def check(self, frame_shape: tuple[int, int]) -> tuple[int, int]:
        """The box's origin (u0, v0) in frames of ``frame_shape`` (rows, columns).

        Raises ConfigError if the window does not fit.
        """
        h, w = self.window_shape
        fh, fw = (int(v) for v in frame_shape[:2])
        x, y = self.centre_px if self.centre_px is not None else (fw // 2, fh // 2)
        u0, v0 = x - w // 2, y - h // 2
        if u0 < 0 or v0 < 0 or u0 + w > fw or v0 + h > fh:
            raise ConfigError(
                f"a {w}x{h} px window centred at {x},{y} does not fit in the {fw}x{fh} px "
                "frames of the camera (give --window-at X,Y)"
            )
        return u0, v0

    def __call__(self, grey: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The window of one (Hf, Wf) grey frame, (H, W) uint8."""
        if self._frame_shape != grey.shape[:2]:
            if self._frame_shape is not None:
                fh, fw = self._frame_shape
                raise ConfigError(
                    f"the camera's frames changed from {fw}x{fh} to "
                    f"{grey.shape[1]}x{grey.shape[0]} px"
                )
            self._origin = self.check((grey.shape[0], grey.shape[1]))
            self._frame_shape = (grey.shape[0], grey.shape[1])
        u0, v0 = self._origin
        h, w = self.window_shape
        return np.ascontiguousarray(grey[v0 : v0 + h, u0 : u0 + w])
