"""Image-registration baselines against the desired image: phase correlation and ECC.

Both measure a 2-D warp between the desired image (q = 0) and the current
one and convert it to a hand displacement with the *true* pixel scale and
image/robot axis mapping (:class:`app.peers.calibration.Calibration`), an
advantage the eigenspace does not need.  Both are used as OpenCV documents
them: phase correlation with a Hanning window (``cv2.createHanningWindow``);
ECC (``cv2.findTransformECC``, ``MOTION_EUCLIDEAN``, Gaussian filter 5,
50 iterations or 1e-6) started, as its documentation asks for strong
displacements, from "an initial transformation that roughly aligns the
images": the phase-correlation shift.  The pyramid variant
``cv2.findTransformECCMultiScale`` is available (``pyramid=True``) but
converged less often on the rig's images (pcb: 14/40 against 40/40 trials
over the +-1 cm range), so it is not the default.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import cv2
import numpy as np

from app.peers.base import Estimate, as_float_image, check_dofs, nan_q, within_range
from app.peers.calibration import Calibration


class _AgainstDesired:
    """Shared set-up: the desired image, dofs, calibration and learned range."""

    def __init__(
        self,
        desired: np.ndarray,
        *,
        dofs: Sequence[str],
        calibration: Calibration,
        half_range: Sequence[float],
    ) -> None:
        self.dofs = check_dofs(dofs)
        if len(half_range) != len(self.dofs):
            raise ValueError(f"half_range needs one value per dof {self.dofs}, got {half_range}")
        self.calibration = calibration
        self.half_range = np.asarray(half_range, dtype=float)
        self._desired = as_float_image(desired)
        self._shape = self._desired.shape

    def _pack(self, x: float, y: float, theta: float) -> np.ndarray:
        vals = {"x": x, "y": y, "theta": theta}
        return np.array([vals[d] for d in self.dofs])


class PhaseCorrelation(_AgainstDesired):
    """Translation by ``cv2.phaseCorrelate`` with a Hanning window.

    Parameters
    ----------
    desired : ndarray (H, W)
        The desired image (hand at q = 0).
    dofs : sequence of str
        Output dofs; ``theta``, if present, is reported as NaN (phase
        correlation measures translation only).
    calibration : Calibration
        True scale and axis mapping (given, not learned).
    half_range : sequence of float
        Learned half range per dof [m, rad]; estimates outside it are not ok.
    """

    name = "phase_correlation"

    def __init__(self, desired: np.ndarray, **kwargs) -> None:
        super().__init__(desired, **kwargs)
        h, w = self._shape
        self._window = cv2.createHanningWindow((w, h), cv2.CV_64F)
        self._ref = self._desired.astype(np.float64)

    def estimate(self, image: np.ndarray) -> Estimate:
        """Translation from the phase-correlation peak; see the class docstring."""
        cur = as_float_image(image, shape=self._shape).astype(np.float64)
        # phaseCorrelate(a, b) returns the shift d with b(u) ~ a(u - d): the
        # desired content moved by d pixels in the current image.
        (du, dv), response = cv2.phaseCorrelate(self._ref, cur, self._window)
        x, y = self.calibration.q_from_shift((du, dv))
        q = self._pack(x, y, np.nan)
        ok = within_range(q, self.half_range)
        info = {"response": float(response), "shift_px": (float(du), float(dv))}
        if not ok:
            info["reason"] = "estimate outside the learned range"
        return Estimate(q=q, ok=ok, info=info)


class ECCAlignment(_AgainstDesired):
    """x, y, theta by Euclidean ECC alignment (``cv2.findTransformECC``).

    Parameters
    ----------
    desired : ndarray (H, W)
        The desired image (hand at q = 0), the ECC template.
    dofs, calibration, half_range :
        As for :class:`PhaseCorrelation`.  Without ``theta`` in ``dofs``
        the motion model is ``MOTION_TRANSLATION``.
    gauss_filt_size, max_count, epsilon :
        ECC parameters (Gaussian pre-filter size, termination criteria).
    init : {"phase_correlation", "identity"}
        Initial warp: the phase-correlation translation (default; OpenCV
        asks for a rough initial alignment under strong displacements) or
        the identity.
    pyramid : bool
        Use ``cv2.findTransformECCMultiScale`` (OpenCV's default 4 levels,
        fewer for windows under 128 px) instead of the single-scale call.

    Notes
    -----
    ECC raises when it does not converge; that is reported as ``ok=False``
    with a NaN estimate.
    """

    name = "ecc"

    def __init__(
        self,
        desired: np.ndarray,
        *,
        gauss_filt_size: int = 5,
        max_count: int = 50,
        epsilon: float = 1e-6,
        init: Literal["phase_correlation", "identity"] = "phase_correlation",
        pyramid: bool = False,
        **kwargs,
    ) -> None:
        super().__init__(desired, **kwargs)
        if init not in ("phase_correlation", "identity"):
            raise ValueError(f'init must be "phase_correlation" or "identity", got {init!r}')
        self.init = init
        self.pyramid = pyramid
        h, w = self._shape
        self._window = cv2.createHanningWindow((w, h), cv2.CV_64F)
        self._motion = cv2.MOTION_EUCLIDEAN if "theta" in self.dofs else cv2.MOTION_TRANSLATION
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_count, epsilon)
        self._gauss = gauss_filt_size
        params = cv2.ECCParameters()
        params.motionType = self._motion
        params.nlevels = int(min(4, max(1, np.floor(np.log2(min(h, w) / 16.0)) + 1)))
        params.gaussFiltSize = gauss_filt_size
        params.criteria = self._criteria
        self._params = params
        self._ref = self._desired.astype(np.float32)

    def warp(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        """ECC warp (2, 3) desired -> current pixels and its correlation; raises cv2.error."""
        cur = as_float_image(image, shape=self._shape).astype(np.float32)
        W: Any = np.eye(2, 3, dtype=np.float32)
        if self.init == "phase_correlation":
            (du, dv), _ = cv2.phaseCorrelate(
                self._ref.astype(np.float64), cur.astype(np.float64), self._window
            )
            W[:, 2] = (du, dv)
        if self.pyramid:
            cc, W = cv2.findTransformECCMultiScale(self._ref, cur, W, self._params)
        else:
            cc, W = cv2.findTransformECC(
                self._ref,
                cur,
                W,
                self._motion,
                self._criteria,
                None,
                self._gauss,  # type: ignore[call-overload]
            )
        return np.asarray(W, dtype=float), float(cc)

    def estimate(self, image: np.ndarray) -> Estimate:
        """x, y, theta from the ECC warp; see the class docstring."""
        try:
            W, cc = self.warp(image)
        except cv2.error as exc:
            return Estimate(
                q=nan_q(len(self.dofs)),
                ok=False,
                info={"reason": f"ECC did not converge: {str(exc).strip().splitlines()[-1]}"},
            )
        if "theta" in self.dofs:
            x, y, theta = self.calibration.q_from_warp(W)
        else:
            (x, y), theta = self.calibration.q_from_shift(tuple(W[:, 2])), 0.0
        q = self._pack(x, y, theta)
        ok = within_range(q, self.half_range)
        info: dict = {"ecc": cc}
        if not ok:
            info["reason"] = "estimate outside the learned range"
        return Estimate(q=q, ok=ok, info=info)
