"""Photometric (direct) visual servoing in up to six DOF, with the luminance interaction matrix.

The visual feature is the image itself (Collewet and Marchand, Photometric
visual servoing, IEEE T-RO 2011; ViSP's ``vpFeatureLuminance``).  Under
brightness constancy a pixel at normalised image point ``(x, y)`` with depth
``Z`` changes, when the camera moves with twist ``v = (v, w)`` (camera frame:
x right, y down, z along the optical axis), at the rate ``dI/dt = L_I v`` with

    L_I = -(I_x L_x + I_y L_y),

``I_x = f_x dI/du``, ``I_y = f_y dI/dv`` the image gradient in normalised
units and ``L_x``, ``L_y`` the two rows of the point interaction matrix::

    L_x = [-1/Z,    0, x/Z,     x y, -(1 + x^2),  y]
    L_y = [   0, -1/Z, y/Z, 1 + y^2,      -x y,  -x]

A robot moves over named DOF ``q`` rather than a free twist: with ``J`` the
(6, m) Jacobian of the camera twist with respect to ``q`` at the desired pose
(:func:`camera_jacobian`), the interaction matrix over ``q`` is ``L_I J``
(ViSP's ``cVe eJe``).  Both are taken at the desired image and depth, once;
the control law is Collewet and Marchand's Levenberg-Marquardt step::

    dq = -gain (H + mu diag(H))^-1 L^T (I - I*),     H = L^T L.

This module is pure numpy (no simulator): the images, the per-pixel depth of
the desired view and the intrinsics come from the caller.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from app.peers.base import Estimate, MoveFn, as_float_image

__all__ = [
    "LuminanceServo",
    "WindowIntrinsics",
    "camera_jacobian",
    "image_gradient",
    "luminance_interaction",
    "point_interaction",
    "servo_loop",
]

# fourth-order central difference (8 (I[+1] - I[-1]) - (I[+2] - I[-2])) / 12: exact
# for cubics, within 1 % of the true derivative up to 0.12 cycles/px (a 2-tap
# difference loses 5 % there), which keeps L within a few % of the rendered image's
_DERIV_TAPS = np.array([-1.0, 8.0]) / 12.0  # weights at offsets 2, 1
_REACH = 2


@dataclass(frozen=True)
class WindowIntrinsics:
    """Pinhole intrinsics of a window image [px].

    Pixel (row i, column j) has its centre at ``u = j + 0.5``, ``v = i + 0.5``;
    its normalised coordinates are ``x = (u - cx) / fx``, ``y = (v - cy) / fy``.
    """

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals) or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"intrinsics must be finite with fx, fy > 0, got {vals}")


def image_gradient(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dI/du, dI/dv) per pixel, shapes (H, W) each [grey level / px].

    A fourth-order central difference along columns (u) and rows (v); the
    two pixels at each edge are zero (outside every border used here).
    """
    img = np.asarray(image, dtype=np.float64)
    gu = np.zeros_like(img)
    gv = np.zeros_like(img)
    h, w = img.shape
    r = _REACH
    for k, wk in enumerate(_DERIV_TAPS[::-1], start=1):
        gu[:, r : w - r] += wk * (img[:, r + k : w - r + k] - img[:, r - k : w - r - k])
        gv[r : h - r, :] += wk * (img[r + k : h - r + k, :] - img[r - k : h - r - k, :])
    return gu, gv


