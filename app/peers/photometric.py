"""Direct photometric visual servoing (Collewet and Marchand), a closed-loop baseline.

The classic of the field: the visual feature is the image itself, the error
is the pixel-intensity difference to the desired image ``e = I - I*``, and the
robot is moved by the Levenberg-Marquardt-style law of Collewet and Marchand
(Photometric visual servoing, IEEE T-RO 2011)::

    dq = -lambda (H + mu diag(H))^-1 L^T e,     H = L^T L

with ``L = dI/dq`` the (N, m) interaction matrix at the desired pose.  After
each move it looks again, until the commanded step is negligible.  ``L`` is
estimated from the learning images (least squares over the learning images
one grid step around q = 0: the finite differences of the brief), or, with
``jacobian="gradient"``, analytically from the desired image's gradient and
the true hand-eye calibration (``L = -grad I* . du/dq``, Collewet and
Marchand's ``L_I* = -grad I*^T L_x``), an advantage the eigenspace lacks.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Literal

import numpy as np

from app.peers.base import Estimate, MoveFn, as_float_image, check_dofs, within_range
from app.peers.calibration import Calibration


def learning_jacobian(
    images: np.ndarray, qs: np.ndarray, desired: np.ndarray, *, steps: int = 1
) -> np.ndarray:
    """Interaction matrix dI/dq (N, m) by least squares over learning images near q = 0.

    Parameters
    ----------
    images : ndarray (M, H, W)
        Learning images.
    qs : ndarray (M, m)
        Their displacements [m, rad].
    desired : ndarray (H, W)
        The desired image (q = 0).
    steps : int
        Use learning images within ``steps`` grid spacings of q = 0 on every dof.

    Raises
    ------
    ValueError
        When fewer than m + 1 learning images lie that close to q = 0, or
        they do not span every dof.
    """
    qs = np.asarray(qs, dtype=float)
    m = qs.shape[1]
    spacing = np.empty(m)
    for k in range(m):
        vals = np.unique(np.round(qs[:, k], 12))
        spacing[k] = np.min(np.diff(vals)) if len(vals) > 1 else np.inf
    near = np.all(np.abs(qs) <= steps * spacing * (1 + 1e-6), axis=1) & np.any(qs != 0, axis=1)
    if near.sum() < m + 1:
        raise ValueError(
            f"only {int(near.sum())} learning images within {steps} grid step(s) of q = 0; "
            f"need >= {m + 1} to estimate the interaction matrix"
        )
    if np.linalg.matrix_rank(qs[near]) < m:
        raise ValueError(
            "the learning images near q = 0 do not vary every dof independently; "
            "cannot estimate the interaction matrix"
        )
    ref = as_float_image(desired).ravel().astype(np.float64)
    B = np.stack([as_float_image(im).ravel() for im in np.asarray(images)[near]]) - ref
    Jt, *_ = np.linalg.lstsq(qs[near], B, rcond=None)  # (m, N): I_j - I* ~ q_j . J^T
    return Jt.T


def gradient_jacobian(
    desired: np.ndarray, dofs: Sequence[str], calibration: Calibration
) -> np.ndarray:
    """Analytic interaction matrix (N, m): ``-grad I*(u) . du/dq`` at q = 0."""
    ref = as_float_image(desired).astype(np.float64)
    gv, gu = np.gradient(ref)  # d/drow, d/dcol
    h, w = ref.shape
    vv, uu = np.meshgrid(np.arange(h, dtype=float), np.arange(w, dtype=float), indexing="ij")
    vel = calibration.pixel_velocity(uu.ravel(), vv.ravel())  # (N, 2, 3)
    grad = np.stack([gu.ravel(), gv.ravel()], axis=1)  # (N, 2)
    J3 = -np.einsum("ni,nik->nk", grad, vel)  # (N, 3) for x, y, theta
    cols = {"x": 0, "y": 1, "theta": 2}
    return J3[:, [cols[d] for d in dofs]]


class PhotometricServo:
    """Closed-loop photometric servoing; see the module docstring.

    Parameters
    ----------
    images : ndarray (M, H, W)
        Learning images (used for ``jacobian="learning"``).
    qs : ndarray (M, m)
        Their displacements [m, rad], in ``dofs`` order.
    desired : ndarray (H, W)
        The desired image.
    dofs : sequence of str
    half_range : sequence of float
        Learned half range per dof [m, rad]; estimates outside it are not ok.
    jacobian : {"learning", "gradient"}
        How the interaction matrix is obtained.
    calibration : Calibration, optional
        Required for ``jacobian="gradient"``.
    gain : float
        lambda of the control law.
    mu : float
        Levenberg-Marquardt damping of the control law.
    max_iterations : int
        Moves before giving up (flagged not ok).
    step_tol : float
        Converged when every |step_k| < step_tol * half_range_k.
    max_residual : float
        ok only if the final ||I - I*|| / ||I* - mean(I*)|| is below this
        (a converged local minimum with a large residual is flagged).
    """

    name = "photometric"

    def __init__(
        self,
        images: np.ndarray,
        qs: np.ndarray,
        desired: np.ndarray,
        *,
        dofs: Sequence[str],
        half_range: Sequence[float],
        jacobian: Literal["learning", "gradient"] = "learning",
        calibration: Calibration | None = None,
        gain: float = 1.0,
        mu: float = 0.01,
        max_iterations: int = 30,
        step_tol: float = 1e-3,
        max_residual: float = 0.5,
    ) -> None:
        self.dofs = check_dofs(dofs)
        self.half_range = np.asarray(half_range, dtype=float)
        if self.half_range.shape != (len(self.dofs),):
            raise ValueError(f"half_range needs one value per dof {self.dofs}")
        if not 0 < gain <= 2:
            raise ValueError(f"gain must be in (0, 2], got {gain}")
        self._desired = as_float_image(desired).astype(np.float64)
        self._shape = self._desired.shape
        if jacobian == "learning":
            L = learning_jacobian(images, qs, desired)
        elif jacobian == "gradient":
            if calibration is None:
                raise ValueError('jacobian="gradient" needs the calibration')
            L = gradient_jacobian(desired, self.dofs, calibration)
        else:
            raise ValueError(f'jacobian must be "learning" or "gradient", got {jacobian!r}')
        self.jacobian = jacobian
        H = L.T @ L
        # the LM control matrix is constant (L at the desired pose): precompute it
        self._K = np.linalg.solve(H + mu * np.diag(np.diag(H)), L.T)  # (m, N)
        self.gain = gain
        self.max_iterations = max_iterations
        self.step_tol = step_tol
        self.max_residual = max_residual
        centred = self._desired - self._desired.mean()
        self._ref_norm = float(np.linalg.norm(centred)) or 1.0

    def _error(self, image: np.ndarray) -> np.ndarray:
        return (as_float_image(image, shape=self._shape).astype(np.float64) - self._desired).ravel()

    def servo(self, image: np.ndarray, move: MoveFn) -> Estimate:
        """Servo to the desired image; returns minus the sum of commanded moves."""
        t_compute = 0.0
        t0 = time.perf_counter()
        e = self._error(image)
        total = np.zeros(len(self.dofs))
        converged = False
        iterations = 0
        reason = ""
        while iterations < self.max_iterations:
            step = -self.gain * (self._K @ e)
            t_compute += time.perf_counter() - t0
            new_image = move(step)
            t0 = time.perf_counter()
            iterations += 1
            total += step
            e = self._error(new_image)
            if np.all(np.abs(step) < self.step_tol * self.half_range):
                converged = True
                break
            if not within_range(-total, 2.0 * self.half_range, margin=0.0):
                reason = "diverged beyond twice the learned range"
                break
        else:
            reason = f"not converged after {self.max_iterations} moves"
        residual = float(np.linalg.norm(e)) / self._ref_norm
        q = -total
        ok = converged and within_range(q, self.half_range)
        if ok and residual > self.max_residual:
            ok, reason = False, f"converged to a residual {residual:.2f} > {self.max_residual}"
        elif converged and not ok:
            reason = "estimate outside the learned range"
        t_compute += time.perf_counter() - t0
        info: dict = {"iterations": iterations, "residual": residual, "compute_s": t_compute}
        if reason:
            info["reason"] = reason
        return Estimate(q=q, ok=ok, info=info)
