"""Eq. (3) and (14) for the locate path, and the distance from feature space.

:class:`Projector` holds what projecting an image needs (eigenvectors, mean,
prefilter) and does it with as few passes over memory as it can: the
eigenvectors and the mean are one stacked matrix, so one matrix-vector product
gives f and the image's product with the mean, from which the distance from
feature space (the ordinary locate's residual test) follows at the cost of one
row; the float32 path filters the image into a blocked pixel order and projects
it there (``Prefilter.apply_blocked``).  It is immutable but for idempotent
caches, hence thread-safe.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from .errors import EigenspaceError, ImageError
from .location import readonly
from .normalize import Prefilter, as_image_stack, normalize, to_blocked

__all__ = ["Precision", "Projector", "checked_point", "edge_threshold_of", "residual_range_of"]

Precision = Literal["float64", "float32"]


def checked_point(f: Any, dims: int) -> np.ndarray:
    """An eigenspace point f as float64 (dims,), or EigenspaceError naming what is wrong."""
    f = np.asarray(f, dtype=np.float64)
    if f.shape != (dims,):
        raise EigenspaceError(f"eigenspace point must have shape ({dims},), got {f.shape}")
    if not np.all(np.isfinite(f)):
        raise EigenspaceError("eigenspace point contains NaN or inf")
    with np.errstate(over="ignore"):
        big = not math.isfinite(float(f @ f))
    if big:
        raise EigenspaceError(
            "eigenspace point is too large (its norm overflows); a projected image has norm <= 2"
        )
    return f


class Projector:
    """Projection of images into an eigenspace (eq. 3 and 14), with i_hat . c.

    Parameters
    ----------
    eigenvectors : ndarray of shape (K, N)
    mean : ndarray of shape (N,)
        c (eq. 4), unit-energy units.
    mean_proj : ndarray of shape (K,)
        E c.
    image_shape : (H, W)
    prefilter : Prefilter or None
    residual_rms : ndarray of shape (N,) or None
        The learning images' rms reconstruction residual per pixel (the unit of
        :meth:`feature_residual`; None: absolute).
    """

    def __init__(
        self,
        eigenvectors: np.ndarray,
        mean: np.ndarray,
        mean_proj: np.ndarray,
        image_shape: tuple[int, int],
        prefilter: Prefilter | None,
        residual_rms: np.ndarray | None,
    ) -> None:
        self.eigenvectors = eigenvectors
        self.mean = mean
        self.mean_proj = mean_proj
        self.image_shape = image_shape
        self.prefilter = prefilter
        self.dims = int(eigenvectors.shape[0])
        m64 = mean.astype(np.float64)
        self._mean_sq = float(m64 @ m64)
        self._residual_scale = (
            1.0 if residual_rms is None else float(np.sqrt(residual_rms @ residual_rms)) or 1.0
        )

    def project(self, image: Any, precision: Precision) -> tuple[np.ndarray, float]:
        """f (eq. 14) and i_hat . c, the unit image's product with the mean."""
        fc = self._project_fast(image, precision)
        if fc is not None:
            return fc
        # General path: validation with specific errors, prefilter, flattened input.
        xn = normalize(as_image_stack(image, self.image_shape, single=True), self.prefilter)[0]
        g = self._stacked("float64") @ xn
        return g[: self.dims] - self.mean_proj, float(g[self.dims])

    def _stacked(self, precision: Precision, blocked: bool = False) -> np.ndarray:
        """[E; c]: the eigenvectors and the mean as rows, shape (K + 1, N) (cached).

        One matrix-vector product then gives eq. (14)'s E i_hat and i_hat . c, which
        the distance from feature space needs (:meth:`feature_residual`), at the
        cost of one row more.  ``"float32"``: the rows in float32; ``blocked``: in
        the pixel order of ``Prefilter.apply_blocked`` (the float32 locate projects
        the prefiltered image in the order its filter leaves it).
        """
        key = f"_stacked_{precision}_{int(blocked)}"
        cached = self.__dict__.get(key)
        if cached is None:
            dt = np.float32 if precision == "float32" else np.float64
            rows = np.vstack([self.eigenvectors, self.mean[np.newaxis]]).astype(dt)
            if blocked:
                rows = to_blocked(rows.reshape(self.dims + 1, *self.image_shape), dt).reshape(
                    self.dims + 1, -1
                )
            cached = readonly(rows)
            self.__dict__[key] = cached  # idempotent: a race computes it twice
        return cached

    def _float32_mean_projection(self) -> np.ndarray:
        """E c computed from the float32 eigenvectors (cached), for the float32 locate."""
        cached = self.__dict__.get("_mean_proj32")
        if cached is None:
            e32 = self.eigenvectors.astype(np.float32).astype(np.float64)
            cached = readonly(e32 @ self.mean.astype(np.float64))
            self.__dict__["_mean_proj32"] = cached
        return cached

    def _project_fast(self, image: Any, precision: Precision) -> tuple[np.ndarray, float] | None:
        """eq. (3) and (14) for one well-formed (H, W) image, or None for the general path.

        No validation copies: one prefilter pass (if any), one dot product for the
        energy and one matrix-vector product (which also gives i_hat . c).  Anything
        unusual (wrong shape or dtype, zero, huge, tiny or non-finite energy)
        returns None so that the general path raises its specific error.
        """
        x = np.asarray(image)
        if x.shape != self.image_shape or x.dtype.kind not in "uif":
            return None
        f32 = precision == "float32"
        pf = self.prefilter
        flat: np.ndarray
        if pf is None:
            flat = x.reshape(-1).astype(np.float32 if f32 else np.float64, copy=False)
        elif f32:
            flat = pf.apply_blocked(x).reshape(-1)
        else:
            flat = pf.apply_one(x, np.float64).reshape(-1)
        if x.dtype == np.uint8 and (pf is None or pf.kind == "gaussian"):
            # a camera image: its energy is finite and zero only if the image is
            # (the absolute test below), so no floating-point state to guard
            energy = float(np.dot(flat, flat))
        else:
            energy = self._guarded_energy(x, flat)
        lo, hi = (1e-30, 1e30) if f32 else (1e-280, 1e280)
        if not lo < energy < hi:  # also False for NaN
            return None
        inv = 1.0 / math.sqrt(energy)
        if f32:
            g = self._stacked(precision, blocked=pf is not None) @ flat
            f = np.multiply(g[: self.dims], inv, dtype=np.float64)
            f -= self._float32_mean_projection()
            return f, float(g[self.dims]) * inv
        g = self._stacked(precision) @ flat
        return g[: self.dims] * inv - self.mean_proj, float(g[-1]) * inv

    def reconstruct(self, image_or_point: Any) -> np.ndarray:
        """c + E^T f of a point (K,) or an image (H, W) / (N,); see ``EigenspaceModel.reconstruct``."""
        arr = np.asarray(image_or_point)
        scale = 1.0
        if arr.ndim == 1 and arr.shape[0] == self.dims and self.dims != self.mean.size:
            f = arr.astype(np.float64)
            if not np.all(np.isfinite(f)):
                raise ImageError("eigenspace point contains NaN or inf")
        else:
            stack = as_image_stack(arr, self.image_shape, single=True)
            filt = self.prefilter.apply(stack) if self.prefilter is not None else stack
            peak = float(np.max(np.abs(filt)))
            scale = peak * float(np.linalg.norm(filt / peak)) if peak > 0 else 0.0
            f = self.project(stack[0], "float64")[0]
        recon = self.mean + self.eigenvectors.T @ f
        with np.errstate(over="ignore"):
            out = (scale * recon).reshape(self.image_shape)
        if not np.all(np.isfinite(out)):
            raise ImageError(
                "the reconstruction on this image's brightness scale overflows float64 "
                "(pixel values near 1e308); rescale the image"
            )
        return out

    def feature_residual(self, f: np.ndarray, mean_product: float) -> float:
        """The distance from feature space of a unit image, relative to the learning images'.

        ||i_hat - c - E^T f||, the part of the (normalised) image the K eigenvectors
        do not represent (eq. 10 truncated), from ||i_hat - c||^2 - ||f||^2 with
        ||i_hat|| = 1, divided by the learning images' rms of the same
        (sqrt(sum residual_rms^2); 1 for models without ``residual_rms``).  An image
        of the object leaves about its learning images' residual (~1); a view
        without its detail (an empty table, a uniform window) is reconstructed
        too well (well below 1), another object or a partial view too badly.

        Parameters
        ----------
        f : ndarray of shape (K,)
            The projection (eq. 14).
        mean_product : float
            i_hat . c.

        Returns
        -------
        float
        """
        r2 = 1.0 - 2.0 * mean_product + self._mean_sq - float(f @ f)
        return math.sqrt(max(r2, 0.0)) / self._residual_scale

    def _guarded_energy(self, x: np.ndarray, flat: np.ndarray) -> float:
        """||flat||^2 without floating-point warnings; NaN when it is zero relative to ``x``.

        Zero energy relative to the input (e.g. a constant image under a
        high-pass) is left to the general path's ImageError.  (A blurred unsigned
        image has zero energy only if it is all zero: the caller's absolute test
        catches that.)
        """
        pf = self.prefilter
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            energy = float(np.dot(flat, flat))
            if pf is not None and not (pf.kind == "gaussian" and x.dtype.kind == "u"):
                peak = float(np.max(np.abs(x)))
                if not energy > 1e-20 * flat.size * peak * peak:
                    return math.nan
        return energy

    def project_many(self, images: Any) -> tuple[np.ndarray, np.ndarray]:
        """f (M, K) of a stack and each unit image's product with the mean (M,)."""
        x = normalize(as_image_stack(images, self.image_shape), self.prefilter)
        g = x @ self._stacked("float64").T
        return g[:, : self.dims] - self.mean_proj, g[:, self.dims]


def residual_range_of(value: Sequence[float] | None) -> tuple[float, float] | None:
    """Validate a residual range: None, or (lower, upper) with 0 <= lower <= upper < inf."""
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise EigenspaceError(
            f"residual_range must be None or (lower, upper), got {value!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
        raise EigenspaceError(
            f"residual_range must satisfy 0 <= lower <= upper < inf, got {value!r}"
        )
    return (lo, hi)


def edge_threshold_of(value: Any) -> float | None:
    """Validate an edge threshold: None, or a finite number > 0."""
    if value is None:
        return None
    out = float(value)
    if not (math.isfinite(out) and out > 0.0):
        raise EigenspaceError(f"edge_threshold must be None or a finite number > 0, got {value!r}")
    return out
