"""The camera panel's images: the outlined live frame, the pasted window, the model's input."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["model_input", "model_view", "outline_quad", "outline_window", "paste_window", "to_u8"]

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


def model_view(model: Any, window: NDArray[np.uint8]) -> tuple[NDArray[np.float64], Any]:
    """What the model projects of the camera's window, and where in it (for display).

    Returns
    -------
    shown : ndarray of shape (h, w)
        :func:`model_input` of the window; for a model whose window follows the object
        (``model.registration``), of the window its registration found, which is
        smaller than the camera's (the margin around it) and moves with the object.
    quad : ndarray of shape (4, 2) or None
        That window's corners (x, y) [px of ``window``]: top left, top right, bottom
        left, bottom right; None for a fixed window, or when the registration lost the
        object (the whole window is then shown).
    """
    from eigenspace.registered import registered_view

    prefilter = None if model is None else model.prefilter
    if model is None or getattr(model, "registration", None) is None:
        return model_input(window, prefilter), None
    view = registered_view(model, window)
    if view is None:
        return model_input(window, prefilter), None
    # the binned model's window is already blurred by the registration (its prefilter None)
    return model_input(view.window, prefilter), view.corners


def outline_quad(
    rgb: NDArray[np.uint8],
    box: tuple[float, float, float, float],
    quad: NDArray[np.float64],
    window_shape: tuple[int, int],
) -> NDArray[np.uint8]:
    """A copy of the camera image with a quadrilateral outlined.

    ``quad``'s corners (x, y) are pixels of the camera's window (``window_shape``, h x w),
    top left, top right, bottom left, bottom right; the window is shown at ``box``
    (u0, v0, w, h) of ``rgb``, which may be scaled (the camera panel's image is smaller
    than the sensor's).
    """
    import cv2

    out = np.ascontiguousarray(rgb).copy()
    u0, v0, bw, bh = box
    scale = np.array([bw / window_shape[1], bh / window_shape[0]])
    # pixel centres: window pixel x covers [x - 1/2, x + 1/2], box pixel u likewise
    pts = (np.asarray(quad, dtype=np.float64)[[0, 1, 3, 2]] + 0.5) * scale - 0.5 + (u0, v0)
    cv2.polylines(
        out, [np.round(pts).astype(np.int32)], True, _OUTLINE_RGB, max(1, out.shape[1] // 256)
    )
    return out
