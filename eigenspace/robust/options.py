"""Options and result of the robust projection (:func:`eigenspace.locate_robust`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import EigenspaceError
from ..location import Location

__all__ = ["UNCALIBRATED_MIN_RESIDUAL", "RobustLocation", "RobustOptions"]

#: The residual cut of a model without a held-out calibration
#: (``EigenspaceModel.robust_min_residual`` is None): a value set by hand on the
#: rig's scenes.  Models learned with held-out renders carry a cut calibrated on
#: them instead (:func:`eigenspace.calibrate_min_residual_from_images`).
UNCALIBRATED_MIN_RESIDUAL = 0.175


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
    min_residual : float or None
        "blocks": smallest trusted residual ratio (``RobustLocation.residual``):
        the median over the trusted blocks of the rms per pixel of the completed
        image's reconstruction residual, divided by the learning images' own
        (``model.residual_rms``; eq. 10 truncated).  An image of the object
        keeps about the learning images' residual (the detail K eigenimages
        do not represent: ratios of 0.2-1.1 on the rig's scenes, lowest on
        the socket's faint face); a view without the object's detail (an
        empty table: 0.11-0.15 on the socket scene) is reconstructed too well.
        "pixels": the same bound on ``sigma_ratio``.  0 disables the test.
        None (the default): the model's own cut, calibrated on held-out
        in-range renders (``EigenspaceModel.robust_min_residual``), or
        :data:`UNCALIBRATED_MIN_RESIDUAL` for a model without one.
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
    min_residual: float | None = None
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
                self.min_residual is None
                or (math.isfinite(self.min_residual) and 0.0 <= self.min_residual < 1.0),
                "None or in [0, 1)",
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


def residual_cut(options: RobustOptions, model_cut: float | None) -> float:
    """The residual cut ``options`` apply to a model whose calibrated cut is ``model_cut``."""
    if options.min_residual is not None:
        return options.min_residual
    return UNCALIBRATED_MIN_RESIDUAL if model_cut is None else model_cut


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
        Act on the estimate only if True.  "pixels": ``trusted and
        location.in_range``.  "blocks": the same, except that (models with a
        ``residual_range``) an image the ordinary locate accepts is in range (``location`` is then the ordinary
        one if the robust tests failed) and one of which no block was rejected
        is judged by the ordinary locate alone
        (:func:`eigenspace.robust.trust.robust_verdict`).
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
    method: Literal["blocks", "pixels"] = "pixels"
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
