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
    "ResidualCalibration", "ThresholdCalibration", "calibrate_min_residual_from_images",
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
    if not (math.isfinite(margin) and margin >= 1.0):
        raise EigenspaceError(f"margin must be a finite number >= 1, got {margin!r}")
    stack = as_image_stack(images, model.image_shape)
    if stack.shape[0] < 10:
        raise EigenspaceError(
            f"need at least 10 held-out images to calibrate a residual cut, got {stack.shape[0]}"
        )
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
