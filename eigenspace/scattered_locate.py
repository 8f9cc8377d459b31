"""The locate path of a scattered model: the start, the refinement on the network.

A scattered model (:mod:`eigenspace.scattered`) locates an image in three
parts: the projection (eq. 14, :class:`eigenspace.projection.Projector`), the
start (the nearest learning projection by the KD-tree) and the refinement of q
on the regularization network (Levenberg-Marquardt on its analytic jet,
:func:`eigenspace.search.refine`).  :class:`ScatteredRefiner` is the model's
refinement; :func:`locate_parts` times the three parts apart (``bench
dof-timing``).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs

from .errors import EigenspaceError
from .location import Location
from .projection import Precision, Projector
from .scattered import RbfManifold
from .search import Refinement

__all__ = [
    "HalfResolutionProjector",
    "ScatteredRefiner",
    "box_overshoot",
    "calibrate_box_tolerance_from_images",
    "check_estimate",
    "estimated",
    "locate_parts",
    "scattered_projector",
]


#: A refinement stops when STALL_STEPS accepted steps in a row each lower the cost
#: ||f(q) - f_c||^2 by less than STALL_STD^2 sigma^2, sigma^2 = d^2 / (K - m) the noise the
#: covariance assumes: a step's decrease is about its squared length in the metric J^T J
#: (Gauss-Newton), so each moved q by less than STALL_STD standard deviations of its own
#: estimate.  Chosen on held-out renders of the six-axis arm (200 of the 8192-pose coarse
#: model, 100-150 per cascade stage) and a synthetic 6-DOF plane: one step of 0.3 sigma
#: alone stops a few refinements on a transient plateau (the distance 5 % above the
#: converged one); two in a row keep every stopped refinement within 0.2 sigma of it.
STALL_STD = 0.3
STALL_STEPS = 2


class ScatteredRefiner:
    """Refinement of q on a scattered model's forward network, from a start q0.

    The Levenberg-Marquardt of :func:`eigenspace.search.refine` (Marquardt's
    scaling, steps clamped to the box, the short Gauss-Newton step taken without
    a gradient, the same outside test), with numpy's LAPACK for the m x m systems
    (the pure-Python Cholesky of ``search`` is made for m <= 3) and the network
    evaluated from centres stored DOF-major, so that its element-wise work is on
    contiguous rows.  Three things make it cheaper per locate than that loop:

    * each trial point costs f(q) alone (one (C,) x (C, K) product); the gradient
      rows ((m, C) x (C, K), the bulk of a jet) are computed only where a step is
      accepted, from the same distances to the centres;
    * the gradient's product is in float32: it only steers the steps, while the
      cost that accepts them, the distance returned and the stopping tests are in
      float64.  Its rows are exact to 1e-3 of their norm on the six-axis arm's
      2048-centre coarse networks (kernel sums that cancel by 1e4), to 6e-6 on the
      fine stages; the stationary point moves by (J^T J)^-1 dJ^T r, about
      sqrt(K - m) |dJ| / |J| standard deviations of the estimate, a few thousandths
      (the coarse estimates are millimetres off anyway);
    * it stops when the steps stall (:data:`STALL_STD`, :data:`STALL_STEPS`): on a
      network too coarse to carry the pose between its samples (the arm's 6-D
      coarse model) the cost has a long flat valley, and the steps along it move q
      by a fraction of its uncertainty while using up the iteration cap (half of
      the 8192-pose model's refinements ran to it).

    Parameters
    ----------
    manifold : RbfManifold
    step : ndarray of shape (m,)
        A typical learning step per DOF (the model's); tolerances are in these units.
    box_tolerance : float
        See :func:`eigenspace.search.refine`.
    max_iter, tol, one_step : int, float, float
        As :func:`eigenspace.search.refine`'s.
    stall, stall_steps : float, int
        The stall test: ``stall_steps`` accepted steps in a row of less than
        ``stall`` standard deviations each (``stall=0``: iterate to ``tol`` or
        ``max_iter`` as :func:`eigenspace.search.refine` does).
    """

    def __init__(
        self,
        manifold: RbfManifold,
        step: np.ndarray,
        box_tolerance: float,
        *,
        max_iter: int = 20,
        tol: float = 1e-4,
        one_step: float = 0.05,
        stall: float = STALL_STD,
        stall_steps: int = STALL_STEPS,
    ) -> None:
        self.manifold = manifold
        self.step = np.asarray(step, dtype=np.float64)
        self.box_tolerance = float(box_tolerance)
        self.max_iter, self.tol, self.one_step = int(max_iter), float(tol), float(one_step)
        #: the stall test on the relative decrease of the cost: stall^2 / (K - m)
        self.stall_decrease = float(stall) ** 2 / max(manifold.dims - manifold.m, 1)
        self.stall_steps = int(stall_steps)
        self._centers_t = np.ascontiguousarray(manifold.centers.T)  # (m, C)
        self._weights32 = np.ascontiguousarray(manifold.weights, dtype=np.float32)
        # df/dq = (axes / scale) df/du: the chain rule as one (m, m) matrix
        self._dq = np.ascontiguousarray(manifold.axes / manifold.scale[None, :])

    def value(self, q: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """f(q) (K,) (:meth:`RbfManifold.value` to round-off) and what :meth:`gradient`
        reuses: u - u_c (m, C) and its norms (C,)."""
        man = self.manifold
        u = man.to_u(q)
        diff = u[:, None] - self._centers_t  # (m, C)
        r = np.sqrt(np.einsum("ij,ij->j", diff, diff))
        out = (r * r * r) @ man.weights
        out += man.poly[0]
        out += u @ man.poly[1:]
        return out, (diff, r)

    def gradient(self, at: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """df/dq_a (m, K) at the point :meth:`value` gave ``at`` for; the product in float32."""
        diff, r = at
        lhs = np.multiply(diff, 3.0 * r, dtype=np.float32)  # d r^3 / du = 3 r (u - c)
        out = (lhs @ self._weights32).astype(np.float64)
        out += self.manifold.poly[1:]
        return self._dq @ out

    def refine(self, f: np.ndarray, q0: np.ndarray) -> Refinement:
        """The refined q for the projection f (K,) from q0 (m,)."""
        lo, hi, stp = self.manifold.lower, self.manifold.upper, self.step
        q = np.clip(np.asarray(q0, dtype=np.float64), lo, hi)
        value, at = self.value(q)
        res = value - f
        cost = float(res @ res)
        grad = self.gradient(at)
        jtj, g = grad @ grad.T, grad @ res
        mu = 0.0  # plain Gauss-Newton while it decreases the cost; Marquardt damping otherwise
        it = 0
        nstall = 0  # accepted steps in a row that stalled
        for it in range(1, self.max_iter + 1):
            a = jtj + np.diag(mu * np.maximum(np.diag(jtj), 1e-300)) if mu > 0.0 else jtj
            delta = _solve_spd(a, -g)
            if delta is None:
                if mu == 0.0:
                    mu = 1e-3
                    continue
                break
            q_new = np.clip(q + delta, lo, hi)
            if np.all(np.abs(q_new - q) <= self.tol * stp):
                break  # converged: the next step would change q by less than tol
            value, at = self.value(q_new)
            res_new = value - f
            cost_new = float(res_new @ res_new)
            if cost_new > cost:  # rejected: more damping, no gradient needed
                mu = 1e-3 if mu == 0.0 else mu * 10.0
                if mu > 1e8:
                    break
                continue
            if mu == 0.0 and self.one_step > 0.0 and np.all(np.abs(delta) <= self.one_step * stp):
                # a short Gauss-Newton step that lowers the cost: taken, then stop
                out1 = _clamped_beyond(q_new, q + delta - q_new, lo, hi, self._lim())
                return Refinement(q_new, math.sqrt(cost_new), it, out1, jtj.copy())
            stalled = cost - cost_new < self.stall_decrease * cost
            q, res, cost = q_new, res_new, cost_new
            grad = self.gradient(at)
            jtj, g = grad @ grad.T, grad @ res
            mu = 0.0 if mu <= 1e-3 else mu * 0.1
            nstall = nstall + 1 if stalled else 0
            if nstall >= self.stall_steps:
                break
        # is the clamp active?  One unconstrained Gauss-Newton step from q tells
        outside = False
        if np.any((q <= lo) | (q >= hi)):
            d = _solve_spd(jtj, -g)
            outside = _clamped_beyond(q, np.zeros_like(q) if d is None else d, lo, hi, self._lim())
        return Refinement(q, math.sqrt(cost), it, outside, jtj.copy())

    def _lim(self) -> np.ndarray:
        return self.box_tolerance * self.step


def box_overshoot(model: Any, f: np.ndarray) -> float:
    """How far [learning steps] beyond its box a scattered model's refinement of f would go.

    The largest outward component, over the coordinates the box clamps, of the
    unconstrained Gauss-Newton step from the refined q (the refinement's outside test,
    which flags f when it exceeds ``model.box_tolerance``); 0 when nothing is clamped.
    """
    fr: ScatteredRefiner = model.refiner
    i, _ = model._index.nearest(f)
    res = fr.refine(f, model.manifold_q[i])
    lo, hi = fr.manifold.lower, fr.manifold.upper
    at_lo, at_hi = res.q <= lo, res.q >= hi
    if not np.any(at_lo | at_hi) or res.jtj is None:
        return 0.0
    value, at = fr.value(res.q)
    d = _solve_spd(res.jtj, -(fr.gradient(at) @ (value - f)))
    if d is None:
        return 0.0
    out = np.where(at_lo, -d, np.where(at_hi, d, 0.0)) / fr.step
    return max(0.0, float(out.max()))


def calibrate_box_tolerance_from_images(model: Any, images: Any, *, margin: float = 1.5) -> float:
    """A scattered model's ``box_tolerance`` [learning steps] from held-out in-box images.

    ``margin`` times the largest :func:`box_overshoot` among them, and never below the
    model's own.  A model whose estimates scatter widely (the six-axis arm's coarse
    one: millimetres in a +-5 mm box, its weak x - ry and y - rx diagonals as wide as
    the box) puts many in-box views on its box's faces, and a step or more beyond
    them; the default tolerance (0.1 steps) calls them out of range.  Held-out renders
    up to the box's faces (``LearnConfig.held_out_fraction`` 1) tell how far such
    views go.  Use the result with ``model.replace(box_tolerance=...)``.
    """
    if model.layout != "scattered":
        raise EigenspaceError("the box tolerance is calibrated for a scattered model")
    fs = np.atleast_2d(model.project_many(images))
    worst = max((box_overshoot(model, f) for f in fs), default=0.0)
    return max(float(model.box_tolerance), float(margin) * worst)


def check_estimate(estimate: Any, scattered: bool) -> Any:
    """``estimate`` (:class:`EigenspaceModel`'s) if valid for the model, else EigenspaceError."""
    if estimate not in ("forward", "inverse"):
        raise EigenspaceError(f"estimate must be 'forward' or 'inverse', got {estimate!r}")
    if estimate == "inverse" and not scattered:
        raise EigenspaceError("estimate='inverse' needs a scattered model (fit(poses=...))")
    return estimate


def estimated(model: Any, loc: Location) -> Location:
    """``loc`` with its q from the model's ``estimate`` (:class:`EigenspaceModel`).

    ``"inverse"``: q = q(f) of the inverse network at the projection, the rest of ``loc``
    (its distance, the in-range tests, the covariance) the forward refinement's.  Over a
    box small enough that the view is nearly linear in the pose, most of the learning
    images' differences are their sensor noise and the renderer's, the refinement's
    unweighted distance in the K dimensions weighs them all alike, and its minimum sits
    where they pull it.  The inverse network is fitted to the poses themselves (its
    linear part a regression of q on f over all M samples) and so weighs each direction
    of f by how well it predicts q.  On the six-axis arm's last cascade stage (+-40 um,
    +-0.02 deg along the x - ry diagonal, 2048 poses, 160 held-out renders, seed 11),
    x / y RMS: refined 4.9 / 4.0 um, 71 % within 7 um and 0.004 deg; inverse 3.2 /
    3.4 um, 90 %.  Over larger boxes either may be the better (the arm's third stage,
    x RMS: refined 79 um, inverse 119 um; its second: 0.89 mm, 0.52 mm), and the
    better estimate alone need not make the better cascade: ``bench dof`` chooses per
    stage on the closed loop.
    """
    if model.estimate == "forward":
        return loc
    q = np.asarray(model.inverse(loc.point), dtype=np.float64)
    return Location.of(
        q, loc.distance, loc.in_range, loc.point, loc.q_nearest, loc.distance_nearest,
        loc.iterations, loc.__dict__["_covariance"], loc.feature_residual,
    )  # fmt: skip


def _solve_spd(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """a x = b for a symmetric positive-definite a (m, m); None when it is not.

    LAPACK's Cholesky and its solve called directly: 4 us for m = 6, where
    ``np.linalg.cholesky`` and two ``np.linalg.solve`` cost 26 (their wrappers,
    not the arithmetic), a tenth of a locate's refinement at ten solves.
    """
    low, info = _potrf(a, lower=1)
    if info != 0:
        return None
    x, info = _potrs(low, b, lower=1)
    return x if info == 0 else None


def _clamped_beyond(
    q: np.ndarray, over: np.ndarray, lo: np.ndarray, hi: np.ndarray, lim: np.ndarray
) -> bool:
    """Whether a clamped coordinate of q would go beyond the box by more than ``lim``."""
    return bool(np.any(((q <= lo) & (over < -lim)) | ((q >= hi) & (over > lim))))


def locate_parts(model: Any, image: Any, *, precision: str = "float32") -> dict[str, float]:
    """Wall time [ms] of each part of a scattered model's locate of ``image``, in turn.

    ``"project"`` (eq. 14 with the prefilter), ``"start"`` (the KD-tree's nearest
    learning projection) and ``"refine"`` (:class:`ScatteredRefiner` from there);
    :meth:`EigenspaceModel.locate` adds the in-range tests to their sum.

    Raises
    ------
    ValueError
        ``model`` is not a scattered model.
    """
    if model.layout != "scattered":
        raise ValueError("locate_parts times a scattered model's locate (fit(poses=...))")
    t0 = time.perf_counter()
    f, _ = model._projector.project(image, precision)
    t1 = time.perf_counter()
    i, _ = model._index.nearest(f)
    t2 = time.perf_counter()
    model.refiner.refine(f, model.manifold_q[i])
    t3 = time.perf_counter()
    return {"project": (t1 - t0) * 1e3, "start": (t2 - t1) * 1e3, "refine": (t3 - t2) * 1e3}


#: The decimated projection (:class:`HalfResolutionProjector`) for Gaussian prefilters of
#: at least this sigma [px].  A product of two images blurred by sigma keeps
#: exp(-pi^2 sigma^2 / 4) of its amplitude at the half grid's alias (5e-5 at 2 px), and
#: the cubic midpoints of eigenvectors so blurred are as close.  Measured, f against the
#: full-resolution projection's: at 4 px 1.4e-4 relative (the arm's 256 px coarse model,
#: 30 renders: |df| 3e-5 against an eq. (15) residual d of 2e-2); at 2 px 7.5e-4 on the
#: arm's second stage (30 renders in its box: q moves by 21 um / 0.011 deg at most, 3 %
#: of its own mean error; the mean errors agree to three digits) and 2e-4 on the
#: synthetic plane of ``bench eigenspace --case scattered`` (its 40 test images: q the
#: same to the last bit).  A stride of 3 or 4 at 4 px misses by 2e-2 and 3e-3.
HALF_RESOLUTION_MIN_SIGMA_PX = 2.0
_B = 16  # outputs per block of the decimated blur's products
_CUBIC_MID = (-1 / 16, 9 / 16, 9 / 16, -1 / 16)  # Keys cubic at the midpoint of pixels 1, 2


def _midpoints(n: int) -> np.ndarray:
    """(n / 2, n): values at 2i + 1/2 from pixel values, cubic (Keys a = -1/2), edges clamped."""
    t = np.zeros((n // 2, n))
    for i in range(n // 2):
        for k, wk in zip(range(2 * i - 1, 2 * i + 3), _CUBIC_MID, strict=True):
            t[i, min(max(k, 0), n - 1)] += wk
    return t


def _shifted_gaussian(sigma_px: float) -> tuple[np.ndarray, int]:
    """The blur's outputs at 2i + 1/2: a block (16, 32 + 2r) of weights and r.

    Output i of a block of 16 takes inputs 2i - r .. 2i + 1 + r of the edge-padded
    row (the Gaussian at offsets +-1/2 .. +-(r + 1/2), normalised to sum 1).
    """
    r = int(4.0 * sigma_px + 0.5)
    off = np.arange(-r, r + 2) - 0.5
    g = np.exp(-0.5 * (off / sigma_px) ** 2)
    g /= g.sum()
    blk = np.zeros((_B, 2 * _B + 2 * r), dtype=np.float32)
    for i in range(_B):
        blk[i, 2 * i : 2 * i + g.size] = g
    return blk, r


class HalfResolutionProjector(Projector):
    """eq. (3) and (14) at half resolution for a strongly blurred model (float32 locate).

    A Gaussian prefilter of sigma >= 2 px leaves almost nothing above a quarter of the
    sampling rate, so the blurred image is held by its values on a grid of half
    the resolution placed at the centres of 2 x 2 pixel blocks (2i + 1/2): the blur
    is computed there only (its kernel sampled half a pixel off), the eigenvectors
    and the mean are interpolated there (cubic), and each sum over pixels of eq.
    (3) and (14) becomes 4 x the sum over the blocks (the midpoint rule, exact for
    such band-limited products up to the window's edges).  A quarter of the
    pixels to filter and project: the eigenvectors streamed after each render
    shrink from 4 N to N bytes.  The float64 locate keeps the exact path.
    """

    def __init__(self, base: Projector) -> None:
        super().__init__(
            base.eigenvectors, base.mean, base.mean_proj, base.image_shape, base.prefilter,
            None,
        )  # fmt: skip
        self._residual_scale = base._residual_scale
        assert base.prefilter is not None
        self._blk, self._r = _shifted_gaussian(float(base.prefilter.sigma_px))

    @staticmethod
    def applies(base: Projector) -> bool:
        """A Gaussian prefilter of sigma >= HALF_RESOLUTION_MIN_SIGMA_PX, an even window
        side of at least 32 px in multiples of 32 (whole blocks)."""
        pf, (h, w) = base.prefilter, base.image_shape
        return (
            pf is not None and pf.kind == "gaussian"
            and pf.sigma_px >= HALF_RESOLUTION_MIN_SIGMA_PX
            and h % (2 * _B) == 0 and w % (2 * _B) == 0
        )  # fmt: skip

    def _weights(self) -> np.ndarray:
        """[2 E~; 2 c~] (K + 1, H/2 * W/2) float32 in the blur's output order (cached):
        the eigenvectors and the mean at the block centres, times 2 (see ``_project_fast``)."""
        cached = self.__dict__.get("_half_weights")
        if cached is None:
            h, w = self.image_shape
            rows = np.vstack([self.eigenvectors, self.mean[np.newaxis]]).astype(np.float64)
            mid = _midpoints(h) @ rows.reshape(-1, h, w) @ _midpoints(w).T  # (K + 1, h/2, w/2)
            # the horizontal pass leaves column blocks of 16 first: (K + 1, w/32, h/2, 16)
            blocked = mid.reshape(-1, h // 2, w // (2 * _B), _B).transpose(0, 2, 1, 3)
            cached = np.ascontiguousarray(2.0 * blocked.reshape(rows.shape[0], -1), np.float32)
            cached.setflags(write=False)
            self.__dict__["_half_weights"] = cached
        return cached

    def _blur_half(self, image: np.ndarray) -> np.ndarray:
        """The prefiltered image at the block centres, blocked (w/32, h/2, 16), float32."""
        h, w = image.shape
        blk, r = self._blk, self._r
        span = blk.shape[1]
        p = np.empty((h + 2 * r + 2, w), dtype=np.float32)  # rows edge-padded ("nearest")
        p[r : r + h] = image
        p[:r] = image[0]
        p[r + h :] = image[h - 1]
        s0, s1 = p.strides
        v = np.ndarray((h // (2 * _B), span, w), np.float32, p, 0, (2 * _B * s0, s0, s1))
        y = (blk @ v).reshape(h // 2, w)  # (h/2, w): rows at the block centres
        q = np.empty((h // 2, w + 2 * r + 2), dtype=np.float32)  # columns edge-padded
        q[:, r : r + w] = y
        q[:, :r] = y[:, :1]
        q[:, r + w :] = y[:, w - 1 : w]
        s0, s1 = q.strides
        u = np.ndarray((w // (2 * _B), h // 2, span), np.float32, q, 0, (2 * _B * s1, s0, s1))
        return u @ blk.T  # (w/32, h/2, 16)

    def _project_fast(self, image: Any, precision: Precision) -> tuple[np.ndarray, float] | None:
        x = np.asarray(image)
        if precision != "float32" or x.shape != self.image_shape or x.dtype != np.uint8:
            return super()._project_fast(image, precision)
        z = self._blur_half(x).reshape(-1)
        energy = float(np.dot(z, z))  # a quarter of the sum over the pixels (midpoint rule)
        if not 1e-30 < energy < 1e30:
            return None
        g = self._weights() @ z
        # (4 sum e z) / sqrt(4 energy) = (2 sum e z) / sqrt(energy): the 2 is in the weights
        inv = 1.0 / math.sqrt(energy)
        f = np.multiply(g[: self.dims], inv, dtype=np.float64)
        f -= self.mean_proj
        return f, float(g[self.dims]) * inv


def scattered_projector(base: Projector) -> Projector:
    """A scattered model's projector: :class:`HalfResolutionProjector` where it applies."""
    return HalfResolutionProjector(base) if HalfResolutionProjector.applies(base) else base
