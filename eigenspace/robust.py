"""Occlusion-tolerant projection and data-driven out-of-range thresholds.

Beyond the paper.  The projection of eq. (14) is a least-squares fit of the
(normalised) image by the eigenspace: every pixel counts, so a foreign patch
covering 10% of the window drags f_c far from the manifold.  Here the image
is instead fitted *robustly* by the eigenspace basis, after Leonardis and
Bischof ("Robust recognition using eigenimages", CVIU 78, 2000):

1. the raw (prefiltered, not normalised) image x (N,) is modelled as
   ``x ~= a_0 c + E^T a`` — the unknown brightness scale a_0 replaces the
   unit-energy normalisation of eq. (3), which the occluder would corrupt;
2. hypotheses: the plain least-squares fit and, when that leaves many
   outliers, fits on random pixel subsets that are pruned by their own
   residuals (hypothesise-and-test);
3. the hypothesis with the smallest trimmed residual (least trimmed squares
   over the best half of the pixels) is refined by iteratively reweighted
   least squares with Tukey's biweight, the scale sigma taken from the median
   absolute residual;
4. pixels with |r| > ``cutoff`` sigma are *rejected*; they are replaced by the
   model's prediction a_0 c + E^T a and the completed image is projected by
   the ordinary eq. (14), so that a clean image gives the ordinary f_c.

:func:`locate_robust` returns the :class:`~eigenspace.Location` of that point
together with the rejection mask and a ``trusted`` flag (False when more than
``max_rejected`` of the window was rejected; then ``in_range`` is False too).

:func:`calibrate_threshold_from_images` sets the out-of-range threshold on d
from held-out in-range images instead of the grid-spacing heuristic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import ndimage

from .errors import EigenspaceError
from .normalize import as_image_stack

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
    cutoff : float
        Tukey biweight constant in units of the residual scale sigma; pixels
        with |r| > cutoff * sigma get weight 0 and are reported as rejected
        (4.685: 95% efficiency on Gaussian noise).
    max_rejected : float
        Largest rejected fraction of the window that is still trusted, in (0, 1).
    max_sigma_ratio : float
        Largest trusted ratio of the residual scale sigma to the model's own
        residual (the PCA truncation error of the learning images, see
        :func:`expected_sigma`).  Beyond half the window occluded the median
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
    seed : int
        Seed of the pixel subsets (the result is deterministic).
    """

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
    seed: int = 0

    def __post_init__(self) -> None:
        checks = (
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
        and a positive brightness scale.
    in_range : bool
        ``trusted and location.in_range``: act on the estimate only if True.
    sigma : float
        Robust residual scale, grey levels of the (prefiltered) input image.
    scale : float
        a_0, the fitted brightness of the mean image (the image's energy without outliers).
    sigma_ratio : float
        sigma / (scale * expected_sigma(model)): 1 for an image the model explains
        as well as its learning images.
    iterations : int
        IRLS iterations of the winning hypothesis.
    hypothesis : int
        Which hypothesis won (0: the plain least-squares fit).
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


def _weights(r: np.ndarray, sigma: float, opt: RobustOptions, shape: tuple[int, int]) -> np.ndarray:
    """Tukey biweights of the residuals, per pixel and per neighbourhood.

    Per pixel: u = r / (cutoff sigma).  Per neighbourhood (``spatial`` > 0): the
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
    return w


def _irls(
    b: np.ndarray,
    x: np.ndarray,
    a: np.ndarray,
    opt: RobustOptions,
    floor: float,
    shape: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Tukey-biweight IRLS from coefficients a; returns (a, residual, sigma, iterations)."""
    r = x - a @ b
    sigma = _sigma(r, floor)
    it = 0
    for it in range(1, opt.max_iter + 1):  # noqa: B007 - reported
        w = _weights(r, sigma, opt, shape)
        if np.count_nonzero(w) <= b.shape[0]:
            break
        bw = b * w
        a_new = _solve(bw @ b.T, bw @ x)
        if a_new is None:
            break
        change = float(np.max(np.abs(a_new - a))) / max(float(np.max(np.abs(a_new))), 1e-300)
        a = a_new
        r = x - a @ b
        sigma = _sigma(r, floor)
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
) -> tuple[np.ndarray, np.ndarray, float, float, int, int]:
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
        Residual scale, in the input's grey levels (after the prefilter).
    scale : float
        Fitted a_0 (<= 0 means the fit failed: then f is the plain projection).
    iterations : int
    hypothesis : int

    Raises
    ------
    ImageError
        Bad image (shape, dtype, NaN, all zero), as :meth:`EigenspaceModel.project`.
    """
    opt = options if options is not None else RobustOptions()
    stack = as_image_stack(image, model.image_shape, single=True)
    filt = model.prefilter.apply(stack) if model.prefilter is not None else stack
    x = filt.reshape(-1)
    rms = float(np.sqrt(np.mean(x * x)))
    if not rms > 0.0:
        model.project(stack[0])  # raises the ordinary "zero energy" ImageError
    b, gram = _basis(model)
    k1 = b.shape[0]
    shape = model.image_shape
    # sigma floor: below 1e-3 of the image's rms the fit is exact anyway
    floor = 1e-3 * rms
    a0 = _solve(gram, b @ x)
    if a0 is None:
        raise EigenspaceError("robust projection: the eigenspace basis is singular")
    best_a, best_r, best_sigma, best_it = _irls(b, x, a0, opt, floor, shape)
    best_h = 0
    frac = float(np.mean(_weights(best_r, best_sigma, opt, shape) == 0.0))
    if frac > opt.clean_fraction and opt.hypotheses > 0:
        rng = np.random.default_rng(opt.seed)
        n = x.size
        size = min(n, opt.subset * k1)
        best_cost = _trimmed_cost(best_r)
        for h in range(1, opt.hypotheses + 1):
            a_h = _subset_hypothesis(b, x, rng.choice(n, size=size, replace=False), k1)
            if a_h is None:
                continue
            cost = _trimmed_cost(x - a_h @ b)
            if cost < best_cost:
                best_cost, best_h, a_best0 = cost, h, a_h
        if best_h:
            best_a, best_r, best_sigma, best_it = _irls(b, x, a_best0, opt, floor, shape)
            if _trimmed_cost(best_r) > best_cost * 1.5:  # IRLS went astray: keep the plain one
                best_a, best_r, best_sigma, best_it = _irls(b, x, a0, opt, floor, shape)
                best_h = 0
    rejected = _weights(best_r, best_sigma, opt, model.image_shape) == 0.0
    scale = float(best_a[0])
    if scale <= 0.0 or not np.all(np.isfinite(best_a)):
        f = model.project(stack[0])
        return f, rejected.reshape(model.image_shape), best_sigma, scale, best_it, best_h
    # Complete the image with the model's prediction and project it normally (eq. 3, 14).
    completed = np.where(rejected, best_a @ b, x)
    energy = float(completed @ completed)
    f = (model._eigenvectors @ completed) / math.sqrt(energy) - model._mean_proj
    return f, rejected.reshape(model.image_shape), best_sigma, scale, best_it, best_h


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
    f, rejected, sigma, scale, it, hyp = robust_project(model, image, opt)
    loc = model.locate_point(f, refine=refine, search=search)  # type: ignore[arg-type]
    frac = float(rejected.mean())
    ratio = sigma / (scale * expected_sigma(model)) if scale > 0.0 else math.inf
    trusted = bool(frac <= opt.max_rejected and ratio <= opt.max_sigma_ratio and scale > 0.0)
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
