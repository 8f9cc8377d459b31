"""The pixel method of the robust projection (models without block projections).

The raw image x is fitted as ``a_0 c + E^T a`` by iteratively reweighted
least squares with Tukey's biweight, per pixel and per neighbourhood, on
residuals standardised by the learning images' own reconstruction error
(``model.residual_rms``), optionally from random-subset hypotheses pruned by
their residuals (Leonardis and Bischof); rejected pixels are replaced by the
prediction and the completed image is projected by eq. (14).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import ndimage

from ..errors import EigenspaceError
from ..normalize import as_image_stack
from .common import MAD_TO_SIGMA, PerModelCache, peak_scaled, pixel_scale, solve
from .options import RobustLocation, RobustOptions, residual_cut

if TYPE_CHECKING:
    from ..model import EigenspaceModel

__all__ = ["PixelProjection", "locate_pixels", "robust_project"]


@dataclass(frozen=True, eq=False)
class PixelProjection:
    """Result of :func:`robust_project`.

    Attributes
    ----------
    f : ndarray of shape (K,)
        Eigenspace point of the completed image (eq. 14).
    rejected : ndarray of shape (H, W), bool
        Pixels rejected as outliers.
    sigma : float
        Robust residual scale, in the input's grey levels (after the prefilter)
        at a pixel of median expected residual.
    scale : float
        Fitted a_0 (<= 0 means the fit failed: then f is the plain projection).
    sigma_ratio : float
        Residual scale relative to the learning images' (1: explained as well).
    iterations : int
        IRLS iterations of the winning hypothesis.
    hypothesis : int
        The winning hypothesis (0: the plain least-squares fit).
    """

    f: np.ndarray
    rejected: np.ndarray
    sigma: float
    scale: float
    sigma_ratio: float
    iterations: int
    hypothesis: int


@dataclass(frozen=True, eq=False)
class PixelBasis:
    """B (K + 1, N) = [c; e_1; ...; e_K] and its Gram matrix B B^T (K + 1, K + 1)."""

    b: np.ndarray
    gram: np.ndarray


def _build_basis(model: EigenspaceModel) -> PixelBasis:
    b = np.vstack([model.mean[np.newaxis, :], model.eigenvectors_flat]).astype(np.float64)
    b.setflags(write=False)
    return PixelBasis(b, b @ b.T)


_basis: PerModelCache[PixelBasis] = PerModelCache(_build_basis)


def _median(a: np.ndarray) -> float:
    """Median of a non-negative array, from every 3rd value when large (speed)."""
    s = a[::3] if a.size > 3000 else a
    return float(np.partition(s, s.size // 2)[s.size // 2])


def _sigma(r: np.ndarray, floor: float) -> float:
    return max(MAD_TO_SIGMA * _median(np.abs(r)), floor)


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
        a_new = solve(bw @ b.T, bw @ x)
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
) -> PixelProjection:
    """Robust eigenspace coordinates of an image (see the module docstring).

    Parameters
    ----------
    model : EigenspaceModel
    image : array_like of shape (H, W) or (N,)
        uint8 or float, any brightness scale.
    options : RobustOptions, optional

    Returns
    -------
    PixelProjection

    Raises
    ------
    ImageError
        Bad image (shape, dtype, NaN, all zero), as :meth:`EigenspaceModel.project`.
    """
    opt = options if options is not None else RobustOptions()
    raw = np.asarray(image)
    stack = as_image_stack(raw, model.image_shape, single=True)
    filt = model.prefilter.apply(stack) if model.prefilter is not None else stack
    x = peak_scaled(filt.reshape(-1))
    rms = float(np.sqrt(np.mean(x * x)))
    if not rms > 0.0:
        model.project(stack[0])  # raises the ordinary "zero energy" ImageError
    basis = _basis(model)
    b, gram = basis.b, basis.gram
    k1 = b.shape[0]
    shape = model.image_shape
    scale_px = pixel_scale(model)
    inv_scale, unit = scale_px.inv, scale_px.unit
    prior = _saturated(raw, model, opt)
    # sigma floor (standardised units): below 1e-3 of the image's rms the fit is exact anyway
    floor = 1e-3 * rms * float(np.median(inv_scale))
    if prior is not None:
        keep = ~prior
        if np.count_nonzero(keep) <= 2 * k1:
            keep = np.ones_like(prior)
        bk = b[:, keep]
        a0 = solve(bk @ bk.T, bk @ x[keep])
    else:
        a0 = solve(gram, b @ x)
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
        return PixelProjection(f, rejected.reshape(shape), grey, scale, math.inf, best_it, best_h)
    # Complete the image with the model's prediction and project it normally (eq. 3, 14).
    completed = np.where(rejected, best_a @ b, x)
    energy = float(completed @ completed)
    f = (model.eigenvectors_flat @ completed) / math.sqrt(energy) - model.mean_projection
    return PixelProjection(f, rejected.reshape(shape), grey, scale, ratio, best_it, best_h)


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


def locate_pixels(
    model: EigenspaceModel, image: Any, opt: RobustOptions, refine: bool, search: str
) -> RobustLocation:
    """The pixel method: :func:`robust_project`, then eq. (15) and the trust tests."""
    pr = robust_project(model, image, opt)
    loc = model.locate_point(pr.f, refine=refine, search=search)  # type: ignore[arg-type]
    frac = float(pr.rejected.mean())
    # too small a residual: the image lacks the detail every learning image has
    # (RobustOptions.min_residual; sigma_ratio is already relative to the model's residual)
    trusted = bool(
        frac <= opt.max_rejected
        and residual_cut(opt, model.robust_min_residual) <= pr.sigma_ratio <= opt.max_sigma_ratio
        and pr.scale > 0.0
    )
    return RobustLocation(
        location=loc,
        rejected=pr.rejected,
        rejected_fraction=frac,
        trusted=trusted,
        in_range=bool(trusted and loc.in_range),
        sigma=pr.sigma,
        scale=pr.scale,
        sigma_ratio=float(pr.sigma_ratio),
        iterations=pr.iterations,
        hypothesis=pr.hypothesis,
    )
