"""The pieces of :mod:`eigenspace.registration`: its constants, the Gaussian blur's
kernel, the local sums of the coarse search, and one level of the alignment.

Kept apart so that the registrar itself reads as the method: a coarse normalised
cross-correlation, then inverse-compositional Gauss-Newton over the affine warp.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import linalg

from .errors import EigenspaceError

__all__ = [
    "COARSE_FRACTION", "COARSE_SIGMA", "COARSE_WINDOW", "MAX_SCALE", "MIN_INSIDE", "TRUNCATE",
    "Level", "RegistrationError", "border_margin", "box_sums", "kernel_dft", "outer_shape_of",
    "peak_offset", "reference_array", "stride_for",
]  # fmt: skip

#: Extent of the Gaussian kernel in sigmas (scipy.ndimage.gaussian_filter's default).
TRUNCATE = 4.0
#: Least blur [px] of the coarse search and the first iterations (module docstring) ...
COARSE_SIGMA = 4.0
#: ... or the window's side over this, if that is less.
COARSE_WINDOW = 64.0
#: The coarse template is this central fraction of the reference per axis: a 5 deg turn
#: moves its corners by ~12 px instead of ~16, and it stays clear of the blurred border.
COARSE_FRACTION = 0.75
#: Fewer template pixels than this fraction inside the image: the object is lost.
MIN_INSIDE = 0.25
#: A warp whose scale sqrt|det L| leaves [1 / MAX_SCALE, MAX_SCALE] has diverged.
MAX_SCALE = 2.0


class RegistrationError(EigenspaceError):
    """An image cannot be registered: no contrast, or the alignment diverged or left the image."""


def kernel_dft(sigma: float, n: int, radius: int, *, real: bool) -> np.ndarray:
    """DFT (length n) of gaussian_filter's 1-D kernel wrapped around 0; real, as the kernel is even."""
    x = np.arange(-radius, radius + 1)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    c = np.zeros(n)
    np.add.at(c, x % n, k)
    return np.real(np.fft.rfft(c) if real else np.fft.fft(c))


def box_sums(a: np.ndarray, th: int, tw: int) -> np.ndarray:
    """Sums of ``a`` over every th x tw window that fits, by running sums.

    Along the rows first: numpy's cumsum is faster along the last axis, and the
    second pass then runs over the narrower result.
    """
    ny, nx = a.shape[0] - th + 1, a.shape[1] - tw + 1
    c = np.cumsum(a, axis=1)
    rows = np.empty((a.shape[0], nx))
    rows[:, 0] = c[:, tw - 1]
    rows[:, 1:] = c[:, tw:] - c[:, : nx - 1]
    c2 = np.cumsum(rows, axis=0)
    out = np.empty((ny, nx))
    out[0] = c2[th - 1]
    out[1:] = c2[th:] - c2[: ny - 1]
    return out


def peak_offset(below: float, at: float, above: float) -> float:
    """Sub-sample position of a maximum, from a parabola through three samples."""
    curv = below - 2.0 * at + above
    if not curv < 0.0:
        return 0.0
    return min(0.5, max(-0.5, 0.5 * (below - above) / curv))


def stride_for(sigma: float) -> int:
    """The sparsest grid (up to 4) for the early iterations under a blur of sigma: at a
    stride <= 2 sigma the sums over the grid follow those over every pixel closely enough
    to converge alike (the last grid sets the result)."""
    return 4 if sigma >= 2.0 else 2 if sigma >= 1.0 else 1


def border_margin(sigma: float, shape: tuple[int, int]) -> int:
    """Border [px] of the reference left out at blur sigma: the reflected pixels' weight
    is 0.13 % at 3 sigma; at least half the window remains however large sigma is."""
    return min(math.ceil(3.0 * sigma), min(shape) // 4)


class Level:
    """One pixel grid of the fine step and what it needs, precomputed from the reference."""

    __slots__ = (
        "descent",
        "hess",
        "inv",
        "jac",
        "margin",
        "origin",
        "rect",
        "second",
        "shape",
        "sigma",
        "stride",
        "t",
        "t_mean",
        "xs",
        "ys",
    )

    def __init__(
        self,
        sigma: float,
        stride: int,
        blurred: dict[str, np.ndarray],
        centre: tuple[float, float],
        half: float,
    ) -> None:
        h, w = blurred["t"].shape
        margin = border_margin(sigma, (h, w))
        iy = np.arange(margin, h - margin, stride)
        ix = np.arange(margin, w - margin, stride)
        self.sigma = sigma
        self.stride = stride
        self.margin = margin
        self.shape = (iy.size, ix.size)
        self.origin = (float(ix[0]), float(iy[0]))
        gy, gx = (g.ravel() for g in np.meshgrid(iy, ix, indexing="ij"))
        self.xs, self.ys = gx.astype(np.float64), gy.astype(np.float64)
        self.t = blurred["t"][gy, gx]
        self.t_mean = float(self.t.mean())
        ex, ey = blurred["x"][gy, gx], blurred["y"][gy, gx]
        # Centred coordinates in half-widths: the six columns then have comparable norms.
        u = (self.xs - centre[0]) / half
        v = (self.ys - centre[1]) / half
        # The gain's column is the centred template, orthogonal to the offset's ones: a
        # better conditioned Hessian than with the template itself.
        tc = self.t - self.t_mean
        self.jac = np.ascontiguousarray(
            np.stack([ex * u, ex * v, ex, ey * u, ey * v, ey, tc, np.ones_like(tc)], axis=1)
        )
        self.hess = self.jac.T @ self.jac
        try:
            self.inv = linalg.cho_solve(linalg.cho_factor(self.hess), np.eye(8))
        except linalg.LinAlgError:
            raise EigenspaceError(
                "reference window has too little texture to register on (singular Hessian)"
            ) from None
        #: H^-1 J^T: the Gauss-Newton step of a residual in one product
        self.descent = np.ascontiguousarray(self.inv @ self.jac.T)
        self.second = np.stack(
            [blurred["xx"][gy, gx], 2.0 * blurred["xy"][gy, gx], blurred["yy"][gy, gx]]
        )
        x0, y0, x1, y1 = float(ix[0]), float(iy[0]), float(ix[-1]), float(iy[-1])
        self.rect = np.array([[x0, y0, 1.0], [x1, y0, 1.0], [x0, y1, 1.0], [x1, y1, 1.0]])


def reference_array(reference: object) -> np.ndarray:
    try:
        ref = np.asarray(reference, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise EigenspaceError(f"reference must be a numeric (h, w) array: {exc}") from None
    if ref.ndim != 2 or min(ref.shape) < 8:
        raise EigenspaceError(
            f"reference must be a 2-D array of at least 8 x 8, got shape {ref.shape}"
        )
    if not np.all(np.isfinite(ref)):
        raise EigenspaceError("reference contains NaN or inf")
    if ref.max() == ref.min():
        raise EigenspaceError("reference window is constant: there is nothing to register on")
    return ref


def outer_shape_of(outer_shape: Sequence[int], window: tuple[int, int]) -> tuple[int, int]:
    try:
        big_h, big_w = (int(v) for v in outer_shape)
    except (TypeError, ValueError):
        raise EigenspaceError(f"outer_shape must be (H, W), got {outer_shape!r}") from None
    h, w = window
    if big_h < h or big_w < w:
        raise EigenspaceError(
            f"reference ({h} x {w}) is larger than outer_shape ({big_h} x {big_w})"
        )
    return big_h, big_w
