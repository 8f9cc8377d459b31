"""Appearance perturbations for the robustness benchmark.

Post-render (applied to the 8-bit window the rig returns):

* :func:`add_noise` -- extra Gaussian sensor noise of ``sigma`` grey levels on
  top of the rig's own shot + read noise, re-quantised to 8 bits;
* :func:`occlude` -- a square foreign patch covering a fraction of the window.

In the renderer the rig's own options are used: ``RigConfig.gain``,
``ambient``, ``light_tilt_deg`` and ``empty``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["add_noise", "occlude"]

_FAR = (0.0, 0.0, -50.0)


def add_noise(image: NDArray[Any], sigma: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    """Add Gaussian noise of ``sigma`` grey levels and re-quantise to uint8."""
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"noise sigma must be >= 0 grey levels, got {sigma!r}")
    x = np.asarray(image, dtype=np.float64)
    if sigma > 0:
        x = x + rng.normal(0.0, sigma, x.shape)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def occlude(
    image: NDArray[Any], patch_source: NDArray[Any], fraction: float, rng: np.random.Generator
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """Paste a square of ``patch_source`` over ``fraction`` of the window at a random place.

    Parameters
    ----------
    image, patch_source : (H, W) uint8
        The window and a foreign image of the same size the patch is cut from
        (from the same place, so it is a plausible object, not a flat card).
    fraction : float
        Area fraction in [0, 1).

    Returns
    -------
    occluded : (H, W) uint8
    mask : (H, W) bool, True on the patch.
    """
    img = np.asarray(image)
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"occlusion fraction must be in [0, 1), got {fraction!r}")
    out = img.copy()
    mask = np.zeros(img.shape, dtype=bool)
    s = round(np.sqrt(fraction * img.size))
    if s == 0:
        return out, mask
    y = int(rng.integers(0, img.shape[0] - s + 1))
    x = int(rng.integers(0, img.shape[1] - s + 1))
    out[y : y + s, x : x + s] = np.asarray(patch_source)[y : y + s, x : x + s]
    mask[y : y + s, x : x + s] = True
    return out, mask
