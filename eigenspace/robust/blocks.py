"""The block method of the robust projection (models with block projections).

f_c = E x / ||x|| is a sum over image blocks, f_c = sum_b E_b x_b / ||x||,
and :func:`eigenspace.fit` stores each learning image's block shares P_jb
(M x b^2 x K), interpolated over q by the same B-spline (eq. 12) as the
manifold.  An image's block shares h_b = E_b x_b must then equal s P_b(q)
for one q and one brightness s (which replaces eq. 3's norm, that an
occluder would corrupt).  The steps, one function each:

1. :func:`block_shares`: h_b, and the blocks clipped by the sensor.
2. :func:`hypotheses`: every learning pose j, scored by least trimmed
   squares over the best half of the blocks with s_j the median of the
   per-block scales; the best few are kept.
3. :func:`best_fit`: each is refined by Gauss-Newton on (q, s) over the
   spline, reweighting blocks by Tukey's biweight of their relative residual
   |h_b / s - P_b(q)| / |P_b(q)| (cut at ``block_cutoff`` times its median).
4. :func:`rejected_blocks`: the outliers, with hysteresis at the border of
   the rejected region.
5. :func:`locate_blocks`: rejected blocks are replaced by their prediction
   P_b(q), the completed point is located by eq. (15), and the trust tests of
   :mod:`eigenspace.robust.trust` decide whether it is believed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import ndimage

from ..location import Location, block_index
from ..manifold import SplineManifold
from ..normalize import as_image_stack
from . import trust
from .common import PerModelCache, median_exact, peak_scaled, solve
from .options import RobustLocation, RobustOptions, residual_cut

if TYPE_CHECKING:
    from ..model import EigenspaceModel

__all__ = ["BlockCache", "BlockFit", "BlockInput", "block_cache", "locate_blocks"]


@dataclass(frozen=True, eq=False)
class BlockCache:
    """What the block method derives from a model once (see :data:`block_cache`).

    Attributes
    ----------
    bpt : ndarray of shape (B, M, K)
        Block b's share in every learning image, laid out for a batched matmul.
    inv_pp : ndarray of shape (M, B)
        1 / |P_jb|^2 (floored).
    unit : ndarray of shape (M, B)
        |P_jb|^2 / |P_jb|^2 floored: 1 except where the share vanishes.
    perm : ndarray of shape (N,)
        Pixel order that makes every block contiguous.
    starts : ndarray of shape (B,)
        First pixel of each block in ``perm`` order.
    ep : ndarray of shape (K, N)
        The eigenvectors with their pixels in ``perm`` order.
    man : SplineManifold
        The B-spline (eq. 12) through the block shares, B K values per q.
    grid_q : ndarray of shape (M, m)
        The learning poses.
    idx : ndarray of shape (N,)
        Block of every pixel (:func:`eigenspace.location.block_index`).
    counts : ndarray of shape (B,)
        Pixels per block.
    nblocks, k : int
        B and K.
    groups : dict
        Group of every block and the group count, by group side (filled lazily
        by :func:`eigenspace.robust.trust.groups`).
    """

    bpt: np.ndarray
    inv_pp: np.ndarray
    unit: np.ndarray
    perm: np.ndarray
    starts: np.ndarray
    ep: np.ndarray
    man: SplineManifold
    grid_q: np.ndarray
    idx: np.ndarray
    counts: np.ndarray
    nblocks: int
    k: int
    groups: dict[int, tuple[np.ndarray, int]] = field(default_factory=dict)


def _build_block_cache(model: EigenspaceModel) -> BlockCache:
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
    return BlockCache(
        bpt=np.ascontiguousarray(bp.transpose(1, 0, 2)),
        inv_pp=inv_pp,
        unit=pp * inv_pp,
        perm=perm,
        starts=np.searchsorted(idx[perm], np.arange(nblocks)),
        ep=np.ascontiguousarray(model.eigenvectors_flat[:, perm], dtype=np.float64),
        man=man,
        grid_q=grid_q,
        idx=idx,
        counts=np.bincount(idx, minlength=nblocks).astype(np.float64),
        nblocks=nblocks,
        k=k,
    )


#: The spline over the learning images' block shares and its companions, per model.
block_cache: PerModelCache[BlockCache] = PerModelCache(_build_block_cache)


@dataclass(frozen=True, eq=False)
class BlockInput:
    """An image prepared for the block method.

    Attributes
    ----------
    x : ndarray of shape (N,)
        The prefiltered image divided by its largest magnitude.
    h : ndarray of shape (B, K)
        Its block shares E_b x_b.
    prior : ndarray of shape (B,), bool
        Blocks rejected before the fit (more than 5% clipped pixels).
    image : ndarray of shape (H, W)
        The image as given, validated.
    """

    x: np.ndarray
    h: np.ndarray
    prior: np.ndarray
    image: np.ndarray


@dataclass(frozen=True, eq=False)
class BlockFit:
    """The winning refined hypothesis of :func:`best_fit`.

    Attributes
    ----------
    score : float
        Sum of the better half of the relative block residuals.
    q : ndarray of shape (m,)
        The pose of the block fit (may lie up to ``extrapolate`` steps outside the box).
    s : float
        The fitted brightness.
    rel : ndarray of shape (B,)
        Relative block residuals at (q, s).
    jet : ndarray of shape (m + 1, B K)
        The block spline and its partial derivatives at q.
    iterations : int
        Gauss-Newton iterations.
    hypothesis : int
        The learning pose the refinement started from.
    """

    score: float
    q: np.ndarray
    s: float
    rel: np.ndarray
    jet: np.ndarray
    iterations: int
    hypothesis: int


def block_shares(
    model: EigenspaceModel, c: BlockCache, image: Any, opt: RobustOptions
) -> BlockInput:
    """Step 1: validate the image, its block shares h_b and the clipped blocks."""
    stack = as_image_stack(image, model.image_shape, single=True)
    filt = model.prefilter.apply(stack) if model.prefilter is not None else stack
    x = peak_scaled(filt.reshape(-1))
    if not float(x @ x) > 0.0:
        model.project(stack[0])  # raises the ordinary "zero energy" ImageError
    # blocks with clipped pixels (8-bit sensor at 0 or 255) are rejected before the fit
    prior = np.zeros(c.nblocks, dtype=bool)
    raw = np.asarray(image)
    if opt.saturation and raw.dtype == np.uint8:
        sat = ((raw == 0) | (raw == 255)).reshape(-1)
        if sat.any():
            prior = np.bincount(c.idx, weights=sat, minlength=c.nblocks) > 0.05 * c.counts
    h = np.add.reduceat(c.ep * x[c.perm], c.starts, axis=1).T  # (B, K) = E_b x_b
    return BlockInput(x=x, h=h, prior=prior, image=stack[0])


def _row_median(a: np.ndarray) -> np.ndarray:
    n = a.shape[1]
    mid = n // 2
    if n % 2:
        return np.partition(a, mid, axis=1)[:, mid]
    part = np.partition(a, (mid - 1, mid), axis=1)
    return 0.5 * (part[:, mid - 1] + part[:, mid])


def hypotheses(
    c: BlockCache, inp: BlockInput, opt: RobustOptions
) -> list[tuple[int, float, float]]:
    """Step 2: the best ``opt.candidates`` learning poses as (j, trimmed cost, brightness s_j)."""
    h, prior, nblocks = inp.h, inp.prior, c.nblocks
    hp = np.matmul(c.bpt, h[:, :, np.newaxis])[:, :, 0].T  # (M, B) = <P_jb, h_b>
    hh = np.einsum("bk,bk->b", h, h)
    ratio = hp * c.inv_pp  # per-block brightness <h_b, P_jb> / |P_jb|^2
    ok_b = np.flatnonzero(~prior) if not prior.all() else np.arange(nblocks)
    half = max(1, nblocks // 2)
    hh_pp = hh[np.newaxis, :] * c.inv_pp
    unit = c.unit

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

    # screen: brightness from every 4th usable block and the trimmed cost over every
    # 2nd (the medians and partitions over M x B are the costly part), then the exact
    # scores for the best few
    n_exact = max(8 * opt.candidates, 24)
    if ok_b.size >= 32 and ratio.shape[0] > n_exact:
        rows = np.arange(ratio.shape[0])
        pre = lts(rows, ok_b[::2], _row_median(ratio[:, ok_b[::4]]))
        rows = np.argpartition(pre, n_exact - 1)[:n_exact]
    else:
        rows = np.arange(ratio.shape[0])
    s_rows = _row_median(ratio[np.ix_(rows, ok_b)])
    cost_rows = lts(rows, ok_b, s_rows)
    order = np.argsort(cost_rows, kind="stable")[: opt.candidates]
    return [
        (int(j), float(cost), float(s))
        for j, cost, s in zip(rows[order], cost_rows[order], s_rows[order], strict=True)
    ]


def rel_residual(h: np.ndarray, s: float, p: np.ndarray) -> np.ndarray:
    """|h_b / s - P_b| / |P_b| per block (denominator floored at half its median)."""
    r = h / s - p
    num = np.sqrt(np.einsum("bk,bk->b", r, r))
    den = np.sqrt(np.einsum("bk,bk->b", p, p))
    return num / np.maximum(den, 0.5 * median_exact(den) + 1e-300)


def block_threshold(rel: np.ndarray, opt: RobustOptions, prior: np.ndarray) -> float:
    """Rejection threshold on the relative block residual: cutoff x median, floored."""
    ok = rel[~prior] if prior.any() and not prior.all() else rel
    return max(opt.block_cutoff * median_exact(ok), opt.block_floor)


def _block_weights(rel: np.ndarray, opt: RobustOptions, prior: np.ndarray) -> np.ndarray:
    """Tukey weights of blocks by relative residual; ``prior`` blocks get 0."""
    u = rel / block_threshold(rel, opt, prior)
    w = np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
    w[prior] = 0.0
    return w


def best_fit(
    model: EigenspaceModel,
    c: BlockCache,
    inp: BlockInput,
    cands: list[tuple[int, float, float]],
    opt: RobustOptions,
) -> BlockFit | None:
    """Step 3: Gauss-Newton on (q, s) from each candidate; the best by trimmed residual.

    None when every hypothesis had a non-positive brightness (not an image of this).
    """
    h, prior, nblocks, k = inp.h, inp.prior, c.nblocks, c.k
    half = max(1, nblocks // 2)
    man = c.man
    step = model.learning_step
    # the refinement may follow the spline a little past the box (a view just outside
    # fits the box edge otherwise, with the strip that entered the window rejected)
    lo_x, hi_x = man.lower - opt.extrapolate * step, man.upper + opt.extrapolate * step
    best: BlockFit | None = None
    found: list[np.ndarray] = []  # refined poses so far
    for j, cost, s0 in cands:
        if not math.isfinite(cost):
            continue
        q = c.grid_q[j].copy()
        s = s0
        it = 0
        merged = False
        for it in range(1, opt.max_iter + 1):  # noqa: B007 - reported
            jet = man.jet(q)
            p = jet[0].reshape(nblocks, k)
            w = _block_weights(rel_residual(h, s, p), opt, prior)
            if np.count_nonzero(w) * k <= q.size + 1:
                break
            # Gauss-Newton on (q, s) for sum_b w_b ||h_b - s P_b(q)||^2
            jac = np.vstack([-s * jet[1:], -jet[0][np.newaxis]])  # (m + 1, B K)
            jw = (jac.reshape(-1, nblocks, k) * w[np.newaxis, :, np.newaxis]).reshape(jac.shape)
            delta = solve(jw @ jac.T, -(jw @ (h.reshape(-1) - s * jet[0])))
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
        rel = rel_residual(h, s, jet[0].reshape(nblocks, k))
        score = float(np.sort(np.where(prior, np.inf, rel))[:half].sum())
        if best is None or score < best.score:
            best = BlockFit(score, q, s, rel, jet, it, j)
    return best


def rejected_blocks(
    fit: BlockFit, opt: RobustOptions, prior: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Step 4: the rejected blocks, and the unusable ones (clipped or next to clipped), (B,) each."""
    rel = fit.rel
    nblocks = rel.size
    thr_b = block_threshold(rel, opt, prior)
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
    return rej_b, unusable


