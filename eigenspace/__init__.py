"""eigenspace: the learning and positioning mathematics of Nayar, Murase & Nene.

Pure numpy/scipy.  Normalise images to unit energy (eq. 3), compress them by
PCA (eq. 4-10), interpolate the grid projections by a tensor-product B-spline
manifold (eq. 11-12) -- or scattered projections by a regularization network
(:mod:`eigenspace.scattered`) --, and locate new images on it (eq. 14-15)
with a KD-tree start plus continuous refinement.

>>> model = fit(images, [xs, ys], dims=15)      # doctest: +SKIP
>>> model = fit(images, poses=Q, dims=40)        # doctest: +SKIP
>>> res = model.locate(image)                    # doctest: +SKIP
>>> res.q, res.distance, res.in_range            # doctest: +SKIP
>>> res.covariance                               # doctest: +SKIP
"""

from .basis import from_basis
from .errors import AxesError, EigenspaceError, ImageError, ModelFileError
from .files import load, save
from .io import FORMAT_VERSION
from .learning import calibrate_threshold, default_density, fit
from .location import Location
from .model import EigenspaceModel
from .normalize import Prefilter
from .registered import Registration
from .robust import (
    FaceCalibration,
    ResidualCalibration,
    ResidualRangeCalibration,
    RobustLocation,
    RobustOptions,
    ThresholdCalibration,
    calibrate_edge_threshold_from_images,
    calibrate_face_threshold_from_images,
    calibrate_min_residual_from_images,
    calibrate_residual_range_from_images,
    calibrate_threshold_from_images,
    face_displacements,
    locate_robust,
)
from .scattered import PoseError, sobol_poses
from .scattered_locate import calibrate_box_tolerance_from_images

__all__ = [
    "FORMAT_VERSION",
    "AxesError",
    "EigenspaceError",
    "EigenspaceModel",
    "FaceCalibration",
    "ImageError",
    "Location",
    "ModelFileError",
    "PoseError",
    "Prefilter",
    "Registration",
    "ResidualCalibration",
    "ResidualRangeCalibration",
    "RobustLocation",
    "RobustOptions",
    "ThresholdCalibration",
    "calibrate_box_tolerance_from_images",
    "calibrate_edge_threshold_from_images",
    "calibrate_face_threshold_from_images",
    "calibrate_min_residual_from_images",
    "calibrate_residual_range_from_images",
    "calibrate_threshold",
    "calibrate_threshold_from_images",
    "default_density",
    "face_displacements",
    "fit",
    "from_basis",
    "load",
    "locate_robust",
    "save",
    "sobol_poses",
]
