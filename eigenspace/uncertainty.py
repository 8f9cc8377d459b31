"""The uncertainty of a located q: a Gauss-Newton covariance from the manifold's Jacobian.

At the estimate q^ of eq. (15), the manifold is locally f(q) ~ f(q^) + J (q - q^)
with J = df/dq (K x m).  If the projected image is f_c = f(q_true) + n with
noise n of covariance sigma^2 I in eigenspace, the least-squares estimate has

    Cov(q^) = sigma^2 (J^T J)^-1                                   (Gauss-Newton)

in the axes' units squared.

Which sigma.  Two sources were considered:

* the sensor's noise floor, as seen in the learning images: it is known
  only through the PCA (the smallest retained eigenvalue bounds it from
  above), and it misses every other reason an image leaves the manifold
  (interpolation error between learning samples, lighting and rendering
  differences, residual texture the K eigenvectors do not carry);
* the residual of this image: d^2 = ||f_c - f(q^)||^2 spreads over the
  K - m directions normal to the manifold, so sigma^2 = d^2 / (K - m) is the
  unbiased per-direction variance if the disturbance is isotropic in
  eigenspace.  It includes everything that moves the image off the manifold,
  and it grows for images the model explains badly (a partly occluded or
  out-of-range view), which is when a caller should trust q least.

The residual is used (``sigma_source="residual"``).  Its cost is that one
image's d^2 is a chi-square estimate with K - m degrees of freedom (K = 15,
m = 2: the predicted std scatters by about +-20% from image to image); its
assumption is that the tangential and normal parts of the disturbance have
the same variance per direction.  With K = m there is no residual direction
and the noise floor is used instead: lambda_K / M, the variance per image of
the least significant retained eigenvector (an upper bound of the noise).

What it does not cover: the interpolation error of the manifold between
learning samples is a deterministic function of q, mostly tangential, and is
not seen by one image's residual.  On a well-sampled manifold it is small
against the noise (tests/test_eigenspace_covariance.py: 64 px, 13 x 13 over
+-6 px, K = 10: measured / predicted std 1.5 over the box at sigma = 2, 0.75
at one pose); on a coarse one the error over the box exceeds the prediction
(32 px, 9 x 9, K = 6: 2.6x at sigma = 2, 1.6x at sigma = 6).

Calibration on held-out renders.  On the rendered scenes the interpolation
error is not small: it is nearly all of the error (pcb, 21 x 21, 128 px: the
same 200 poses give 0.028 mm std from noiseless images and 0.0013 mm between
two noise draws; socket, 13^3, 96 px: 0.30 mm against 0.058 mm), and the
residual, which sees only its part normal to the manifold, under-predicts it
by a factor that depends on the scene and the DOF (pcb 1.2-1.4, socket 3).
:func:`calibrate_covariance` measures that factor per DOF on held-out renders
of known displacement (the ones that also set the out-of-range threshold)
and the model scales its covariance by it (``covariance_scale``): Cov ->
D Cov D with D = diag(scale).  The residual still sets how the uncertainty
varies from image to image; the held-out renders set its level.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import EigenspaceError

__all__ = [
    "CovarianceCalibration",
    "calibrate_covariance",
    "checked_scale",
    "gauss_newton_covariance",
]

#: Held-out estimates needed before a per-DOF scale is trusted (fewer: no calibration).
MIN_CALIBRATION_IMAGES = 8


def gauss_newton_covariance(
    jtj: np.ndarray,
    distance: float,
    dims: int,
    floor_variance: float,
    scale: np.ndarray | None = None,
) -> np.ndarray:
    """Cov(q) = sigma^2 (J^T J)^-1 (see the module docstring).

    Parameters
    ----------
    jtj : ndarray of shape (m, m)
        J^T J at the estimate, J = df/dq (eigenspace units per axis unit).
    distance : float
        d of eq. (15) at the estimate.
    dims : int
        K, the eigenspace dimension.
    floor_variance : float
        sigma^2 used when K <= m (no residual direction).
    scale : ndarray of shape (m,), optional
        Per-DOF calibration factors of the std (:func:`calibrate_covariance`):
        the result is D Cov D with D = diag(scale).

    Returns
    -------
    ndarray of shape (m, m)
        In the axes' units squared; every entry +inf when J^T J is singular (a
        direction the window cannot see).
    """
    m = jtj.shape[0]
    dof = dims - m
    var = distance * distance / dof if dof > 0 else floor_variance
    try:
        inv = np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        return np.full((m, m), math.inf)
    if not np.all(np.isfinite(inv)) or np.any(np.diag(inv) < 0):
        return np.full((m, m), math.inf)
    cov = var * inv
    if scale is not None:
        d = np.asarray(scale, dtype=np.float64).reshape(m)
        cov = cov * d[:, None] * d[None, :]
    return cov


def checked_scale(scale: Any, m: int) -> np.ndarray | None:
    """``scale`` as a read-only (m,) float array of positive finite factors, or None.

    Raises
    ------
    EigenspaceError
        For another length, a non-finite or a non-positive factor.
    """
    if scale is None:
        return None
    out = np.array(scale, dtype=np.float64).reshape(-1)
    if out.shape != (m,) or not np.all(np.isfinite(out) & (out > 0)):
        raise EigenspaceError(f"covariance_scale must be {m} positive finite numbers, got {out!r}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class CovarianceCalibration:
    """Per-DOF scale of the predicted std, measured on held-out images of known q.

    Attributes
    ----------
    scale : ndarray of shape (m,) or None
        sqrt(mean err_j^2 / mean predicted var_j) per DOF; None when fewer than
        :data:`MIN_CALIBRATION_IMAGES` held-out estimates were usable.
    n_images : int
        Held-out estimates used (in range, with a finite covariance).
    measured_rms : ndarray of shape (m,)
        RMS error per DOF of those estimates [axis units] (nan when none).
    predicted_rms : ndarray of shape (m,)
        RMS of their uncalibrated predicted std per DOF [axis units].
    """

    scale: np.ndarray | None
    n_images: int
    measured_rms: np.ndarray
    predicted_rms: np.ndarray


def calibrate_covariance(
    model: Any, images: Sequence[np.ndarray] | np.ndarray, q_true: np.ndarray
) -> CovarianceCalibration:
    """Measure the model's covariance against held-out images of known displacement.

    Parameters
    ----------
    model : EigenspaceModel
        Its own ``covariance_scale`` is ignored (the uncalibrated prediction is measured).
    images : ndarray of shape (n, H, W)
        Held-out images, not among the learning images.
    q_true : ndarray of shape (n, m)
        Their true displacements, in the axes' units.

    Returns
    -------
    CovarianceCalibration
        ``model.replace(covariance_scale=cal.scale)`` is the calibrated model.
    """
    q = np.asarray(q_true, dtype=np.float64)
    imgs = np.asarray(images)
    if q.ndim != 2 or q.shape[0] != len(imgs):
        raise ValueError(
            f"q_true must be (n, m) with n = {len(imgs)} (one per image), got shape {q.shape}"
        )
    base = model.replace(covariance_scale=None) if model.covariance_scale is not None else model
    err2, var = [], []
    for image, qt in zip(imgs, q, strict=True):
        loc = base.locate(image)
        cov = loc.covariance
        if not loc.in_range or cov is None or not np.all(np.isfinite(np.diag(cov))):
            continue  # a flagged estimate is not acted on; an infinite one has no level
        err2.append((np.asarray(loc.q, dtype=np.float64) - qt) ** 2)
        var.append(np.clip(np.diag(cov), 0.0, None))
    m = q.shape[1]
    if not err2:
        nan = np.full(m, np.nan)
        return CovarianceCalibration(None, 0, nan, nan)
    e2, v = np.mean(err2, axis=0), np.mean(var, axis=0)
    ok = len(err2) >= MIN_CALIBRATION_IMAGES and bool(np.all(v > 0) and np.all(e2 > 0))
    scale = np.sqrt(e2 / v) if ok else None
    return CovarianceCalibration(scale, len(err2), np.sqrt(e2), np.sqrt(v))
