"""Out-of-range thresholds from held-out images (instead of the grid-spacing heuristic)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import EigenspaceError
from ..normalize import as_image_stack
from .locate import locate_robust
from .options import RobustOptions

if TYPE_CHECKING:
    from ..model import EigenspaceModel

__all__ = [
    "ResidualCalibration", "ResidualRangeCalibration", "ThresholdCalibration",
    "calibrate_edge_threshold_from_images", "calibrate_min_residual_from_images", "calibrate_residual_range_from_images",
    "calibrate_threshold_from_images",
]  # fmt: skip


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


def _held_out_stack(model: Any, images: Any, margin: float, what: str) -> np.ndarray:
    """The held-out images as a stack, after checking the margin and that there are >= 10."""
    if not (math.isfinite(margin) and margin >= 1.0):
        raise EigenspaceError(f"margin must be a finite number >= 1, got {margin!r}")
    stack = as_image_stack(images, model.input_shape)
    if stack.shape[0] < 10:
        raise EigenspaceError(
            f"need at least 10 held-out images to calibrate {what}, got {stack.shape[0]}"
        )
    return stack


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
    stack = as_image_stack(images, model.input_shape)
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


def calibrate_edge_threshold_from_images(
    model: EigenspaceModel,
    images: Any,
    *,
    margin: float = 1.0,
    robust: bool = False,
    options: RobustOptions | None = None,
) -> ThresholdCalibration:
    """Set the edge test's threshold on d from held-out images known to be in range.

    A view just outside the learned box fits the box's edge, with a d a little
    above what in-range views give (a strip of the view is new) but often
    below ``threshold``, which is ``margin`` (1.5) times the largest held-out
    d.  In-range views near the edge give the same d as anywhere in the box
    (socket, 200 renders: largest d 0.0040 both within 0.5 learning steps of
    the boundary and over the box), so near the edge the threshold is the
    largest held-out d itself (``margin`` 1): an in-range view there exceeds
    it with probability about 1 / (M + 1), and only the estimates within
    ``eigenspace.model.EDGE_BAND_STEPS`` learning steps of the boundary are tested.  Use the result with
    ``model.replace(edge_threshold=cal.threshold)``.

    Parameters
    ----------
    model : EigenspaceModel
    images : array_like of shape (M, H, W)
        In-range images not used for learning, M >= 10.
    margin : float
        >= 1, factor on the largest held-out d.
    robust : bool
        Measure d after the robust projection (the threshold of
        :func:`locate_robust`'s edge test).
    options : RobustOptions, optional

    Returns
    -------
    ThresholdCalibration
    """
    return calibrate_threshold_from_images(
        model, images, quantile=1.0, margin=margin, robust=robust, options=options
    )


@dataclass(frozen=True)
class ResidualCalibration:
    """Result of :func:`calibrate_min_residual_from_images`.

    Attributes
    ----------
    min_residual : float
        The cut: the smallest held-out residual divided by ``margin``.
    residuals : ndarray of shape (M,)
        The held-out images' residual ratios (``RobustLocation.residual``;
        ``sigma_ratio`` for the pixel method), measured with the test off.
    margin : float
    """

    min_residual: float
    residuals: np.ndarray
    margin: float


def calibrate_min_residual_from_images(
    model: EigenspaceModel,
    images: Any,
    *,
    margin: float = 1.5,
    options: RobustOptions | None = None,
) -> ResidualCalibration:
    """Set the robust projection's residual cut from held-out images known to be in range.

    A view of the object leaves about the learning images' own reconstruction
    residual (ratio ~1); a view without its detail (an empty table) is
    reconstructed too well.  The cut is placed below what in-range views give,
    like the threshold on d above them: the smallest held-out residual divided
    by ``margin``.  Use the result with
    ``model.replace(robust_min_residual=cal.min_residual)``.

    Parameters
    ----------
    model : EigenspaceModel
    images : array_like of shape (M, H, W)
        In-range images not used for learning, M >= 10.
    margin : float
        >= 1, safety factor below the smallest held-out residual.
    options : RobustOptions, optional
        The robust projection's other options (its ``min_residual`` is ignored).

    Returns
    -------
    ResidualCalibration
    """
    stack = _held_out_stack(model, images, margin, "a residual cut")
    off = replace(options or RobustOptions(), min_residual=0.0)
    res = []
    for im in stack:
        r = locate_robust(model, im, options=off)
        res.append(r.residual if r.method == "blocks" else r.sigma_ratio)
    values = np.asarray(res, dtype=np.float64)
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        raise EigenspaceError("no held-out image kept a trusted block; cannot calibrate a cut")
    cut = min(float(finite.min()) / margin, 0.99)  # RobustOptions.min_residual is < 1
    return ResidualCalibration(cut, values, float(margin))


@dataclass(frozen=True, eq=False)
class ResidualRangeCalibration:
    """Result of :func:`calibrate_residual_range_from_images`.

    Attributes
    ----------
    lower, upper : float
        The accepted range of the ordinary locate's distance from feature space
        (``Location.feature_residual``): the smallest held-out value divided by
        ``margin``, the largest multiplied by it.
    residuals : ndarray of shape (M,)
        The held-out images' feature residuals.
    margin : float
    """

    lower: float
    upper: float
    residuals: np.ndarray
    margin: float

    @property
    def residual_range(self) -> tuple[float, float]:
        """``(lower, upper)``, for ``model.replace(residual_range=...)``."""
        return (self.lower, self.upper)


def calibrate_residual_range_from_images(
    model: EigenspaceModel, images: Any, *, margin: float = 1.5
) -> ResidualRangeCalibration:
    """Set the ordinary locate's residual test from held-out images known to be in range.

    The distance from feature space (:meth:`EigenspaceModel.feature_residual`)
    of a view of the object is about its learning images' own; a nearly uniform
    window (an empty table lifted to mid-grey by auto-exposure) is reconstructed
    too well, whatever its d of eq. (15), and a foreign or partial view too badly.
    The range is placed around what in-range views give, like the threshold on d
    above them: [smallest / ``margin``, largest x ``margin``].  Use the result
    with ``model.replace(residual_range=cal.residual_range)``.

    Parameters
    ----------
    model : EigenspaceModel
    images : array_like of shape (M, H, W)
        In-range images not used for learning, M >= 10.
    margin : float
        >= 1, safety factor on either side.

    Returns
    -------
    ResidualRangeCalibration
    """
    stack = _held_out_stack(model, images, margin, "a residual range")
    off = model.replace(residual_range=None)
    values = np.array([loc.feature_residual for loc in off.locate_many(stack)], dtype=np.float64)
    lo, hi = float(values.min()) / margin, float(values.max()) * margin
    if not (math.isfinite(hi) and hi > 0.0):
        raise EigenspaceError("held-out feature residuals are all zero; cannot calibrate a range")
    return ResidualRangeCalibration(lo, hi, values, float(margin))
