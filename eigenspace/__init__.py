"""eigenspace: the learning and positioning mathematics of Nayar, Murase & Nene.

Pure numpy/scipy.  Normalise images to unit energy (eq. 3), compress them by
PCA (eq. 4-10), interpolate the grid projections by a tensor-product B-spline
manifold (eq. 11-12), and locate new images on it (eq. 14-15) with a KD-tree
over the dense manifold plus continuous refinement on the spline.

>>> model = fit(images, [xs, ys], dims=15)      # doctest: +SKIP
>>> res = model.locate(image)                    # doctest: +SKIP
>>> res.q, res.distance, res.in_range            # doctest: +SKIP
"""

from .errors import AxesError, EigenspaceError, ImageError, ModelFileError
from .io import FORMAT_VERSION
from .learning import calibrate_threshold, fit, from_basis
from .location import Location
from .model import EigenspaceModel, default_density, load, save
from .normalize import Prefilter
from .robust import (
    ResidualCalibration,
    RobustLocation,
    RobustOptions,
    ThresholdCalibration,
    calibrate_min_residual_from_images,
    calibrate_threshold_from_images,
    locate_robust,
)

__all__ = [
    "FORMAT_VERSION",
    "AxesError",
    "EigenspaceError",
    "EigenspaceModel",
    "ImageError",
    "Location",
    "ModelFileError",
    "Prefilter",
    "ResidualCalibration",
    "RobustLocation",
    "RobustOptions",
    "ThresholdCalibration",
    "calibrate_min_residual_from_images",
    "calibrate_threshold",
    "calibrate_threshold_from_images",
    "default_density",
    "fit",
    "from_basis",
    "load",
    "locate_robust",
    "save",
]