def locate_blocks(
    model: EigenspaceModel, image: Any, opt: RobustOptions, refine: bool, search: str
) -> RobustLocation:
    """The block method: steps 1-5 of the module docstring."""
    c = block_cache(model)
    inp = block_shares(model, c, image, opt)
    fit = best_fit(model, c, inp, hypotheses(c, inp, opt), opt)
    if fit is None:  # every hypothesis had a non-positive brightness: not an image of this
        loc = model.locate(inp.image, refine=refine, search=search)  # type: ignore[arg-type]
        rejected = np.ones(model.image_shape, dtype=bool)
        return RobustLocation(
            loc, rejected, 1.0, False, False, math.nan, 0.0, math.inf, 0, -1, "blocks"
        )
    h, s, prior = inp.h, fit.s, inp.prior
    nblocks, k = c.nblocks, c.k
    p = fit.jet[0].reshape(nblocks, k)
    rej_b, unusable = rejected_blocks(fit, opt, prior)
    outside = trust.block_fit_outside(model, c, inp, fit, rej_b, opt)
    information = trust.information_share(model, c, fit, rej_b, unusable)
    # complete: rejected blocks take their prediction; eq. (14) sum, minus E c
    f = np.where(rej_b[:, np.newaxis], p, h / s).sum(axis=0) - model.mean_projection
    loc0 = model.locate_point(f, refine=refine, search=search)  # type: ignore[arg-type]
    d_in, d_blk = trust.group_distance(
        c, h, s, rej_b, np.clip(loc0.q, c.man.lower, c.man.upper), opt
    )
    box_out = trust.completed_point_outside(model, f, loc0, refine)
    loc = Location(
        q=loc0.q,
        distance=d_in,
        in_range=bool(d_in <= model.threshold and not box_out and not outside),
        point=f,
        q_nearest=loc0.q_nearest,
        distance_nearest=loc0.distance_nearest,
        iterations=loc0.iterations,
        covariance=loc0.covariance,
    )
    residual = trust.residual_ratio(model, c, inp.x, s, f, rej_b)
    rejected = rej_b[c.idx].reshape(model.image_shape)
    frac = float(rejected.mean())
    med = float(np.median(fit.rel))
    trusted = bool(
        frac <= opt.max_rejected
        and med <= opt.max_block_residual
        and information >= opt.min_information
        and residual >= residual_cut(opt, model.robust_min_residual)
    )
    in_range, loc = trust.robust_verdict(
        model, inp.image, bool(trusted and loc.in_range), loc, rej_b
    )
    return RobustLocation(
        location=loc,
        rejected=rejected,
        rejected_fraction=frac,
        trusted=trusted,
        in_range=in_range,
        sigma=math.nan,
        scale=s,
        sigma_ratio=med,
        iterations=fit.iterations,
        hypothesis=fit.hypothesis,
        method="blocks",
        block_q=fit.q.copy(),
        information=information,
        block_distance=d_blk,
        residual=residual,
    )
