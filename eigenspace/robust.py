"""Occlusion-tolerant projection and data-driven out-of-range thresholds.

Beyond the paper.  The projection of eq. (14) is a least-squares fit of the
(normalised) image by the eigenspace: every pixel counts, so a foreign patch
covering 10% of the window drags f_c far from the manifold.  Two robust
alternatives, in the spirit of Leonardis and Bischof ("Robust recognition
using eigenimages", CVIU 78, 2000: hypothesise, then fit robustly):

``method="blocks"`` (default when the model has ``block_points``)
    f_c = E x / ||x|| is a sum over image blocks, f_c = sum_b E_b x_b / ||x||,
    and :func:`eigenspace.fit` stores each learning image's block shares
    P_jb (M x b^2 x K), interpolated over q by the same B-spline (eq. 12) as
    the manifold.  An image's block shares h_b = E_b x_b must then equal
    s P_b(q) for one q and one brightness s (which replaces eq. 3's norm, that
    an occluder would corrupt).  Hypotheses: every learning pose j, scored by
    least trimmed squares over the best half of the blocks with s_j the
    median of the per-block scales; the best few are refined by
    Gauss-Newton on (q, s) over the spline, reweighting blocks by Tukey's
    biweight of their relative residual |h_b / s - P_b(q)| / |P_b(q)|
    (cut at ``block_cutoff`` times its median).  Rejected blocks are replaced
    by their prediction P_b(q), and the completed point
    f = sum_b (h_b / s or P_b(q)) - E c is located by eq. (15) and tested
    against the threshold, so a clean image gives (nearly) the ordinary answer.
    Blocks next to a rejected one are rejected at ``border_cutoff`` times the
    threshold (an occluder covers its border blocks in part).

    Out of range: dropping the blocks that do not match lets a view outside
    the learned box fit part of it (its background fits some learned pose, its
    displaced features are rejected as if occluded).  Three tests tell it
    apart.  (i) The refinement follows the spline up to ``extrapolate``
    learning steps past the box, and a fit ending more than ``box_tolerance``
    steps outside is out of range.  (ii) d is measured over groups of 2 x 2
    blocks (``distance_group``) instead of as one sum over the window, in which
    a partial fit's residuals cancel.  (iii) ``information``: the trusted
    blocks' share of the pose information (the Fisher information of the
    block shares, sum_a ||dP_b/dq_a||^2 step_a^2); below ``min_information``
    the pose rests on what is left after the features were rejected, and the
    view is not trusted.  (iv) ``residual``: the distance from feature space
    (the pixels' reconstruction residual x / s - (c + E^T f), eq. 10 truncated
    to K terms) over the trusted blocks, per pixel relative to the learning
    images' own (``model.residual_rms``).  Every learning image has detail
    the K eigenimages do not represent (texture and edges that move), so an
    image of the object leaves about that much (the median over blocks is
    ~0.2-1.1 on the rig's scenes); a view without the object's detail (an
    empty table, a bare stretch of the object's face beyond the range) is
    reconstructed *too well*, and below ``min_residual`` it is not trusted.
    Its block shares alone cannot tell: they are dominated by the window's
    mean brightness, which an empty table shares with the object.

``method="pixels"`` (models without block projections)
    The raw image x is fitted as ``a_0 c + E^T a`` by iteratively reweighted
    least squares with Tukey's biweight, per pixel and per neighbourhood, on
    residuals standardised by the learning images' own reconstruction error
    (``model.residual_rms``), optionally from random-subset hypotheses
    pruned by their residuals; rejected pixels are replaced by the
    prediction and the completed image is projected by eq. (14).  It works
    when the eigenspace reconstructs the images well (the synthetic
    textures); on the rig's scenes the K-term reconstruction error is as large
    as an occluder's, which is why the block method exists.

:func:`locate_robust` returns the :class:`~eigenspace.Location` of that point
together with the rejection mask and a ``trusted`` flag (False when more than
``max_rejected`` of the window was rejected; then ``in_range`` is False too).

:func:`calibrate_threshold_from_images` sets the out-of-range threshold on d
from held-out in-range images instead of the grid-spacing heuristic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from scipy import ndimage

from .errors import EigenspaceError, ImageError
from .manifold import SplineManifold
from .normalize import as_image_stack
from .threads import one_blas_thread

if TYPE_CHECKING:
    from .model import EigenspaceModel, Location

__all__ = [
    "RobustLocation",
    "RobustOptions",
    "ThresholdCalibration",
    "calibrate_threshold_from_images",
    "expected_sigma",
    "locate_robust",
    "robust_project",
]

_MAD_TO_SIGMA = 1.4826  # sigma of a Gaussian = 1.4826 x median absolute deviation


@dataclass(frozen=True)
class RobustOptions:
    """Parameters of the robust projection.

    Parameters
    ----------
    method : {"auto", "blocks", "pixels"}
        "auto": "blocks" when the model has ``block_points``, else "pixels".
    block_cutoff : float
        Blocks whose relative residual exceeds ``block_cutoff`` times the median
        relative residual (and ``block_floor``) are rejected.
    block_floor : float
        Relative block residual that is never rejected (noise floor).
    max_block_residual : float
        Largest trusted median relative block residual (a clean in-range image
        is explained to a few percent; another object is not).
    candidates : int
        Learning poses refined (the best by trimmed block cost).
    min_information : float
        "blocks": smallest trusted share of the pose information, in [0, 1).
        The information of block b is sum_a ||dP_b/dq_a||^2 step_a^2 at the
        answer (the Fisher information of its block share, per learning step);
        when the blocks kept carry less than this fraction of the window's total,
        the pose rests on featureless background (the features themselves were
        rejected) and the result is not trusted.  This is what tells a view
        far outside the learned range, whose plain background fits some
        learned pose while the displaced features are rejected as
        "occluders", from an occluded in-range view.  0 disables the test.
    min_residual : float
        "blocks": smallest trusted residual ratio (``RobustLocation.residual``):
        the median over the trusted blocks of the rms per pixel of the completed
        image's reconstruction residual, divided by the learning images' own
        (``model.residual_rms``; eq. 10 truncated).  An image of the object
        keeps about the learning images' residual (the detail K eigenimages
        do not represent: ratios of 0.2-1.1 on the rig's scenes, lowest on
        the socket's faint face); a view without the object's detail (an
        empty table: 0.11-0.15 on the socket scene) is reconstructed too well.
        "pixels": the same bound on ``sigma_ratio``.  0 disables the test.
    extrapolate : float
        "blocks": how far [learning steps] the Gauss-Newton refinement may
        follow the B-spline past the learned box.  If the fit ends more than
        ``box_tolerance`` steps outside, the view is out of range (a view just
        outside the box otherwise fits the box edge, its new strip rejected).
        0: clamp to the box.
    distance_group : int
        "blocks": the distance d is measured over groups of ``distance_group`` x
        ``distance_group`` neighbouring blocks: d = sqrt(sum_groups ||sum_{b in group,
        trusted} (h_b / s - P_b(q))||^2 / t), t the trusted fraction of the blocks
        (the residual scaled to the whole window).  1: block by block; the block grid's side
        (8): eq. (15)'s d of the completed point, the norm of one sum over the window,
        in which the residuals of a view that fits only in part (background matched,
        features rejected) cancel.  Within a group they may cancel (a small shift moves
        energy between neighbouring blocks, so the block shares' own interpolation
        error cancels there); 2 keeps both.  Must divide the block grid's side.
    border_cutoff : float
        "blocks": a block next to a rejected one (8-neighbourhood) is rejected
        too when its relative residual exceeds ``border_cutoff`` times the
        rejection threshold (hysteresis: an occluder covers its border blocks
        only in part, and their residual is in between).  1: off.
    block_tol : float
        "blocks": the Gauss-Newton refinement stops when q changes by less than
        this many learning steps (its q only sorts the blocks; the answer is
        eq. 15 of the completed point).
    cutoff : float
        Tukey biweight constant in units of the residual scale sigma; pixels
        with |r| > cutoff * sigma get weight 0 and are reported as rejected
        (4.685: 95% efficiency on Gaussian noise).
    max_rejected : float
        Largest rejected fraction of the window that is still trusted, in (0, 1).
    max_sigma_ratio : float
        Largest trusted ratio of the residual scale sigma to the model's own
        residual (the PCA truncation error of the learning images,
        ``model.residual_rms``).  Beyond half the window occluded the median
        residual itself is an occluder's, nothing is rejected, and only this
        test (and d) can tell.
    hypotheses : int
        Random-subset hypotheses tried when the plain fit leaves more than
        ``clean_fraction`` of the pixels rejected (0: IRLS from the plain fit only).
    subset : int
        Pixels per hypothesis, as a multiple of the K + 1 unknowns.
    clean_fraction : float
        Below this rejected fraction the plain-fit IRLS result is accepted
        without trying hypotheses (the fast path for unoccluded images).
    max_iter : int
        IRLS iterations at most.
    tol : float
        IRLS stops when the coefficients change by less than ``tol`` relative.
    spatial : int
        Side [px] of the neighbourhood whose residual rms is tested (0: per-pixel test only).
    local_cutoff : float
        Neighbourhood rms above ``local_cutoff`` times its median is rejected.
    saturation : bool
        For uint8 images, reject pixels at 0 or 255 before the fit (clipped by
        the sensor: their true value is unknown); the block method rejects the
        blocks with more than 5% such pixels.
    seed : int
        Seed of the pixel subsets (the result is deterministic).
    """

    method: Literal["auto", "blocks", "pixels"] = "auto"
    block_cutoff: float = 3.0
    block_floor: float = 0.1
    max_block_residual: float = 0.25
    candidates: int = 3
    min_information: float = 0.5
    min_residual: float = 0.175
    extrapolate: float = 1.0
    distance_group: int = 2
    border_cutoff: float = 0.7
    block_tol: float = 0.01
    cutoff: float = 4.685
    max_rejected: float = 0.4
    max_sigma_ratio: float = 2.0
    hypotheses: int = 0
    subset: int = 12
    clean_fraction: float = 0.1
    max_iter: int = 30
    tol: float = 1e-3
    spatial: int = 7
    local_cutoff: float = 2.5
    saturation: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in ("auto", "blocks", "pixels"):
            raise EigenspaceError(
                f"RobustOptions.method must be 'auto', 'blocks' or 'pixels', got {self.method!r}"
            )
        checks = (
            ("block_cutoff", math.isfinite(self.block_cutoff) and self.block_cutoff > 1.0, "> 1"),
            ("block_floor", math.isfinite(self.block_floor) and self.block_floor >= 0.0, ">= 0"),
            (
                "max_block_residual",
                math.isfinite(self.max_block_residual) and self.max_block_residual > 0.0,
                "> 0",
            ),
            ("candidates", isinstance(self.candidates, int) and self.candidates >= 1, ">= 1"),
            (
                "min_information",
                math.isfinite(self.min_information) and 0.0 <= self.min_information < 1.0,
                "in [0, 1)",
            ),
            (
                "min_residual",
                math.isfinite(self.min_residual) and 0.0 <= self.min_residual < 1.0,
                "in [0, 1)",
            ),
            (
                "extrapolate",
                math.isfinite(self.extrapolate) and 0.0 <= self.extrapolate <= 3.0,
                "in [0, 3] learning steps",
            ),
            (
                "distance_group",
                isinstance(self.distance_group, int) and self.distance_group >= 1,
                ">= 1",
            ),
            ("border_cutoff", 0.0 < self.border_cutoff <= 1.0, "in (0, 1]"),
            ("block_tol", math.isfinite(self.block_tol) and self.block_tol > 0.0, "> 0"),
            ("cutoff", math.isfinite(self.cutoff) and self.cutoff > 1.0, "> 1"),
            ("max_rejected", 0.0 < self.max_rejected < 1.0, "in (0, 1)"),
            (
                "max_sigma_ratio",
                math.isfinite(self.max_sigma_ratio) and self.max_sigma_ratio > 0.0,
                "> 0",
            ),
            ("hypotheses", isinstance(self.hypotheses, int) and self.hypotheses >= 0, ">= 0"),
            ("subset", isinstance(self.subset, int) and self.subset >= 2, ">= 2"),
            ("clean_fraction", 0.0 <= self.clean_fraction < 1.0, "in [0, 1)"),
            ("max_iter", isinstance(self.max_iter, int) and self.max_iter >= 1, ">= 1"),
            ("tol", math.isfinite(self.tol) and self.tol > 0.0, "> 0"),
            ("spatial", isinstance(self.spatial, int) and self.spatial >= 0, ">= 0"),
            ("local_cutoff", math.isfinite(self.local_cutoff) and self.local_cutoff > 1.0, "> 1"),
        )
        for name, ok, allowed in checks:
            if not ok:
                raise EigenspaceError(
                    f"RobustOptions.{name} must be {allowed}, got {getattr(self, name)!r}"
                )


@dataclass(frozen=True, eq=False)
class RobustLocation:
    """Result of :func:`locate_robust`.

    Attributes
    ----------
    location : Location
        Where the completed image lies on the manifold (eq. 14-15).
    rejected : ndarray of shape (H, W), bool
        Pixels rejected as outliers (occluded, specular, saturated...).
    rejected_fraction : float
        ``rejected.mean()``.
    trusted : bool
        ``rejected_fraction <= max_rejected``, ``sigma_ratio <= max_sigma_ratio``
        (blocks: ``max_block_residual``), a positive brightness scale and (blocks)
        ``information >= min_information`` and ``residual >= min_residual``
        (pixels: ``sigma_ratio >= min_residual``).
    in_range : bool
        ``trusted and location.in_range``: act on the estimate only if True.
    sigma : float
        Robust residual scale, grey levels of the (prefiltered) input image.
    scale : float
        The fitted brightness (a_0 or s) of the image divided by its largest
        value: the image's energy without outliers, in those units.
    sigma_ratio : float
        The robust residual scale relative to the learning images' own
        reconstruction error (``model.residual_rms``): 1 for an image the
        model explains as well as its learning images.
    iterations : int
        IRLS iterations of the winning hypothesis.
    hypothesis : int
        Which hypothesis won (pixels: 0 = the plain least-squares fit; blocks:
        the index of the learning pose the refinement started from).
    method : {"blocks", "pixels"}
        The method used.  For "blocks", ``location.q`` is eq. (15) for the
        completed point, ``location.distance`` is d over the trusted blocks at
        that q, per group of blocks and scaled to the whole window
        (``RobustOptions.distance_group``), ``in_range`` adds the box tests
        (eq. 15's for the completed point, and the block fit's with
        ``extrapolate``); ``sigma_ratio`` is the median relative
        block residual and ``sigma`` (grey levels) is not defined (NaN).
    block_q : ndarray of shape (m,) or None
        "blocks": the q of the block fit itself (used to find the outliers; on
        coarse learning grids its interpolation error is larger than eq. 15's).
        It may lie up to ``RobustOptions.extrapolate`` learning steps outside the box.
    information : float
        "blocks": the trusted blocks' share of the pose information at ``block_q``
        (see ``RobustOptions.min_information``); 1.0 for "pixels" (not measured).
    block_distance : float
        "blocks": sqrt(sum over the trusted blocks of ||h_b / s - P_b(q)||^2), the
        residual block by block (``distance`` is the norm of their sum, eq. 15); NaN
        for "pixels".
    residual : float
        "blocks": distance from feature space relative to the learning images
        (see ``RobustOptions.min_residual``): the median over the trusted blocks of
        sqrt(mean over the block's pixels of ((x / s - c - E^T f) / residual_rms)^2),
        x the prefiltered image, f the completed point; ~1 for an image like the
        learning images, NaN when no block is trusted.  NaN for "pixels" (its
        ``sigma_ratio`` is the pixel residual's robust scale, already relative).
    """

    location: Location
    rejected: np.ndarray
    rejected_fraction: float
    trusted: bool
    in_range: bool
    sigma: float
    scale: float
    sigma_ratio: float
    iterations: int
    hypothesis: int
    method: str = "pixels"
    block_q: np.ndarray | None = None
    information: float = 1.0
    block_distance: float = math.nan
    residual: float = math.nan

    @property
    def q(self) -> np.ndarray:
        """Estimated displacement (m,), as ``location.q``."""
        return self.location.q

    @property
    def distance(self) -> float:
        """d of eq. (15) for the completed image."""
        return self.location.distance


def _basis(model: EigenspaceModel) -> tuple[np.ndarray, np.ndarray]:
    """B (K + 1, N) = [c; e_1; ...; e_K] and its Gram matrix, cached on the model."""
    cached = model.__dict__.get("_robust_basis")
    if cached is None:
        b = np.vstack([model.mean[np.newaxis, :], model._eigenvectors]).astype(np.float64)
        b.setflags(write=False)
        cached = (b, b @ b.T)
        model.__dict__["_robust_basis"] = cached
    return cached


def expected_sigma(model: EigenspaceModel) -> float:
    """Rms per pixel of the learning images' PCA residual, unit-energy units.

    (trace(P^T P) - sum of the K eigenvalues) / (M N): the part of the
    normalised learning images the K eigenvectors do not represent (eq. 9-10).
    """
    m = math.prod(model.grid_shape)
    resid = max(model.total_variance - float(np.sum(model.eigenvalues)), 0.0)
    return max(math.sqrt(resid / (m * model.mean.size)), 1e-12)


def _peak_scaled(x: np.ndarray) -> np.ndarray:
    """x / max|x| (the methods are brightness-invariant; keeps squares finite)."""
    peak = float(np.max(np.abs(x)))
    return x / peak if peak > 0 else x


def _median_exact(a: np.ndarray) -> float:
    """np.median of a 1-D array without its overhead (partition around the middle)."""
    n = a.size
    m = n // 2
    if n % 2:
        return float(np.partition(a, m)[m])
    part = np.partition(a, (m - 1, m))
    return 0.5 * (float(part[m - 1]) + float(part[m]))


def _solve(gram: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    try:
        return np.linalg.solve(gram, rhs)
    except np.linalg.LinAlgError:
        return None


def _median(a: np.ndarray) -> float:
    """Median of a non-negative array, from every 3rd value when large (speed)."""
    s = a[::3] if a.size > 3000 else a
    return float(np.partition(s, s.size // 2)[s.size // 2])


def _sigma(r: np.ndarray, floor: float) -> float:
    return max(_MAD_TO_SIGMA * _median(np.abs(r)), floor)


def _weights(
    r: np.ndarray,
    sigma: float,
    opt: RobustOptions,
    shape: tuple[int, int],
    prior: np.ndarray | None,
) -> np.ndarray:
    """Tukey biweights of the residuals, per pixel and per neighbourhood.

    ``r`` is the standardised residual (divided by the model's per-pixel
    residual rms).  Per pixel: u = r / (cutoff sigma).  Per neighbourhood (``spatial`` > 0): the
    local rms of r over a ``spatial`` x ``spatial`` box against ``local_cutoff``
    times its median over the window.  The second test finds compact occluders
    whose pixels are individually within the model's (PCA-truncation) error but
    whose residual energy is coherently high.
    """
    u = r / (opt.cutoff * sigma)
    w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
    if opt.spatial:
        loc = np.sqrt(
            ndimage.uniform_filter((r * r).reshape(shape), size=opt.spatial, mode="nearest")
        ).reshape(-1)
        v = loc / (opt.local_cutoff * max(_median(loc), 1e-300))
        w = w * np.where(v < 1.0, (1.0 - v * v) ** 2, 0.0)
    if prior is not None:
        w[prior] = 0.0
    return w


def _irls(
    b: np.ndarray,
    x: np.ndarray,
    a: np.ndarray,
    opt: RobustOptions,
    floor: float,
    shape: tuple[int, int],
    inv_scale: np.ndarray,
    prior: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Tukey-biweight IRLS from coefficients a.

    Returns (a, standardised residual (x - a B) * inv_scale, its sigma, iterations).
    """
    r = (x - a @ b) * inv_scale
    sigma = _sigma(r if prior is None else r[~prior], floor)
    it = 0
    for it in range(1, opt.max_iter + 1):  # noqa: B007 - reported
        w = _weights(r, sigma, opt, shape, prior)
        if np.count_nonzero(w) <= b.shape[0]:
            break
        bw = b * w
        a_new = _solve(bw @ b.T, bw @ x)
        if a_new is None:
            break
        change = float(np.max(np.abs(a_new - a))) / max(float(np.max(np.abs(a_new))), 1e-300)
        a = a_new
        r = (x - a @ b) * inv_scale
        sigma = _sigma(r if prior is None else r[~prior], floor)
        if change < opt.tol:
            break
    return a, r, sigma, it


def _trimmed_cost(r: np.ndarray) -> float:
    """Least-trimmed-squares score: mean of the smaller half of r^2 (every 7th pixel)."""
    r2 = r[::7] ** 2
    h = r2.size // 2
    return float(np.mean(np.partition(r2, h)[:h]))


def _subset_hypothesis(b: np.ndarray, x: np.ndarray, idx: np.ndarray, k1: int) -> np.ndarray | None:
    """LS on a pixel subset, pruned twice by its own residuals (Leonardis & Bischof)."""
    for _ in range(3):
        bs = b[:, idx]
        a, *_ = np.linalg.lstsq(bs.T, x[idx], rcond=None)
        if len(idx) <= 2 * k1:
            return a
        r = np.abs(x[idx] - a @ bs)
        keep = max(2 * k1, len(idx) * 2 // 3)
        idx = idx[np.argsort(r)[:keep]]
    return a


def robust_project(
    model: EigenspaceModel, image: Any, options: RobustOptions | None = None
) -> tuple[np.ndarray, np.ndarray, float, float, float, int, int]:
    """Robust eigenspace coordinates of an image (see the module docstring).

    Parameters
    ----------
    model : EigenspaceModel
    image : array_like of shape (H, W) or (N,)
        uint8 or float, any brightness scale.
    options : RobustOptions, optional

    Returns
    -------
    f : ndarray of shape (K,)
        Eigenspace point of the completed image (eq. 14).
    rejected : ndarray of shape (H, W), bool
    sigma : float
        Robust residual scale, in the input's grey levels (after the prefilter)
        at a pixel of median expected residual.
    scale : float
        Fitted a_0 (<= 0 means the fit failed: then f is the plain projection).
    sigma_ratio : float
        Residual scale relative to the learning images' (1: explained as well).
    iterations : int
    hypothesis : int

    Raises
    ------
    ImageError
        Bad image (shape, dtype, NaN, all zero), as :meth:`EigenspaceModel.project`.
    """
    opt = options if options is not None else RobustOptions()
    raw = np.asarray(image)
    stack = as_image_stack(raw, model.image_shape, single=True)
    filt = model.prefilter.apply(stack) if model.prefilter is not None else stack
    x = _peak_scaled(filt.reshape(-1))
    rms = float(np.sqrt(np.mean(x * x)))
    if not rms > 0.0:
        model.project(stack[0])  # raises the ordinary "zero energy" ImageError
    b, gram = _basis(model)
    k1 = b.shape[0]
    shape = model.image_shape
    inv_scale, unit = _inv_pixel_scale(model)
    prior = _saturated(raw, model, opt)
    # sigma floor (standardised units): below 1e-3 of the image's rms the fit is exact anyway
    floor = 1e-3 * rms * float(np.median(inv_scale))
    if prior is not None:
        keep = ~prior
        if np.count_nonzero(keep) <= 2 * k1:
            keep = np.ones_like(prior)
        bk = b[:, keep]
        a0 = _solve(bk @ bk.T, bk @ x[keep])
    else:
        a0 = _solve(gram, b @ x)
    if a0 is None:
        raise EigenspaceError("robust projection: the eigenspace basis is singular")
    best_a, best_r, best_sigma, best_it = _irls(b, x, a0, opt, floor, shape, inv_scale, prior)
    best_h = 0
    frac = float(np.mean(_weights(best_r, best_sigma, opt, shape, prior) == 0.0))
    if frac > opt.clean_fraction and opt.hypotheses > 0:
        rng = np.random.default_rng(opt.seed)
        pool = np.arange(x.size) if prior is None else np.flatnonzero(~prior)
        size = min(pool.size, opt.subset * k1)
        best_cost = _trimmed_cost(best_r)
        for h in range(1, opt.hypotheses + 1):
            idx = rng.choice(pool, size=size, replace=False)
            a_h = _subset_hypothesis(b, x, idx, k1)
            if a_h is None:
                continue
            cost = _trimmed_cost((x - a_h @ b) * inv_scale)
            if cost < best_cost:
                best_cost, best_h, a_best0 = cost, h, a_h
        if best_h:
            best_a, best_r, best_sigma, best_it = _irls(
                b, x, a_best0, opt, floor, shape, inv_scale, prior
            )
            if _trimmed_cost(best_r) > best_cost * 1.5:  # IRLS went astray: keep the plain one
                best_a, best_r, best_sigma, best_it = _irls(
                    b, x, a0, opt, floor, shape, inv_scale, prior
                )
                best_h = 0
    rejected = _weights(best_r, best_sigma, opt, shape, prior) == 0.0
    scale = float(best_a[0])
    # sigma_ratio: the standardised scale per unit brightness; 1 = as well as the learning images
    ratio = best_sigma / (scale * unit) if scale > 0.0 else math.inf
    grey = ratio * max(scale, 0.0) * unit / float(np.median(inv_scale))
    if scale <= 0.0 or not np.all(np.isfinite(best_a)):
        f = model.project(stack[0])
        return f, rejected.reshape(shape), grey, scale, math.inf, best_it, best_h
    # Complete the image with the model's prediction and project it normally (eq. 3, 14).
    completed = np.where(rejected, best_a @ b, x)
    energy = float(completed @ completed)
    f = (model._eigenvectors @ completed) / math.sqrt(energy) - model._mean_proj
    return f, rejected.reshape(shape), grey, scale, ratio, best_it, best_h


def _inv_pixel_scale(model: EigenspaceModel) -> tuple[np.ndarray, float]:
    """1 / expected residual per pixel (unit-energy units), and the scale's unit.

    From ``model.residual_rms`` (floored at 0.2 x its median, so that pixels the
    learning images never varied in do not dominate); uniform
    :func:`expected_sigma` for models without it.  The unit u makes
    ``sigma / (a_0 u)`` equal 1 for residuals like the learning images'.
    """
    cached = model.__dict__.get("_robust_scale")
    if cached is None:
        rr = model.residual_rms
        if rr is None:
            s = np.full(model.mean.size, expected_sigma(model))
        else:
            med = float(np.median(rr))
            s = np.maximum(rr, 0.2 * med if med > 0 else expected_sigma(model))
        inv = 1.0 / s
        inv.setflags(write=False)
        cached = (inv, 1.0)
        model.__dict__["_robust_scale"] = cached
    return cached


def _saturated(raw: np.ndarray, model: EigenspaceModel, opt: RobustOptions) -> np.ndarray | None:
    """Pixels clipped by an 8-bit sensor (0 or 255), rejected before the fit; (N,) or None."""
    if not opt.saturation or raw.dtype != np.uint8:
        return None
    m = ((raw == 0) | (raw == 255)).reshape(model.image_shape)
    if not m.any():
        return None
    if model.prefilter is not None:  # the filter spreads a clipped pixel over ~3 sigma
        r = math.ceil(3 * model.prefilter.sigma_px)
        m = ndimage.binary_dilation(m, iterations=r)
    return m.reshape(-1)


# ------------------------------------------------------------------ block method
def _block_model(model: EigenspaceModel) -> dict[str, Any]:
    """Spline over the learning images' block shares, cached on the model."""
    c = model.__dict__.get("_robust_blocks")
    if c is None:
        from .model import block_index

        bp = np.asarray(model.block_points, dtype=np.float64)
        _, nblocks, k = bp.shape
        nb = math.isqrt(nblocks)
        idx = block_index(model.image_shape, nb)
        perm = np.argsort(idx, kind="stable")
        man = SplineManifold.interpolate(
            model.axes, bp.reshape(*model.grid_shape, nblocks * k), model.order
        )
        grid_q = np.stack([g.ravel() for g in np.meshgrid(*model.axes, indexing="ij")], axis=1)
        pp = np.einsum("mbk,mbk->mb", bp, bp)
        inv_pp = 1.0 / np.maximum(pp, 1e-300)
        c = {
            # (B, M, K): block b's share in every learning image, for a batched matmul
            "bpt": np.ascontiguousarray(bp.transpose(1, 0, 2)),
            "pp": pp,
            "inv_pp": inv_pp,
            "unit": pp * inv_pp,
            "perm": perm,
            "starts": np.searchsorted(idx[perm], np.arange(nblocks)),
            "ep": np.ascontiguousarray(model._eigenvectors[:, perm], dtype=np.float64),
            "man": man,
            "grid_q": grid_q,
            "idx": idx,
            "B": nblocks,
            "K": k,
        }
        model.__dict__["_robust_blocks"] = c
    return c


def _groups(c: dict[str, Any], g: int) -> tuple[np.ndarray, int]:
    """Group number of every block (g x g neighbouring blocks per group) and the count."""
    key = f"groups{g}"
    if key not in c:
        nb = math.isqrt(c["B"])
        if nb % g:
            raise EigenspaceError(
                f"RobustOptions.distance_group={g} does not divide the block grid's side {nb}"
            )
        b = np.arange(c["B"])
        c[key] = ((b // nb) // g * (nb // g) + (b % nb) // g, (nb // g) ** 2)
    return c[key]


def _rel_residual(h: np.ndarray, s: float, p: np.ndarray) -> np.ndarray:
    """|h_b / s - P_b| / |P_b| per block (denominator floored at half its median)."""
    r = h / s - p
    num = np.sqrt(np.einsum("bk,bk->b", r, r))
    den = np.sqrt(np.einsum("bk,bk->b", p, p))
    return num / np.maximum(den, 0.5 * _median_exact(den) + 1e-300)


def _block_threshold(rel: np.ndarray, opt: RobustOptions, prior: np.ndarray) -> float:
    """Rejection threshold on the relative block residual: cutoff x median, floored."""
    ok = rel[~prior] if prior.any() and not prior.all() else rel
    return max(opt.block_cutoff * _median_exact(ok), opt.block_floor)


def _block_weights(rel: np.ndarray, opt: RobustOptions, prior: np.ndarray) -> np.ndarray:
    """Tukey weights of blocks by relative residual; ``prior`` blocks get 0."""
    u = rel / _block_threshold(rel, opt, prior)
    w = np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
    w[prior] = 0.0
    return w


def _outside(model: EigenspaceModel, f: np.ndarray, loc0: Location) -> bool:
    """Whether eq. (15)'s refinement of f from its nearest sample hits the box clamp."""
    from .search import refine

    res = refine(
        model.manifold, f, loc0.q_nearest, step=model._step, box_tolerance=model.box_tolerance
    )
    return bool(res.outside)


def _locate_blocks(
    model: EigenspaceModel, image: Any, opt: RobustOptions, refine: bool, search: str
) -> RobustLocation:
    from .model import Location

    c = _block_model(model)
    stack = as_image_stack(image, model.image_shape, single=True)
    filt = model.prefilter.apply(stack) if model.prefilter is not None else stack
    x = _peak_scaled(filt.reshape(-1))
    if not float(x @ x) > 0.0:
        model.project(stack[0])  # raises the ordinary "zero energy" ImageError
    nblocks, k = c["B"], c["K"]
    # blocks with clipped pixels (8-bit sensor at 0 or 255) are rejected before the fit
    prior = np.zeros(nblocks, dtype=bool)
    raw = np.asarray(image)
    if opt.saturation and raw.dtype == np.uint8:
        sat = ((raw == 0) | (raw == 255)).reshape(-1)
        if sat.any():
            counts = np.bincount(c["idx"], minlength=nblocks)
            prior = np.bincount(c["idx"], weights=sat, minlength=nblocks) > 0.05 * counts
    h = np.add.reduceat(c["ep"] * x[c["perm"]], c["starts"], axis=1).T  # (B, K) = E_b x_b
    # hypotheses: every learning pose j, brightness s_j = median of the per-block scales
    # <h_b, P_jb> / |P_jb|^2, least-trimmed-squares cost over the better half of the blocks
    hp = np.matmul(c["bpt"], h[:, :, np.newaxis])[:, :, 0].T  # (M, B) = <P_jb, h_b>
    hh = np.einsum("bk,bk->b", h, h)
    ratio = hp * c["inv_pp"]
    ok_b = np.flatnonzero(~prior) if not prior.all() else np.arange(nblocks)
    half = max(1, nblocks // 2)

    def lts(rows: np.ndarray, cols: np.ndarray, s_m: np.ndarray) -> np.ndarray:
        # e_jb = |h_b / s_j - P_jb|^2 / |P_jb|^2 = A_jb / s_j^2 - 2 R_jb / s_j + pp / ppf
        sub = np.ix_(rows, cols)
        inv = np.where(s_m > 0, 1.0 / np.where(s_m > 0, s_m, 1.0), 0.0)[:, np.newaxis]
        e = hh_pp[sub] * (inv * inv)
        e -= ratio[sub] * (2.0 * inv)
        e += unit[sub]
        n_half = max(1, cols.size // 2)
        cost = np.partition(e, n_half - 1, axis=1)[:, :n_half].sum(axis=1)
        return np.where(s_m > 0, cost * (half / n_half), np.inf)

    def row_median(a: np.ndarray) -> np.ndarray:
        n = a.shape[1]
        mid = n // 2
        if n % 2:
            return np.partition(a, mid, axis=1)[:, mid]
        part = np.partition(a, (mid - 1, mid), axis=1)
        return 0.5 * (part[:, mid - 1] + part[:, mid])

    hh_pp = hh[np.newaxis, :] * c["inv_pp"]
    unit = c["unit"]
    # screen: brightness from every 4th usable block and the trimmed cost over every
    # 2nd (the medians and partitions over M x B are the costly part), then the exact
    # scores for the best few
    n_exact = max(8 * opt.candidates, 24)
    if ok_b.size >= 32 and ratio.shape[0] > n_exact:
        rows = np.arange(ratio.shape[0])
        pre = lts(rows, ok_b[::2], row_median(ratio[:, ok_b[::4]]))
        rows = np.argpartition(pre, n_exact - 1)[:n_exact]
    else:
        rows = np.arange(ratio.shape[0])
    s_rows = row_median(ratio[np.ix_(rows, ok_b)])
    cost_rows = lts(rows, ok_b, s_rows)
    order = np.argsort(cost_rows, kind="stable")[: opt.candidates]
    cands = rows[order]
    cost = dict(zip(cands.tolist(), cost_rows[order].tolist(), strict=True))
    s_m = dict(zip(cands.tolist(), s_rows[order].tolist(), strict=True))
    man = c["man"]
    lo, hi = man.lower, man.upper
    step = model._step
    # the refinement may follow the spline a little past the box (a view just outside
    # fits the box edge otherwise, with the strip that entered the window rejected)
    lo_x, hi_x = lo - opt.extrapolate * step, hi + opt.extrapolate * step
    best: tuple[float, np.ndarray, float, np.ndarray, np.ndarray, int, int] | None = None
    found: list[np.ndarray] = []  # refined poses so far
    for j in cands.tolist():
        if not math.isfinite(cost[j]):
            continue
        q = c["grid_q"][j].copy()
        s = float(s_m[j])
        it = 0
        merged = False
        for it in range(1, opt.max_iter + 1):  # noqa: B007 - reported
            jet = man.jet(q)
            p = jet[0].reshape(nblocks, k)
            w = _block_weights(_rel_residual(h, s, p), opt, prior)
            if np.count_nonzero(w) * k <= q.size + 1:
                break
            # Gauss-Newton on (q, s) for sum_b w_b ||h_b - s P_b(q)||^2
            jac = np.vstack([-s * jet[1:], -jet[0][np.newaxis]])  # (m + 1, B K)
            jw = (jac.reshape(-1, nblocks, k) * w[np.newaxis, :, np.newaxis]).reshape(jac.shape)
            delta = _solve(jw @ jac.T, -(jw @ (h.reshape(-1) - s * jet[0])))
            if delta is None:
                break
            q_new = np.clip(q + delta[:-1], lo_x, hi_x)
            s_new = s + float(delta[-1])
            if not s_new > 0.0:
                break
            done = bool(np.all(np.abs(q_new - q) <= opt.block_tol * step))
            q, s = q_new, s_new
            if done:
                break
            # joined an earlier candidate's optimum: it would converge there
            if any(bool(np.all(np.abs(q - qf) <= 5.0 * opt.block_tol * step)) for qf in found):
                merged = True
                break
        if merged:
            continue
        found.append(q)
        jet = man.jet(q)
        p = jet[0].reshape(nblocks, k)
        rel = _rel_residual(h, s, p)
        score = float(np.sort(np.where(prior, np.inf, rel))[:half].sum())
        if best is None or score < best[0]:
            best = (score, q, s, rel, jet, it, int(j))
    if best is None:  # every hypothesis had a non-positive brightness: not an image of this
        loc = model.locate(stack[0], refine=refine, search=search)  # type: ignore[arg-type]
        rejected = np.ones(model.image_shape, dtype=bool)
        return RobustLocation(
            loc, rejected, 1.0, False, False, math.nan, 0.0, math.inf, 0, -1, "blocks"
        )
    _, q, s, rel, jet, it, j = best
    p = jet[0].reshape(nblocks, k)
    thr_b = _block_threshold(rel, opt, prior)
    rej_b = prior | (rel >= thr_b)  # weight 0 in _block_weights
    unusable = prior  # rejected before the fit (clipped) or next to such blocks
    if opt.border_cutoff < 1.0 and rej_b.any():
        # hysteresis: a block next to a rejected one is rejected at a lower residual (an
        # occluder's edge covers its border blocks only in part)
        nb = math.isqrt(nblocks)
        eight = np.ones((3, 3), dtype=bool)
        high = rel > opt.border_cutoff * thr_b
        near = ndimage.binary_dilation(rej_b.reshape(nb, nb), structure=eight).reshape(-1)
        if prior.any():
            near_prior = ndimage.binary_dilation(prior.reshape(nb, nb), structure=eight)
            unusable = prior | (near_prior.reshape(-1) & high)
        rej_b = rej_b | (near & high)
    # box test.  With extrapolation: the fit ended more than box_tolerance learning steps
    # past the box.  Without (as eq. 15's refinement): at a bound, would an
    # unconstrained step leave the box by more than box_tolerance learning steps?
    lim = model.box_tolerance * step
    outside = bool(np.any((q < lo - lim) | (q > hi + lim)))
    at_bound = (q <= lo) | (q >= hi)
    if opt.extrapolate == 0.0 and at_bound.any() and np.count_nonzero(~rej_b) * k > q.size + 1:
        wd = np.repeat((~rej_b).astype(np.float64), k)
        jac = np.vstack([-s * jet[1:], -jet[0][np.newaxis]])
        jw = jac * wd
        delta = _solve(jw @ jac.T, -(jw @ (h.reshape(-1) - s * jet[0])))
        if delta is not None:
            dq = delta[:-1]
            outside = bool(np.any(((q <= lo) & (dq < -lim)) | ((q >= hi) & (dq > lim))))
    # pose information kept: Fisher information of the block shares per learning step,
    # trusted blocks over usable ones (low when the features were rejected and only
    # background fits)
    jq = jet[1:].reshape(q.size, nblocks, k) * step[:, np.newaxis, np.newaxis]
    info_b = np.einsum("abk,abk->b", jq, jq)
    # over the blocks the sensor left usable: clipped blocks (``prior``) are rejected
    # before the fit, not by it, and say nothing about a partial fit
    info_all = float(info_b[~unusable].sum())
    information = float(info_b[~rej_b].sum()) / info_all if info_all > 0.0 else 0.0
    # complete: rejected blocks take their prediction; eq. (14) sum, minus E c
    f = np.where(rej_b[:, np.newaxis], p, h / s).sum(axis=0) - model._mean_proj
    loc0 = model.locate_point(f, refine=refine, search=search)  # type: ignore[arg-type]
    # d over the trusted blocks at the answer: the block splines sum to the manifold
    # spline (interpolation is linear), so for the completed point with its rejected
    # blocks predicted at q, eq. (15) is ||sum_trusted (h_b / s - P_b(q))||.  It is
    # measured per group of neighbouring blocks (``distance_group``): residuals that
    # cancel across the window (a partial fit) count, interpolation error that cancels
    # between neighbours does not.
    q_ans = np.clip(loc0.q, lo, hi)
    p_ans = man.jet(q_ans)[0].reshape(nblocks, k)
    res_b = np.where(rej_b[:, np.newaxis], 0.0, h / s - p_ans)
    group, ngroups = _groups(c, opt.distance_group)
    sums = np.zeros((ngroups, k))
    np.add.at(sums, group, res_b)
    # scaled to the whole window: the residual per trusted group times sqrt(groups), so
    # that dropping blocks does not by itself make a view look closer (a partial fit
    # keeps few); an unoccluded view is unchanged
    kept = np.bincount(group, weights=(~rej_b).astype(np.float64), minlength=ngroups)
    kept_frac = float(kept.sum()) / nblocks
    d_in = math.sqrt(float(np.einsum("gk,gk->", sums, sums)) / max(kept_frac, 1e-3))
    d_blk = math.sqrt(float(np.einsum("bk,bk->", res_b, res_b)))
    # the box verdict of eq. (15) for the completed point (d0 <= threshold tells it apart)
    box_out = loc0.distance <= model.threshold and not loc0.in_range
    if refine and not box_out and loc0.distance > model.threshold:
        box_out = _outside(model, f, loc0)
    loc = Location(
        q=loc0.q,
        distance=d_in,
        in_range=bool(d_in <= model.threshold and not box_out and not outside),
        point=f,
        q_nearest=loc0.q_nearest,
        distance_nearest=loc0.distance_nearest,
        iterations=loc0.iterations,
    )
    # distance from feature space over the trusted blocks, per pixel relative to the
    # learning images' residual (eq. 10 truncated to K): the reconstruction of the
    # completed point is c + E^T f (f = E (x / s) - E c where no block was rejected)
    residual = _residual_ratio(model, c, x, s, f, rej_b)
    rejected = rej_b[c["idx"]].reshape(model.image_shape)
    frac = float(rejected.mean())
    med = float(np.median(rel))
    trusted = bool(
        frac <= opt.max_rejected
        and med <= opt.max_block_residual
        and information >= opt.min_information
        and residual >= opt.min_residual
    )
    return RobustLocation(
        location=loc,
        rejected=rejected,
        rejected_fraction=frac,
        trusted=trusted,
        in_range=bool(trusted and loc.in_range),
        sigma=math.nan,
        scale=s,
        sigma_ratio=med,
        iterations=it,
        hypothesis=j,
        method="blocks",
        block_q=q.copy(),
        information=information,
        block_distance=d_blk,
        residual=residual,
    )


def _residual_ratio(
    model: EigenspaceModel,
    c: dict[str, Any],
    x: np.ndarray,
    s: float,
    f: np.ndarray,
    rejected_blocks: np.ndarray,
) -> float:
    """Median over the kept blocks of the rms standardised reconstruction residual.

    ``x`` (N,) the prefiltered, peak-scaled image, ``s`` its fitted brightness (x / s
    has unit energy like eq. 3's), ``f`` (K,) the completed point.  The residual of
    each pixel is divided by the learning images' rms residual there
    (:func:`_inv_pixel_scale`); NaN when every block is rejected.
    """
    keep = ~rejected_blocks
    if not keep.any():
        return math.nan
    inv, _ = _inv_pixel_scale(model)
    recon = model.mean + f @ model._eigenvectors  # c + E^T f, (N,)
    r = (x / s - recon) * inv
    counts = c.get("counts")
    if counts is None:
        counts = np.bincount(c["idx"], minlength=c["B"]).astype(np.float64)
        c["counts"] = counts
    per_block = np.bincount(c["idx"], weights=r * r, minlength=c["B"]) / counts
    return math.sqrt(_median_exact(per_block[keep]))


def locate_robust(
    model: EigenspaceModel,
    image: Any,
    *,
    options: RobustOptions | None = None,
    refine: bool = True,
    search: str = "index",
) -> RobustLocation:
    """Locate an image that may be partly occluded (robust eq. 14, then eq. 15).

    Parameters
    ----------
    model : EigenspaceModel
    image : array_like of shape (H, W) or (N,)
    options : RobustOptions, optional
    refine, search
        As :meth:`EigenspaceModel.locate`.

    Returns
    -------
    RobustLocation
        ``in_range`` is False when the window is not trusted (too much rejected)
        or the point is out of range.
    """
    opt = options if options is not None else RobustOptions()
    with one_blas_thread():
        return _checked(model, image, opt, refine, search)


def _checked(
    model: EigenspaceModel, image: Any, opt: RobustOptions, refine: bool, search: str
) -> RobustLocation:
    # extreme inputs (a 1e300 pixel among ones) may under/overflow inside the fit; the
    # result is checked below instead
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        res = _locate_robust(model, image, opt, refine, search)
    if not (np.all(np.isfinite(res.q)) and math.isfinite(res.distance)):
        raise ImageError(
            "robust projection failed numerically: the image's dynamic range is too large "
            "(values spanning more than ~1e150)"
        )
    return res


def _locate_robust(
    model: EigenspaceModel, image: Any, opt: RobustOptions, refine: bool, search: str
) -> RobustLocation:
    method = opt.method
    if method == "auto":
        method = "blocks" if model.block_points is not None else "pixels"
    if method == "blocks":
        if model.block_points is None:
            raise EigenspaceError(
                "method='blocks' needs a model fitted with block projections (fit(..., blocks=8))"
            )
        return _locate_blocks(model, image, opt, refine, search)
    f, rejected, sigma, scale, ratio, it, hyp = robust_project(model, image, opt)
    loc = model.locate_point(f, refine=refine, search=search)  # type: ignore[arg-type]
    frac = float(rejected.mean())
    # too small a residual: the image lacks the detail every learning image has
    # (RobustOptions.min_residual; sigma_ratio is already relative to the model's residual)
    trusted = bool(
        frac <= opt.max_rejected
        and opt.min_residual <= ratio <= opt.max_sigma_ratio
        and scale > 0.0
    )
    return RobustLocation(
        location=loc,
        rejected=rejected,
        rejected_fraction=frac,
        trusted=trusted,
        in_range=bool(trusted and loc.in_range),
        sigma=sigma,
        scale=scale,
        sigma_ratio=float(ratio),
        iterations=it,
        hypothesis=hyp,
    )


@dataclass(frozen=True, eq=False)
class ThresholdCalibration:
    """Result of :func:`calibrate_threshold_from_images`.

    Attributes
    ----------
    threshold : float
        The new threshold on d.
    distances : ndarray of shape (M,)
        d of each held-out in-range image (eq. 15).
    quantile : float
        The quantile of ``distances`` used.
    margin : float
        Factor applied to that quantile.
    heuristic : float
        The model's previous threshold, for comparison.
    """

    threshold: float
    distances: np.ndarray
    quantile: float
    margin: float
    heuristic: float


def calibrate_threshold_from_images(
    model: EigenspaceModel,
    images: Any,
    *,
    quantile: float = 1.0,
    margin: float = 1.5,
    robust: bool = False,
    options: RobustOptions | None = None,
) -> ThresholdCalibration:
    """Set the out-of-range threshold from held-out images known to be in range.

    The in-range distance d (eq. 15) is the residual of interpolation, PCA
    truncation and sensor noise; it is measured on images taken at random
    displacements *between* the learning grid points (with the sensor's
    noise), and the threshold is ``margin * quantile(d)``.  Use the result
    with ``model.replace(threshold=cal.threshold)``.

    Parameters
    ----------
    model : EigenspaceModel
    images : array_like of shape (M, H, W)
        In-range images not used for learning, M >= 10.
    quantile : float
        In (0, 1]; 1.0 = the largest held-out distance.
    margin : float
        >= 1, safety factor on that quantile.
    robust : bool
        Measure d after the robust projection (for models used with :func:`locate_robust`).
    options : RobustOptions, optional

    Returns
    -------
    ThresholdCalibration
    """
    if not (0.0 < quantile <= 1.0):
        raise EigenspaceError(f"quantile must be in (0, 1], got {quantile!r}")
    if not (math.isfinite(margin) and margin >= 1.0):
        raise EigenspaceError(f"margin must be a finite number >= 1, got {margin!r}")
    stack = as_image_stack(images, model.image_shape)
    if stack.shape[0] < 10:
        raise EigenspaceError(
            f"need at least 10 held-out images to calibrate a threshold, got {stack.shape[0]}"
        )
    if robust:
        d = np.array([locate_robust(model, im, options=options).distance for im in stack])
    else:
        d = np.array([loc.distance for loc in model.locate_many(stack)])
    thr = float(margin * np.quantile(d, quantile))
    if not thr > 0.0:
        raise EigenspaceError("held-out distances are all zero; cannot calibrate a threshold")
    return ThresholdCalibration(thr, d, float(quantile), float(margin), model.threshold)


# ------------------------------------------------------------------ benchmark
def bench_main(argv: list[str] | None = None) -> int:
    """``python -m eigenspace.robust``: time the robust locate on a synthetic model.

    (runpy warns that ``eigenspace.robust`` was already imported by the package;
    harmless.  ``python -c "import eigenspace.robust as r; r.bench_main()"`` is the same.)

    A hole-slot-sized model (128 x 128 window, x, y over +-8 px and theta over
    +-10 deg on an 11^3 grid, K = 10; the rig's hole-slot scene is 128 px, 11^3,
    10-D), learned from warped windows of a band-limited texture with sigma = 2
    grey-level noise; test windows at random in-range poses, clean and with a
    foreign texture patch over 10% of the window.  Prints a table of the median
    and 90th-percentile time per window (wall clock and thread CPU time) for
    the ordinary and the robust locate, and the mean error, BLAS pinned to one
    thread as in the servo loops.  ``--quick``: a 7^3 grid and 64 px.
    """
    import argparse
    import sys
    import time

    from . import synthetic as syn
    from .model import fit
    from .threads import blas_threads

    ap = argparse.ArgumentParser(prog="python -m eigenspace.robust", description=bench_main.__doc__)
    ap.add_argument("--quick", action="store_true", help="7^3 grid, 64 px window")
    ap.add_argument("--images", type=int, default=40, help="test windows per condition")
    ap.add_argument("--passes", type=int, default=3, help="timing passes (best is reported)")
    args = ap.parse_args(argv)
    if args.images < 1 or args.passes < 1:
        print("python -m eigenspace.robust: --images and --passes must be >= 1", file=sys.stderr)
        return 2
    window, n = (64, 7) if args.quick else (128, 11)
    rng = np.random.default_rng(0)
    tex = syn.texture(2 * window + 64, seed=5)
    axes = [np.linspace(-8.0, 8.0, n), np.linspace(-8.0, 8.0, n), np.linspace(-10.0, 10.0, n)]
    t0 = time.perf_counter()
    learn = syn.to_sensor(syn.warped_windows(tex, syn.grid(*axes), window, supersample=1), seed=1)
    model = fit(learn, axes, dims=10)
    learn_s = time.perf_counter() - t0
    q = rng.uniform(-1.0, 1.0, (args.images, 3)) * np.array([8.0, 8.0, 10.0])
    clean = syn.to_sensor(syn.warped_windows(tex, q, window, supersample=1), seed=2)
    other = syn.to_sensor(
        syn.warped_windows(syn.texture(2 * window + 64, seed=77), q, window, supersample=1), seed=3
    )
    side = round(math.sqrt(0.1 * window * window))
    occluded = clean.copy()
    for i in range(len(q)):
        y, x = rng.integers(0, window - side + 1, 2)
        occluded[i, y : y + side, x : x + side] = other[i, y : y + side, x : x + side]
    rows = []
    with blas_threads(1):
        for cond, images in (("clean", clean), ("occluded 10%", occluded)):
            for name, fn in (("locate", model.locate), ("locate_robust", model.locate_robust)):
                fn(images[0])  # caches (block spline, basis) built outside the timing
                best_w, best_c, err = math.inf, math.inf, math.nan
                p90 = math.inf
                for _ in range(args.passes):
                    wall, cpu, est = [], [], []
                    for im in images:
                        w0, c0 = time.perf_counter(), time.thread_time()
                        res = fn(im)
                        cpu.append(time.thread_time() - c0)
                        wall.append(time.perf_counter() - w0)
                        est.append(res.q)
                    if np.median(wall) < best_w:
                        best_w, p90 = float(np.median(wall)), float(np.quantile(wall, 0.9))
                    best_c = min(best_c, float(np.median(cpu)))
                    e = np.array(est) - q
                    err = float(np.mean(np.linalg.norm(e[:, :2], axis=1)))
                rows.append((cond, name, best_w * 1e3, p90 * 1e3, best_c * 1e3, err))
    print(
        f"robust locate timing: {window} x {window} px, {n}^3 grid, K = 10, "
        f"{args.images} windows per condition, best of {args.passes} passes, BLAS 1 thread "
        f"(learning {learn_s:.1f} s)"
    )
    print()
    print("| condition | method | median ms | p90 ms | median CPU ms | mean error px |")
    print("|---|---|---|---|---|---|")
    for cond, name, med, p90, cpu_ms, err in rows:
        print(f"| {cond} | {name} | {med:.2f} | {p90:.2f} | {cpu_ms:.2f} | {err:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(bench_main())