def point_interaction(x: np.ndarray, y: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Point interaction matrices, shape (N, 2, 6): d(x, y)/dt = L v for twist v = (v, w).

    Parameters
    ----------
    x, y : ndarray of shape (N,)
        Normalised image coordinates.
    Z : ndarray of shape (N,)
        Depth along the optical axis (the length unit of v).
    """
    zi = 1.0 / Z
    zero = np.zeros_like(x)
    lx = np.stack([-zi, zero, x * zi, x * y, -(1.0 + x * x), y], axis=-1)
    ly = np.stack([zero, -zi, y * zi, 1.0 + y * y, -x * y, -x], axis=-1)
    return np.stack([lx, ly], axis=1)


def _border_mask(shape: tuple[int, int], border: int) -> np.ndarray:
    h, w = shape
    if border < _REACH + 1 or 2 * border >= min(h, w):
        raise ValueError(
            f"border must be >= {_REACH + 1} px (the derivative's reach) and leave pixels inside a "
            f"{h} x {w} window, got {border}"
        )
    mask = np.zeros(shape, dtype=bool)
    mask[border : h - border, border : w - border] = True
    return mask


def luminance_interaction(
    image: np.ndarray,
    depth: np.ndarray | float,
    intrinsics: WindowIntrinsics,
    *,
    border: int = 10,
) -> np.ndarray:
    """The luminance interaction matrix L_I (N, 6) of the pixels inside ``border``.

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Grey levels (any scale; L_I is in those units per unit of twist).
    depth : ndarray of shape (H, W) or float
        Depth Z of each pixel along the optical axis (positive), in the length
        unit of the twist's translation (metres for the rig).
    intrinsics : WindowIntrinsics
    border : int
        Pixels left out at each edge (ViSP's default is 10).

    Returns
    -------
    ndarray of shape (N, 6), N = (H - 2 border) (W - 2 border), row-major pixel order.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise ValueError(f"image must be (H, W), got shape {img.shape}")
    mask = _border_mask(img.shape, border)
    Z = np.broadcast_to(np.asarray(depth, dtype=np.float64), img.shape)
    zin = Z[mask]
    if not np.all(np.isfinite(zin)) or np.any(zin <= 0):
        raise ValueError("depth must be finite and positive at every pixel inside the border")
    gu, gv = image_gradient(img)
    h, w = img.shape
    vv, uu = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    x = (uu[mask] - intrinsics.cx) / intrinsics.fx
    y = (vv[mask] - intrinsics.cy) / intrinsics.fy
    ix = intrinsics.fx * gu[mask]
    iy = intrinsics.fy * gv[mask]
    lp = point_interaction(x, y, zin)
    return -(ix[:, None] * lp[:, 0, :] + iy[:, None] * lp[:, 1, :])


def camera_jacobian(
    T_world_camera: Callable[[np.ndarray], np.ndarray], m: int, steps: Sequence[float]
) -> np.ndarray:
    """Jacobian (6, m) of the camera twist (camera frame at q = 0) with respect to q at q = 0.

    Central differences of the pose: column k is ``log(T0^-1 T(+h e_k)) -
    log(T0^-1 T(-h e_k))`` over ``2 h``, with the translation expressed in
    the camera frame (first order: ``v = R0^T dp``) and the rotation as a
    rotation vector in that frame.

    Parameters
    ----------
    T_world_camera : callable
        ``q (m,) -> (4, 4)`` camera pose in the world (the robot's true kinematics).
    m : int
        Number of DOF.
    steps : sequence of float
        Difference step h per DOF (in q's units; small against the box).
    """
    T0 = np.asarray(T_world_camera(np.zeros(m)), dtype=np.float64)
    R0t = T0[:3, :3].T

    def twist(q: np.ndarray) -> np.ndarray:
        T = np.asarray(T_world_camera(q), dtype=np.float64)
        v = R0t @ (T[:3, 3] - T0[:3, 3])
        w = Rotation.from_matrix(R0t @ T[:3, :3]).as_rotvec()
        return np.concatenate([v, w])

    J = np.empty((6, m))
    for k in range(m):
        e = np.zeros(m)
        e[k] = float(steps[k])
        J[:, k] = (twist(e) - twist(-e)) / (2.0 * steps[k])
    return J


class LuminanceServo:
    """Closed-loop photometric servoing over m <= 6 named DOF; see the module docstring.

    Implements :class:`app.peers.base.ClosedLoopEstimator`.

    Parameters
    ----------
    desired : ndarray of shape (H, W)
        The desired image (uint8 or float grey levels).
    depth : ndarray of shape (H, W) or float
        True depth of the desired view [m] (along the optical axis).
    intrinsics : WindowIntrinsics
    jacobian : ndarray of shape (6, m)
        Camera twist per unit of q at q = 0 (:func:`camera_jacobian`).
    dofs : sequence of str
        Names of the m DOF (for reports).
    gain : float
        lambda of the control law (1: a full Levenberg-Marquardt step per image).
    mu : float
        Levenberg-Marquardt damping of the first move (Collewet and Marchand use 0.01).
    mu_factor : float
        After each move ``mu`` is multiplied by this when the image error fell and
        divided by it when it grew, within [``mu_min``, 1] (the classic
        Levenberg-Marquardt adaptation); 1 keeps ``mu`` fixed, as ViSP's example
        law does.  Damping slows the moves along the weakly observed directions
        (a tilt against a translation): on a textured plane at 120 mm through a
        256 px window, fixed ``mu = 0.01`` is still 0.2 mm off after 15 moves
        from 0.5 mm / 0.5 deg, where the adapted one reaches 0.005 mm in 8.
    mu_min : float
        Floor of the adapted ``mu``.
    border : int
        Pixels left out at each window edge.
    max_moves : int
        Moves before giving up.
    step_tol : ndarray of shape (m,)
        Converged once every |dq_k| < step_tol_k (q's units).
    """

    name = "photometric6"

    def __init__(
        self,
        desired: np.ndarray,
        depth: np.ndarray | float,
        intrinsics: WindowIntrinsics,
        jacobian: np.ndarray,
        *,
        dofs: Sequence[str],
        gain: float = 1.0,
        mu: float = 0.01,
        mu_factor: float = 0.1,
        mu_min: float = 1e-4,
        border: int = 10,
        max_moves: int = 10,
        step_tol: Sequence[float] | np.ndarray,
    ) -> None:
        self.dofs = tuple(dofs)
        m = len(self.dofs)
        J = np.asarray(jacobian, dtype=np.float64)
        if J.shape != (6, m) or not np.all(np.isfinite(J)):
            raise ValueError(f"jacobian must be a finite (6, {m}) array, got shape {J.shape}")
        if not 0 < gain <= 2:
            raise ValueError(f"gain must be in (0, 2], got {gain}")
        if mu < 0 or not 0 <= mu_min <= max(mu, mu_min) or not 0 < mu_factor <= 1:
            raise ValueError(
                f"need mu >= 0, mu_min >= 0 and 0 < mu_factor <= 1, got {mu}, {mu_min}, {mu_factor}"
            )
        if max_moves < 1:
            raise ValueError(f"max_moves must be >= 1, got {max_moves}")
        self.step_tol = np.asarray(step_tol, dtype=np.float64).reshape(m)
        ref = as_float_image(desired).astype(np.float64)
        if np.asarray(desired).dtype == np.uint8:
            ref = ref * 255.0  # grey levels, as ViSP's vpImage<unsigned char>
        self._shape = ref.shape
        self._mask = _border_mask(ref.shape, border)
        self._desired = ref[self._mask]
        L = luminance_interaction(ref, depth, intrinsics, border=border) @ J  # (N, m)
        rank = np.linalg.matrix_rank(L)
        if rank < m:
            raise ValueError(
                f"the desired image does not constrain every DOF (interaction matrix rank "
                f"{rank} < {m}): the window needs texture"
            )
        # L at the desired image is constant: only the m x m damping changes with mu
        self._H = L.T @ L
        self._L = L
        self.interaction = L
        self.mu = mu
        self.mu_factor = mu_factor
        self.mu_min = mu_min
        self.gain = gain
        self.max_moves = max_moves

    def _error(self, image: np.ndarray) -> np.ndarray:
        img = as_float_image(image, shape=self._shape).astype(np.float64)
        if np.asarray(image).dtype == np.uint8:
            img = img * 255.0
        return img[self._mask] - self._desired

    def _direction(self, e: np.ndarray, mu: float) -> np.ndarray:
        H = self._H
        return np.linalg.solve(H + mu * np.diag(np.diag(H)), self._L.T @ e)

    def step(self, image: np.ndarray) -> np.ndarray:
        """The first commanded move dq (m,) for an image (H, W) (damping ``mu``)."""
        return -self.gain * self._direction(self._error(image), self.mu)

    def servo(self, image: np.ndarray, move: MoveFn) -> Estimate:
        """Servo to the desired image; see :func:`servo_loop` (``info`` adds ``residual_rms``,
        grey levels, of the last image the law was given)."""
        state = {"mu": self.mu, "rms": float("nan"), "moves": 0}

        def step(img: np.ndarray) -> np.ndarray:
            e = self._error(img)
            rms = float(np.sqrt(np.mean(e**2)))
            if state["moves"] > 0 and self.mu_factor < 1.0:
                mu = state["mu"]
                grew = not rms < state["rms"]
                state["mu"] = (
                    min(1.0, mu / self.mu_factor) if grew else max(self.mu_min, mu * self.mu_factor)
                )
            state["rms"] = rms
            state["moves"] += 1
            return -self.gain * self._direction(e, state["mu"])

        est = servo_loop(step, image, move, max_moves=self.max_moves, step_tol=self.step_tol)
        return Estimate(est.q, est.ok, {**est.info, "residual_rms": state["rms"]})


def servo_loop(
    step: Callable[[np.ndarray], np.ndarray],
    image: np.ndarray,
    move: MoveFn,
    *,
    max_moves: int,
    step_tol: np.ndarray,
) -> Estimate:
    """Move by ``step(image)`` and look again, until a step is below ``step_tol`` or
    ``max_moves`` moves were made.

    Parameters
    ----------
    step : callable
        ``image (H, W) -> dq (m,)``, the control law.
    image : ndarray of shape (H, W)
        The first image.
    move : callable
        ``dq -> image`` (:data:`app.peers.base.MoveFn`).
    max_moves : int
    step_tol : ndarray of shape (m,)
        Converged once every |dq_k| < step_tol_k (that last step is not made).

    Returns
    -------
    Estimate
        ``q``: minus the sum of the moves made; ``ok``: converged; ``info``:
        ``moves``, ``converged``, ``ms_per_move`` (the control law's
        computation per move, renders excluded).
    """
    tol = np.asarray(step_tol, dtype=np.float64)
    total = np.zeros(len(tol))
    compute_s = 0.0
    moves = 0
    converged = False
    while moves < max_moves:
        t0 = time.perf_counter()
        dq = np.asarray(step(image), dtype=np.float64)
        compute_s += time.perf_counter() - t0
        if dq.shape != total.shape or not np.all(np.isfinite(dq)):
            raise ValueError(
                f"the control law gave {dq!r}, expected {total.shape[0]} finite values"
            )
        if moves > 0 and np.all(np.abs(dq) < tol):
            converged = True
            break
        image = move(dq)
        total += dq
        moves += 1
    info = {"moves": moves, "converged": converged, "ms_per_move": 1e3 * compute_s / max(moves, 1)}
    return Estimate(q=-total, ok=converged, info=info)
