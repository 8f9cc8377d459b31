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
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["gauss_newton_covariance"]


def gauss_newton_covariance(
    jtj: np.ndarray, distance: float, dims: int, floor_variance: float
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
    return var * inv
