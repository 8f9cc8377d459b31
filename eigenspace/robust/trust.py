"""The trust tests of the block method: when a robust fit is not believed.

Dropping the blocks that do not match lets a view outside the learned box
fit part of it (its background fits some learned pose, its displaced
features are rejected as if occluded).  Four tests tell it apart:

(i) the box (:func:`block_fit_outside`, :func:`completed_point_outside`):
    the refinement follows the spline up to ``extrapolate`` learning steps
    past the box, and a fit ending more than ``box_tolerance`` steps outside
    is out of range;
(ii) the grouped distance (:func:`group_distance`): d is measured over
    groups of 2 x 2 blocks (``distance_group``) instead of as one sum over the
    window, in which a partial fit's residuals cancel;
(iii) the information share (:func:`information_share`): the trusted
    blocks' share of the pose information (the Fisher information of the
    block shares, sum_a ||dP_b/dq_a||^2 step_a^2); below ``min_information``
    the pose rests on what is left after the features were rejected;
(iv) the residual (:func:`residual_ratio`): the distance from feature space
    (x / s - (c + E^T f), eq. 10 truncated to K terms) over the trusted
    blocks, per pixel relative to the learning images' own
    (``model.residual_rms``).  Every learning image has detail the K
    eigenimages do not represent, so an image of the object leaves about that
    much (~0.2-1.1 on the rig's scenes); a view without the object's detail
    (an empty table) is reconstructed *too well*, below ``min_residual``.

The verdict (:func:`robust_verdict`) also asks the ordinary locate: an image
it accepts is in range (its tests are the in-range criterion of an
unoccluded image, and the trust tests above flag clean in-range views whose
few rejected blocks carried most of the pose information); an image of
which the block fit rejected nothing is judged by the ordinary locate alone
(there is nothing for the robust projection to tolerate).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..errors import EigenspaceError
from ..location import Location
from ..search import refine as refine_on_manifold
from .common import median_exact, pixel_scale, solve
from .options import RobustOptions

if TYPE_CHECKING:
    from ..model import EigenspaceModel
    from .blocks import BlockCache, BlockFit, BlockInput


def groups(c: BlockCache, g: int) -> tuple[np.ndarray, int]:
    """Group number of every block (g x g neighbouring blocks per group) and the count."""
    hit = c.groups.get(g)
    if hit is None:
        nb = math.isqrt(c.nblocks)
        if nb % g:
            raise EigenspaceError(
                f"RobustOptions.distance_group={g} does not divide the block grid's side {nb}"
            )
        b = np.arange(c.nblocks)
        hit = ((b // nb) // g * (nb // g) + (b % nb) // g, (nb // g) ** 2)
        c.groups.setdefault(g, hit)
    return hit


def block_fit_outside(
    model: EigenspaceModel,
    c: BlockCache,
    inp: BlockInput,
    fit: BlockFit,
    rej_b: np.ndarray,
    opt: RobustOptions,
) -> bool:
    """Test (i) on the block fit: does it end beyond the box?

    With extrapolation: the fit ended more than ``box_tolerance`` learning steps
    past the box.  Without (as eq. 15's refinement): at a bound, would an
    unconstrained step leave the box by more than ``box_tolerance`` learning steps?
    """
    q, s, jet, h, k = fit.q, fit.s, fit.jet, inp.h, c.k
    lo, hi = c.man.lower, c.man.upper
    lim = model.box_tolerance * model.learning_step
    outside = bool(np.any((q < lo - lim) | (q > hi + lim)))
    at_bound = (q <= lo) | (q >= hi)
    if opt.extrapolate == 0.0 and at_bound.any() and np.count_nonzero(~rej_b) * k > q.size + 1:
        wd = np.repeat((~rej_b).astype(np.float64), k)
        jac = np.vstack([-s * jet[1:], -jet[0][np.newaxis]])
        jw = jac * wd
        delta = solve(jw @ jac.T, -(jw @ (h.reshape(-1) - s * jet[0])))
        if delta is not None:
            dq = delta[:-1]
            outside = bool(np.any(((q <= lo) & (dq < -lim)) | ((q >= hi) & (dq > lim))))
    return outside


def completed_point_outside(
    model: EigenspaceModel, f: np.ndarray, loc0: Location, refine: bool
) -> bool:
    """Test (i) on the completed point: eq. (15)'s box verdict.

    When d <= threshold, ``loc0.in_range`` already says it; otherwise whether
    the refinement of f from its nearest sample hits the box clamp.
    """
    box_out = loc0.distance <= model.threshold and not loc0.in_range
    if refine and not box_out and loc0.distance > model.threshold:
        res = refine_on_manifold(
            model.manifold,
            f,
            loc0.q_nearest,
            step=model.learning_step,
            box_tolerance=model.box_tolerance,
        )
        box_out = bool(res.outside)
    return box_out


def information_share(
    model: EigenspaceModel, c: BlockCache, fit: BlockFit, rej_b: np.ndarray, unusable: np.ndarray
) -> float:
    """Test (iii): the trusted blocks' share of the pose information, in [0, 1].

    Fisher information of the block shares per learning step, trusted blocks
    over usable ones (low when the features were rejected and only background fits).
    """
    q, jet = fit.q, fit.jet
    jq = jet[1:].reshape(q.size, c.nblocks, c.k) * model.learning_step[:, np.newaxis, np.newaxis]
    info_b = np.einsum("abk,abk->b", jq, jq)
    # over the blocks the sensor left usable: clipped blocks (``prior``) are rejected
    # before the fit, not by it, and say nothing about a partial fit
    info_all = float(info_b[~unusable].sum())
    return float(info_b[~rej_b].sum()) / info_all if info_all > 0.0 else 0.0


def group_distance(
    c: BlockCache,
    h: np.ndarray,
    s: float,
    rej_b: np.ndarray,
    q_ans: np.ndarray,
    opt: RobustOptions,
) -> tuple[float, float]:
    """Test (ii): d over the trusted blocks at the answer, per group; and block by block.

    The block splines sum to the manifold spline (interpolation is linear), so
    for the completed point with its rejected blocks predicted at q, eq. (15) is
    ||sum_trusted (h_b / s - P_b(q))||.  It is measured per group of
    neighbouring blocks (``distance_group``): residuals that cancel across the
    window (a partial fit) count, interpolation error that cancels between
    neighbours does not.

    Returns
    -------
    (d_grouped, d_blocks) : tuple of float
    """
    nblocks, k = c.nblocks, c.k
    p_ans = c.man.jet(q_ans)[0].reshape(nblocks, k)
    res_b = np.where(rej_b[:, np.newaxis], 0.0, h / s - p_ans)
    group, ngroups = groups(c, opt.distance_group)
    sums = np.zeros((ngroups, k))
    np.add.at(sums, group, res_b)
    # scaled to the whole window: the residual per trusted group times sqrt(groups), so
    # that dropping blocks does not by itself make a view look closer (a partial fit
    # keeps few); an unoccluded view is unchanged
    kept = np.bincount(group, weights=(~rej_b).astype(np.float64), minlength=ngroups)
    kept_frac = float(kept.sum()) / nblocks
    d_in = math.sqrt(float(np.einsum("gk,gk->", sums, sums)) / max(kept_frac, 1e-3))
    d_blk = math.sqrt(float(np.einsum("bk,bk->", res_b, res_b)))
    return d_in, d_blk


def residual_ratio(
    model: EigenspaceModel,
    c: BlockCache,
    x: np.ndarray,
    s: float,
    f: np.ndarray,
    rejected_blocks: np.ndarray,
) -> float:
    """Test (iv): median over the kept blocks of the rms standardised reconstruction residual.

    ``x`` (N,) the prefiltered, peak-scaled image, ``s`` its fitted brightness (x / s
    has unit energy like eq. 3's), ``f`` (K,) the completed point.  The residual of
    each pixel is divided by the learning images' rms residual there
    (:data:`eigenspace.robust.common.pixel_scale`); NaN when every block is rejected.
    """
    keep = ~rejected_blocks
    if not keep.any():
        return math.nan
    inv = pixel_scale(model).inv
    recon = model.mean + f @ model.eigenvectors_flat  # c + E^T f, (N,)
    r = (x / s - recon) * inv
    per_block = np.bincount(c.idx, weights=r * r, minlength=c.nblocks) / c.counts
    return math.sqrt(median_exact(per_block[keep]))


def robust_verdict(
    model: EigenspaceModel,
    image: np.ndarray,
    robust_in_range: bool,
    loc: Location,
    rejected_blocks: np.ndarray,
) -> tuple[bool, Location]:
    """The block method's in-range verdict and the location it reports.

    ``robust_in_range``: the trust tests and the completed point's tests passed.
    For a model calibrated on held-out renders (with ``residual_range``, the
    ordinary locate's residual test), the ordinary locate of ``image`` (H, W)
    decides when it accepts the image
    (then its location is reported if the robust tests failed), when no block
    was rejected (``rejected_blocks`` (B,) all False), or when it flagged the
    image only for where its estimate lies (d within the threshold and the
    feature residual within its range, so nothing looks occluded, but the box,
    edge or face test failed); otherwise the robust tests do.

    Measured on the socket's seed-1 renders of ``eigenservo bench robustness``:
    the information test (iii) flagged 4 of 200 clean in-range renders whose
    rejected blocks held the features, which the ordinary locate accepts; views just outside the box of which nothing was rejected passed
    the grouped distance (ii), whose threshold is calibrated on the robust
    locate's wider in-range d, and failed the ordinary edge test; views 1.2-2
    half ranges outside of which the block fit rejected the strip that entered
    the window (as if occluded) passed every robust test, while the ordinary
    locate explained them whole and flagged them by the face or box test.
    """
    if model.residual_range is None:
        # without its residual test the ordinary locate accepts a view without the
        # object's detail, which test (iv) flags: the robust tests alone decide
        return robust_in_range, loc
    plain = model.locate(image)
    if plain.in_range:
        return True, loc if robust_in_range else plain
    if not rejected_blocks.any():
        return False, loc
    rr, fr = model.residual_range, plain.feature_residual
    if plain.distance <= model.threshold and fr is not None and rr[0] <= fr <= rr[1]:
        # the ordinary locate explains the whole image as well as an in-range view and
        # flagged only where its estimate lies (the box, edge or face test): there is no
        # occluder to tolerate, and its verdict stands
        return False, loc
    return robust_in_range, loc
