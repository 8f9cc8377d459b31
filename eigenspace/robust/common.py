"""What the pixel and block methods share: residual scales, small numerics, a per-model cache."""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, TypeVar

import numpy as np

if TYPE_CHECKING:
    from ..model import EigenspaceModel

MAD_TO_SIGMA = 1.4826  # sigma of a Gaussian = 1.4826 x median absolute deviation

T = TypeVar("T")


class PerModelCache(Generic[T]):
    """Data derived from a model once and reused by every robust locate on it.

    Models are immutable, so what is derived from one never goes stale; the
    entry lives as long as the model (a weak reference).  Two threads may
    build an entry at once (the builders are pure): the first stored wins.
    """

    def __init__(self, build: Callable[[EigenspaceModel], T]) -> None:
        self._build = build
        self._entries: weakref.WeakKeyDictionary[EigenspaceModel, T] = weakref.WeakKeyDictionary()
        self._lock = threading.Lock()

    def __call__(self, model: EigenspaceModel) -> T:
        with self._lock:
            hit = self._entries.get(model)
        if hit is not None:
            return hit
        value = self._build(model)
        with self._lock:
            return self._entries.setdefault(model, value)


@dataclass(frozen=True, eq=False)
class PixelScale:
    """1 / expected residual per pixel and the unit of the residual scale.

    Attributes
    ----------
    inv : ndarray of shape (N,)
        1 / the learning images' rms reconstruction residual per pixel
        (unit-energy units; see :func:`pixel_scale`).
    unit : float
        Makes ``sigma / (a_0 unit)`` equal 1 for residuals like the learning images'.
    """

    inv: np.ndarray
    unit: float


def expected_sigma(model: EigenspaceModel) -> float:
    """Rms per pixel of the learning images' PCA residual, unit-energy units.

    (trace(P^T P) - sum of the K eigenvalues) / (M N): the part of the
    normalised learning images the K eigenvectors do not represent (eq. 9-10).
    """
    m = model.grid_points.shape[0]
    resid = max(model.total_variance - float(np.sum(model.eigenvalues)), 0.0)
    return max(math.sqrt(resid / (m * model.mean.size)), 1e-12)


def _build_pixel_scale(model: EigenspaceModel) -> PixelScale:
    rr = model.residual_rms
    if rr is None:
        s = np.full(model.mean.size, expected_sigma(model))
    else:
        med = float(np.median(rr))
        s = np.maximum(rr, 0.2 * med if med > 0 else expected_sigma(model))
    inv = 1.0 / s
    inv.setflags(write=False)
    return PixelScale(inv, 1.0)


#: From ``model.residual_rms`` (floored at 0.2 x its median, so that pixels the
#: learning images never varied in do not dominate); uniform :func:`expected_sigma`
#: for models without it.
pixel_scale: PerModelCache[PixelScale] = PerModelCache(_build_pixel_scale)


def peak_scaled(x: np.ndarray) -> np.ndarray:
    """x / max|x| (the methods are brightness-invariant; keeps squares finite)."""
    peak = float(np.max(np.abs(x)))
    return x / peak if peak > 0 else x


def median_exact(a: np.ndarray) -> float:
    """np.median of a 1-D array without its overhead (partition around the middle)."""
    n = a.size
    m = n // 2
    if n % 2:
        return float(np.partition(a, m)[m])
    part = np.partition(a, (m - 1, m))
    return 0.5 * (float(part[m - 1]) + float(part[m]))


def solve(gram: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """``np.linalg.solve``, or None for a singular system."""
    try:
        return np.linalg.solve(gram, rhs)
    except np.linalg.LinAlgError:
        return None
