"""Appearance perturbations for the robustness benchmark.

Post-render (applied to the 8-bit window the rig returns):

* :func:`add_noise` -- extra Gaussian sensor noise of ``sigma`` grey levels on
  top of the rig's own shot + read noise, re-quantised to 8 bits;
* :func:`occlude` -- a square foreign patch covering a fraction of the window.

In the renderer (:class:`PerturbedWorld`, a :class:`rig.World`):

* ``light_tilt_deg`` -- the hand light's direction rotated by this angle about
  a horizontal axis perpendicular to it (a light mounted 10 deg off);
* ``empty`` -- the object (and the bodies attached to it) moved far below the
  table, so the window sees the empty table.

``rig.RigConfig`` has no options for these two yet, so this subclass
overrides the world's private ``_light`` / ``_apply_object``; it should move
into ``rig`` (fields ``light_tilt_deg`` and ``empty``) when the rig is free.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pybullet as p
from numpy.typing import NDArray

import rig

__all__ = ["PerturbedWorld", "add_noise", "occlude", "rotate_about"]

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


def rotate_about(v: NDArray[np.float64], axis: NDArray[np.float64], angle: float) -> NDArray[Any]:
    """Rodrigues rotation of vector ``v`` (3,) about unit ``axis`` (3,) by ``angle`` [rad]."""
    k = axis / np.linalg.norm(axis)
    return (
        v * np.cos(angle)
        + np.cross(k, v) * np.sin(angle)
        + k * float(k @ v) * (1.0 - np.cos(angle))
    )


class PerturbedWorld(rig.World):
    """A :class:`rig.World` with a tilted hand light and/or without the object.

    Parameters
    ----------
    config : rig.RigConfig
    light_tilt_deg : float
        Rotation of the light direction [deg] about the horizontal axis
        perpendicular to it (0: the rig's own light).
    empty : bool
        Remove the object: the window shows the empty table.
    """

    def __init__(
        self, config: rig.RigConfig, *, light_tilt_deg: float = 0.0, empty: bool = False
    ) -> None:
        self._tilt = float(np.radians(light_tilt_deg))
        self._empty = bool(empty)
        super().__init__(config)
        if self._empty:
            self._apply_object()

    def _light(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d, pos = super()._light()
        if self._tilt:
            axis = np.cross(d, [0.0, 0.0, 1.0])
            if np.linalg.norm(axis) < 1e-9:  # light straight above: tilt about x
                axis = np.array([1.0, 0.0, 0.0])
            d = rotate_about(d, axis, self._tilt)
        return d, pos

    def _apply_object(self) -> None:
        if not getattr(self, "_empty", False):
            super()._apply_object()
            return
        scene = self._scene
        bodies = [scene.body, *(b for b, _ in scene.extra_bodies)]
        if scene.turntable_body is not None:
            bodies.append(scene.turntable_body)
        for b in bodies:
            p.resetBasePositionAndOrientation(b, _FAR, (0, 0, 0, 1), physicsClientId=self._cid)
