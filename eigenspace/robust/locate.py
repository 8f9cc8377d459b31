"""The robust locate: the method chosen, the numerical guard, one BLAS thread."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import EigenspaceError, ImageError
from ..threads import one_blas_thread
from .blocks import locate_blocks
from .options import RobustLocation, RobustOptions
from .pixels import locate_pixels

if TYPE_CHECKING:
    from ..model import EigenspaceModel

__all__ = ["locate_robust"]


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
    with one_blas_thread():
        return _checked(model, image, opt, refine, search)


def _checked(
    model: EigenspaceModel, image: Any, opt: RobustOptions, refine: bool, search: str
) -> RobustLocation:
    # extreme inputs (a 1e300 pixel among ones) may under/overflow inside the fit; the
    # result is checked below instead
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        res = _dispatch(model, image, opt, refine, search)
    if not (np.all(np.isfinite(res.q)) and math.isfinite(res.distance)):
        raise ImageError(
            "robust projection failed numerically: the image's dynamic range is too large "
            "(values spanning more than ~1e150)"
        )
    return res


def _dispatch(
    model: EigenspaceModel, image: Any, opt: RobustOptions, refine: bool, search: str
) -> RobustLocation:
    method = opt.method
    if method == "auto":
        method = "blocks" if model.block_points is not None else "pixels"
    if method == "blocks":
        if model.block_points is None:
            raise EigenspaceError(
                "method='blocks' needs a model fitted with block projections (fit(..., blocks=8))"
            )
        return locate_blocks(model, image, opt, refine, search)
    return locate_pixels(model, image, opt, refine, search)
