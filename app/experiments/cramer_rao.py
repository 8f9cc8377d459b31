"""The Cramer-Rao bound of a learned window at the desired pose q = 0.

What the window's pixels can tell about q, whatever the estimator: the image
Jacobian J = dI/dq at q = 0 from noise-free renders of the rig (the model's
scene, robot, window and exposure) along each DOF, and the sensor's noise
variance per pixel (``rig.sensor_noise_var``: shot, read and 8-bit quantisation
noise) give the Fisher information I = J^T diag(1 / var) J of one image, and
sqrt(diag(I^-1)) is the smallest standard deviation an unbiased estimate of q
from one image can have.  A closed loop that ends at q = 0 is judged against it:
its last move acts on one noisy image.

J is the least-squares slope of each pixel over 3 renders on each side of q = 0
per DOF (:data:`MOTION_PX` apart).  The Fisher matrix itself is
:func:`eigenspace.learnability.learnability`'s (the brightness direction removed
as eq. (3) does, the same units), fed a 3 x ... x 3 grid around q = 0 whose
axis neighbours of the centre are c -+ h J: with three samples per axis the
centre is the only interior point and its central differences read only those
(the other entries hold the centre and are never read).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import rig
from eigenspace.learnability import Learnability, learnability

from .config import ANGLE_DOFS, LearnConfig
from .learning import rig_config, to_full_q

__all__ = ["CramerRao", "cramer_rao_at_zero", "default_steps"]

#: Difference step: the DOF's largest image motion in the window per step [px]; the slope
#: is fitted over 1..3 steps each side.  The renderer's output is piecewise constant below
#: a pixel (texel lookups, 8-bit), which decorrelates nearly parallel columns of J (x and
#: ry, y and rx) at small steps and so lowers their bound: on the pcb at 256 px (arm6, 6
#: DOF) the x bound is 0.17 / 0.34 / 0.47 um at 0.05 / 0.1 / 0.15 px per step, while z and
#: rz agree within 30 %.  0.1 px (at most 0.3 px, where the pcb's texture is still
#: linear to ~10 %) is the compromise; the bound is good to a factor of about 1.5.
MOTION_PX = 0.1
#: Renders on each side of q = 0 per DOF (at 1..k steps) for the least-squares slope.
_LINE_STEPS = 3


@dataclass(frozen=True)
class CramerRao:
    """The bound at q = 0, in report units (mm for x, y, z; deg for angles).

    Attributes
    ----------
    dofs : tuple of str
    units : tuple of str
    std : tuple of float
        Cramer-Rao standard deviation per DOF (inf: the window cannot see it).
    translation_mm : float
        sqrt of the summed variances of the length DOFs (the bound on the RMS of the
        translation-error norm).
    rotation_deg : float
        The same over the angle DOFs (0 when there are none).
    condition : float
        sqrt(largest / smallest eigenvalue) of the Fisher matrix in report units.
    step : tuple of float
        Central-difference step per DOF [report units].
    """

    dofs: tuple[str, ...]
    units: tuple[str, ...]
    std: tuple[float, ...]
    translation_mm: float
    rotation_deg: float
    condition: float
    step: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON form: ``std`` keyed by DOF, ``units``, the two norms, ``condition``, ``step``."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "std": {d: num(s) for d, s in zip(self.dofs, self.std, strict=True)},
            "units": dict(zip(self.dofs, self.units, strict=True)),
            "translation_mm": num(self.translation_mm),
            "rotation_deg": num(self.rotation_deg),
            "condition": num(self.condition),
            "step": dict(zip(self.dofs, self.step, strict=True)),
        }

    def describe(self) -> str:
        """One line for a terminal."""
        parts = ", ".join(
            f"{d} {s:.2g} {u}" for d, s, u in zip(self.dofs, self.std, self.units, strict=True)
        )
        return f"Cramer-Rao std at q = 0 (sensor noise): {parts}"


def default_steps(config: LearnConfig, motion_px: float = MOTION_PX) -> np.ndarray:
    """Central-difference steps per DOF (m or rad) that move the image by ``motion_px``.

    At most ``motion_px`` anywhere in the window at q = 0: a translation across the
    view moves every pixel by h / footprint; z scales about the centre, tilts (rx, ry)
    move the view by about the working distance times the angle, and turns about the
    optical axis (theta, rz) move the window's corner (radius w / sqrt(2) px) the most.
    """
    px_m = rig.camera.PIXEL_FOOTPRINT
    corner_px = config.window_px / math.sqrt(2.0)
    per_dof = {
        "x": motion_px * px_m,
        "y": motion_px * px_m,
        "z": motion_px / corner_px * rig.camera.WORKING_DISTANCE,
        "rx": motion_px * px_m / rig.camera.WORKING_DISTANCE,
        "ry": motion_px * px_m / rig.camera.WORKING_DISTANCE,
        "theta": motion_px / corner_px,
        "rz": motion_px / corner_px,
    }
    return np.array([per_dof[d] for d in config.dofs])


def cramer_rao_from_learnability(report: Learnability, step: np.ndarray) -> CramerRao:
    """:class:`CramerRao` from a :class:`Learnability` of a 3-per-axis grid around q = 0."""
    std = tuple(float(v) for v in report.predicted_std_q0)
    lengths = [s for s, u in zip(std, report.units, strict=True) if u == "mm"]
    angles = [s for s, u in zip(std, report.units, strict=True) if u == "deg"]
    return CramerRao(
        dofs=report.dofs,
        units=report.units,
        std=std,
        translation_mm=float(math.sqrt(sum(s * s for s in lengths))),
        rotation_deg=float(math.sqrt(sum(s * s for s in angles))),
        condition=float(report.condition),
        step=tuple(float(h * f) for h, f in zip(step, report.scale, strict=True)),
    )


def cramer_rao_at_zero(
    config: LearnConfig, *, step: Sequence[float] | None = None, workers: int | None = 1
) -> CramerRao:
    """The Cramer-Rao bound of ``config``'s window at q = 0 (see the module docstring).

    Parameters
    ----------
    config : LearnConfig
        The model's learn config (scene, robot, window, DOFs, exposure); its sensor
        noise setting is ignored: the Jacobian is taken noise-free and the noise
        model is the rig's.
    step : sequence of m floats, optional
        Central-difference step per DOF (m or rad); default :func:`default_steps`.
    workers : int or None
        Render processes (1: in this process; the 2 m + 1 renders are few).

    Returns
    -------
    CramerRao
    """
    m = len(config.dofs)
    h = default_steps(config) if step is None else np.asarray(step, dtype=np.float64)
    if h.shape != (m,) or not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise ValueError(f"step must be {m} positive numbers, got {step!r}")
    # the centre, then t = -k..k (not 0) steps along each DOF
    t = np.array([i for i in range(-_LINE_STEPS, _LINE_STEPS + 1) if i != 0], dtype=np.float64)
    qs = np.zeros((1 + m * t.size, m))
    for j in range(m):
        qs[1 + j * t.size : 1 + (j + 1) * t.size, j] = t * h[j]
    renders = np.asarray(
        rig.acquire(rig_config(config, noise=False), to_full_q(qs, config.dofs), workers=workers),
        dtype=np.float64,
    )
    centre = renders[0]
    # the slope of each pixel along each DOF by least squares over the line of renders
    # (symmetric: the second-order term cancels), then c -+ h J as the central difference
    # learnability takes; the least squares averages the renderer's 8-bit rounding down
    lines = renders[1:].reshape(m, t.size, *centre.shape)
    slope = np.einsum("i,jihw->jhw", t, lines) / float(t @ t)  # per step h_j
    # the 3^m grid (C order, last DOF fastest): entry (1, ..., 1 +- 1 on axis j, ..., 1)
    shape = (3,) * m
    which = np.zeros(shape, dtype=np.int64)  # every entry the centre ...
    for j in range(m):
        idx = [1] * m
        idx[j] = 0
        which[tuple(idx)] = 1 + 2 * j
        idx[j] = 2
        which[tuple(idx)] = 2 + 2 * j
    stack = np.empty((1 + 2 * m, *centre.shape))
    stack[0] = centre
    stack[1::2] = centre - slope
    stack[2::2] = centre + slope
    images = stack[which.reshape(-1)]
    scale = [math.degrees(1.0) if d in ANGLE_DOFS else 1e3 for d in config.dofs]
    units = ["deg" if d in ANGLE_DOFS else "mm" for d in config.dofs]
    report = learnability(
        images,
        [np.array([-v, 0.0, v]) for v in h],
        rig.sensor_noise_var,
        dofs=config.dofs,
        units=units,
        scale=scale,
        noisy=False,  # noise-free renders: nothing to remove from the differences
    )
    return cramer_rao_from_learnability(report, h)
