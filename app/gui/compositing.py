"""The camera panel's images: the outlined live frame, the pasted window, the model's input."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["model_input", "outline_window", "paste_window", "to_u8"]

_OUTLINE_RGB = (255, 60, 40)


def to_u8(image: NDArray[np.floating]) -> NDArray[np.uint8]:
    """Linear map of an image's [min, max] to [0, 255] for display."""
    a = np.asarray(image, dtype=np.float64)
    lo, hi = float(a.min()), float(a.max())
    if hi <= lo:
        return np.zeros(a.shape, np.uint8)
    return np.clip((a - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)


def outline_window(
    rgb: NDArray[np.uint8], box: tuple[float, float, float, float]
) -> NDArray[np.uint8]:
    """A copy of the camera image (H, W, 3) with the learning window ``(u0, v0, w, h)`` [px] outlined."""
    import cv2

    out = np.ascontiguousarray(rgb).copy()
    u0, v0, w, h = (round(v) for v in box)
    cv2.rectangle(
        out, (u0, v0), (u0 + w - 1, v0 + h - 1), _OUTLINE_RGB, max(1, out.shape[1] // 256)
    )
    return out


def paste_window(
    rgb: NDArray[np.uint8], box: tuple[float, float, float, float], window: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    """The last full camera image with a newer window (h', w') pasted into its box, outlined."""
    import cv2

    out = np.ascontiguousarray(rgb).copy()
    u0, v0, w, h = (round(v) for v in box)
    patch = cv2.resize(np.asarray(window), (w, h), interpolation=cv2.INTER_AREA)
    out[v0 : v0 + h, u0 : u0 + w] = patch[:, :, None]
    return outline_window(out, box)


def model_input(window: NDArray[np.uint8], prefilter: Any) -> NDArray[np.float64]:
    """What the model projects (H, W): the window after the model's prefilter, at unit energy.

    Parameters
    ----------
    window : ndarray of shape (H, W), uint8
    prefilter : eigenspace.Prefilter or None
        The model's prefilter (None: eq. 3 alone).
    """
    from eigenspace.normalize import normalize

    win = np.asarray(window, dtype=np.float64)
    if not np.any(win):
        return win  # a black window has no unit-energy form; show it black
    return normalize(win[None], prefilter).reshape(win.shape)  # prefilter, then eq. (3)
