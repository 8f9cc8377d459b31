"""Hand-eye geometry handed to the 2-D baselines (an advantage the eigenspace lacks).

The image-registration baselines (phase correlation, ECC, photometric
servoing with the analytic interaction matrix) measure a 2-D warp in pixels;
turning it into a robot displacement needs the pixel-to-metre scale and the
image-axis to robot-axis mapping, i.e. a hand-eye calibration.  The
eigenspace needs none of this.  The benchmark hands the baselines the *true*
scale (``rig.World.metres_per_pixel``) and the axis mapping and rotation
centre fitted by least squares against ground-truth displacements of the
learning images (:func:`fit_calibration`), so their errors are their own and
not a calibration's.

Model (camera looking along the hand's rotation axis at a plane):
a plane point ``p`` (world x, y relative to the hand's rotation axis at
q = 0, metres) is seen with the hand displaced by ``q = (x, y, theta)`` at the
window pixel (u = column, v = row)::

    u = c + P R(-theta) (p - t) / s,     t = (x, y)

with ``s`` metres per pixel, ``P`` (2, 2) orthogonal (det +1 or -1: a
camera looking down mirrors the world plane) and ``c`` the pixel on which the
rotation axis projects.  Hence the warp from the desired image (q = 0) to the
current one is Euclidean, ``u' = R(phi) (u - c) + c - P R(-theta) t / s``, with
``phi = -det(P) theta``; :meth:`Calibration.warp` and
:meth:`Calibration.q_from_warp` convert between the two.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def rot2(angle: float) -> np.ndarray:
    """2-D rotation matrix (2, 2) by ``angle`` radians (counter-clockwise)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class Calibration:
    """True pixel scale and image/robot axis mapping of the window.

    Attributes
    ----------
    metres_per_pixel : float
        Footprint of one window pixel on the object plane at q = 0 [m/px].
    P_image_world : ndarray of shape (2, 2)
        Orthogonal matrix taking a plane vector in world (x, y) [m] to the
        window pixel vector (du, dv) [px] times ``metres_per_pixel``.
    centre_px : ndarray of shape (2,)
        Window pixel (u, v) on which the hand's rotation axis projects [px].
    """

    metres_per_pixel: float
    P_image_world: np.ndarray
    centre_px: np.ndarray

    def __post_init__(self) -> None:
        if not (np.isfinite(self.metres_per_pixel) and self.metres_per_pixel > 0):
            raise ValueError(f"metres_per_pixel must be > 0, got {self.metres_per_pixel}")
        P = np.asarray(self.P_image_world, dtype=float)
        if P.shape != (2, 2) or not np.allclose(P @ P.T, np.eye(2), atol=1e-6):
            raise ValueError(f"P_image_world must be a (2, 2) orthogonal matrix, got {P.tolist()}")
        c = np.asarray(self.centre_px, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"centre_px must be a finite (2,) pixel position, got {c}")
        object.__setattr__(self, "P_image_world", P)
        object.__setattr__(self, "centre_px", c)

    @property
    def det(self) -> float:
        """+1 when the image is not mirrored w.r.t. the world plane, -1 when it is."""
        return float(np.sign(np.linalg.det(self.P_image_world)))

    def warp(self, x: float, y: float, theta: float) -> np.ndarray:
        """Warp (2, 3) mapping desired-image pixels to current-image pixels at q."""
        phi = -self.det * theta
        R = rot2(phi)
        c = self.centre_px
        b = c - R @ c - self.P_image_world @ rot2(-theta) @ np.array([x, y]) / self.metres_per_pixel
        return np.hstack([R, b[:, None]])

    def q_from_warp(self, W: np.ndarray) -> tuple[float, float, float]:
        """Hand displacement (x [m], y [m], theta [rad]) from a Euclidean warp (2, 3).

        ``W`` maps desired-image pixels to current-image pixels (OpenCV's ECC
        convention: ``desired(u) ~ current(W u)``).
        """
        W = np.asarray(W, dtype=float)
        phi = float(np.arctan2(W[1, 0] - W[0, 1], W[0, 0] + W[1, 1]))
        theta = -self.det * phi
        R = rot2(phi)
        c = self.centre_px
        t = self.metres_per_pixel * rot2(theta) @ self.P_image_world.T @ (c - R @ c - W[:, 2])
        return float(t[0]), float(t[1]), theta

    def q_from_shift(self, shift_px: Sequence[float]) -> tuple[float, float]:
        """Hand translation (x, y) [m] from a pure image shift (du, dv) [px], theta = 0."""
        d = np.asarray(shift_px, dtype=float)
        t = -self.metres_per_pixel * self.P_image_world.T @ d
        return float(t[0]), float(t[1])

    def pixel_velocity(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """d(u, v)/d(x, y, theta) at q = 0 for pixels (u, v): shape (N, 2, 3) [px/m, px/rad].

        Used for the analytic photometric interaction matrix (the point
        interaction matrix of Collewet and Marchand, here for planar motion).
        """
        P = self.P_image_world
        d_dt = -P / self.metres_per_pixel  # (2, 2): d u / d (x, y)
        # d u / d theta at theta = 0: d/dphi [R(phi)(u - c)] * dphi/dtheta
        # (the translation term P R(-theta) t is zero at t = 0).
        du = np.stack([-(v - self.centre_px[1]), u - self.centre_px[0]], axis=-1) * (-self.det)
        out = np.empty((u.size, 2, 3))
        out[:, :, :2] = d_dt[None]
        out[:, :, 2] = du.reshape(-1, 2)
        return out


def fit_calibration(
    warps: Sequence[np.ndarray],
    qs: np.ndarray,
    *,
    metres_per_pixel: float,
) -> Calibration:
    """Fit the axis mapping and rotation centre from warps at known displacements.

    Parameters
    ----------
    warps : sequence of ndarray (2, 3)
        Measured Euclidean warps desired -> current image (e.g. by ECC on
        learning images at small displacements).
    qs : ndarray of shape (n, 3)
        Ground-truth (x [m], y [m], theta [rad]) of each warp.
    metres_per_pixel : float
        The true scale; it is not fitted.

    Returns
    -------
    Calibration
        With ``P_image_world`` the nearest orthogonal matrix to the
        least-squares fit.

    Notes
    -----
    Per warp, ``b = (I - R(phi)) c - P R(-theta) t / s`` is linear in the six
    unknowns (P, c); phi is taken from the measured warp.
    """
    qs = np.asarray(qs, dtype=float)
    if qs.ndim != 2 or qs.shape[1] != 3 or len(warps) != len(qs) or len(qs) < 3:
        raise ValueError("fit_calibration needs >= 3 warps and qs of shape (n, 3)")
    rows, rhs = [], []
    for W, (x, y, th) in zip(warps, qs, strict=True):
        W = np.asarray(W, dtype=float)
        phi = np.arctan2(W[1, 0] - W[0, 1], W[0, 0] + W[1, 1])
        a = rot2(-th) @ np.array([x, y]) / metres_per_pixel  # (2,)
        IR = np.eye(2) - rot2(phi)
        # unknowns z = (P00, P01, P10, P11, c0, c1); b_i = sum_j -P_ij a_j + (IR c)_i
        for i in range(2):
            row = np.zeros(6)
            row[2 * i : 2 * i + 2] = -a
            row[4:] = IR[i]
            rows.append(row)
            rhs.append(W[i, 2])
    A = np.asarray(rows)
    z, *_ = np.linalg.lstsq(A, np.asarray(rhs), rcond=None)
    U, _, Vt = np.linalg.svd(z[:4].reshape(2, 2))
    P = U @ Vt
    has_rotation = np.ptp(qs[:, 2]) > 0
    centre = z[4:] if has_rotation else np.zeros(2)
    return Calibration(metres_per_pixel=metres_per_pixel, P_image_world=P, centre_px=centre)
