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

Modules: :mod:`~eigenspace.robust.options` (options and result),
:mod:`~eigenspace.robust.pixels` and :mod:`~eigenspace.robust.blocks` (the two
methods), :mod:`~eigenspace.robust.trust` (the block method's four trust
tests), :mod:`~eigenspace.robust.locate` (the entry point) and
:mod:`~eigenspace.robust.calibration` (thresholds from held-out images).  The
timing benchmark is ``python -m eigenspace.bench --case robust``.

:func:`locate_robust` returns the :class:`~eigenspace.Location` of that point
together with the rejection mask and a ``trusted`` flag (False when more than
``max_rejected`` of the window was rejected; then ``in_range`` is False too).

:func:`calibrate_threshold_from_images` sets the out-of-range threshold on d
from held-out in-range images instead of the grid-spacing heuristic;
:func:`calibrate_min_residual_from_images` the residual cut from the same
kind of images (``EigenspaceModel.robust_min_residual``).
"""

from __future__ import annotations

from .calibration import (
    ResidualCalibration,
    ResidualRangeCalibration,
    ThresholdCalibration,
    calibrate_edge_threshold_from_images,
    calibrate_min_residual_from_images,
    calibrate_residual_range_from_images,
    calibrate_threshold_from_images,
)
from .common import expected_sigma
from .faces import FaceCalibration, calibrate_face_threshold_from_images, face_displacements
from .locate import locate_robust
from .options import UNCALIBRATED_MIN_RESIDUAL, RobustLocation, RobustOptions
from .pixels import PixelProjection, robust_project

__all__ = [
    "UNCALIBRATED_MIN_RESIDUAL",
    "FaceCalibration",
    "PixelProjection",
    "ResidualCalibration",
    "ResidualRangeCalibration",
    "RobustLocation",
    "RobustOptions",
    "ThresholdCalibration",
    "calibrate_edge_threshold_from_images",
    "calibrate_face_threshold_from_images",
    "calibrate_min_residual_from_images",
    "calibrate_residual_range_from_images",
    "calibrate_threshold_from_images",
    "expected_sigma",
    "face_displacements",
    "locate_robust",
    "robust_project",
]
