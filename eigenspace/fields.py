"""Checks of a model's optional fields (the robust and residual tests' arrays and cuts)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import EigenspaceError
from .location import readonly

__all__ = ["checked_block_points", "checked_min_residual", "checked_residual_rms"]


def checked_residual_rms(value: Any, n: int) -> np.ndarray | None:
    """The learning images' rms residual per pixel, (n,) read-only, or None."""
    if value is None:
        return None
    out = readonly(np.asarray(value, dtype=np.float64).reshape(-1))
    if out.shape != (n,):
        raise EigenspaceError(f"residual_rms must have {n} entries, got {out.size}")
    return out


def checked_min_residual(value: Any) -> float | None:
    """The robust projection's residual cut, in [0, 1), or None."""
    if value is None:
        return None
    out = float(value)
    if not 0.0 <= out < 1.0:
        raise EigenspaceError(f"robust_min_residual must be in [0, 1), got {out}")
    return out


def checked_block_points(
    value: Any, m: int, k: int, image_shape: tuple[int, int]
) -> np.ndarray | None:
    """Block projections (M, b*b, K) float32 read-only, or None."""
    if value is None:
        return None
    bp = readonly(np.asarray(value, dtype=np.float32))
    nb = math.isqrt(bp.shape[1]) if bp.ndim == 3 else 0
    if bp.ndim != 3 or bp.shape[0] != m or bp.shape[2] != k or nb * nb != bp.shape[1] or nb > min(image_shape):
        raise EigenspaceError(
            f"block_points must have shape (M, b*b, K) = ({m}, b*b, {k}), got {bp.shape}"
        )
    return bp
