"""eq. (3) for a large stack of camera images in float32: the scattered fit's normalisation.

:func:`normalize_uint8_stack` gives the rows of :func:`eigenspace.normalize.normalize`
(the Gaussian prefilter, mode "nearest", then unit energy) in float32 for
8-bit images, at about a quarter of its cost: each axis of the blur is one
matrix product over the whole chunk (blocks of 64 outputs from their 64 + 2r
inputs, a banded kernel matrix), where ``ndimage.correlate1d`` filters image
by image in float64 and the normalisation makes several float64 passes more.
The rows agree with the float64 path to float32 rounding (~4e-7 of the
largest value).  :func:`project_and_residual` then gives the learning
projections (eq. 11) and the per-pixel residual in one float32 pass over them.
"""

from __future__ import annotations

import functools

import numpy as np

from .errors import ImageError
from .normalize import Prefilter, gaussian_weights

__all__ = ["normalize_uint8_stack", "project_and_residual", "supported"]

#: Outputs per block of the banded products (64: ~0.9 ms of CPU per 256 x 256 image,
#: against 1.4 ms with 16; larger blocks gain nothing).
_BLOCK = 64


@functools.lru_cache(maxsize=8)
def _banded(sigma_px: float) -> np.ndarray:
    """(64 + 2r, 64) float32: column j holds the Gaussian kernel at rows j .. j + 2r."""
    w = gaussian_weights(sigma_px)
    r = (w.size - 1) // 2
    t = np.zeros((_BLOCK + 2 * r, _BLOCK), dtype=np.float32)
    for j in range(_BLOCK):
        t[j : j + 2 * r + 1, j] = w
    t.setflags(write=False)
    return t


def _blur_last_axis(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Correlate every row of x (R, W) with the kernel of ``t``, mode "nearest", float32."""
    rows, w = x.shape
    r = (t.shape[0] - _BLOCK) // 2
    nb = -(-w // _BLOCK)
    p = np.empty((rows, nb * _BLOCK + 2 * r), dtype=np.float32)
    p[:, r : r + w] = x
    p[:, :r] = x[:, :1]
    p[:, r + w :] = x[:, w - 1 : w]
    s0, s1 = p.strides
    win = np.ndarray((rows, nb, _BLOCK + 2 * r), np.float32, p, 0, (s0, _BLOCK * s1, s1))
    return (win.reshape(rows * nb, _BLOCK + 2 * r) @ t).reshape(rows, nb * _BLOCK)[:, :w]


def normalize_uint8_stack(images: np.ndarray, prefilter: Prefilter | None) -> np.ndarray:
    """Prefilter and normalise 8-bit images to unit energy, float32 rows (eq. 3).

    Parameters
    ----------
    images : ndarray of shape (B, H, W), uint8
    prefilter : Prefilter or None
        A Gaussian one (or none); see :func:`supported`.

    Returns
    -------
    ndarray of shape (B, H * W), float32

    Raises
    ------
    ImageError
        An image is all zero (no energy to normalise).
    """
    b, h, w = images.shape
    if prefilter is None:
        z = images.reshape(b, h * w).astype(np.float32)
    else:
        t = _banded(float(prefilter.sigma_px))
        cols = np.ascontiguousarray(images.transpose(0, 2, 1)).reshape(b * w, h)
        y = _blur_last_axis(cols.astype(np.float32), t).reshape(b, w, h)
        rows = np.ascontiguousarray(y.transpose(0, 2, 1)).reshape(b * h, w)
        z = _blur_last_axis(rows, t).reshape(b, h * w)
    norms = np.sqrt(np.add.reduce(z * z, axis=1, dtype=np.float64))
    if np.any(norms <= 0):
        idx = np.flatnonzero(norms <= 0)
        raise ImageError(
            f"image {idx[0]} has zero energy (all-zero image); its norm is zero so it cannot "
            f"be normalised (eq. 3) — {len(idx)} such image(s)"
        )
    z /= norms.astype(np.float32)[:, None]
    return np.ascontiguousarray(z)


def supported(images: np.ndarray, prefilter: Prefilter | None) -> bool:
    """Whether :func:`normalize_uint8_stack` applies: a (B, H, W) uint8 stack, no prefilter
    or a Gaussian one (a high-pass's zero-energy test needs the float64 path)."""
    return (
        images.ndim == 3
        and images.dtype == np.uint8
        and (prefilter is None or prefilter.kind == "gaussian")
    )


def project_and_residual(
    x: np.ndarray, eigenvectors: np.ndarray, mean: np.ndarray, chunk: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """f_j = E (x_j - c) (eq. 11) and the per-pixel rms of x_j - c - E^T f_j, in float32.

    One pass over the (M, N) float32 rows in chunks (the float64 path makes two,
    each converting the chunk to float64); products in float32, f returned in
    float64 (~1e-6 relative of float32 rounding, far below the images' noise).

    Returns
    -------
    points : ndarray of shape (M, K), float64
    residual_rms : ndarray of shape (N,), float64
    """
    e32 = np.ascontiguousarray(eigenvectors, dtype=np.float32)
    c32 = np.asarray(mean, dtype=np.float32)
    points = np.empty((x.shape[0], e32.shape[0]))
    acc = np.zeros(x.shape[1])
    for s in range(0, x.shape[0], chunk):
        xc = x[s : s + chunk] - c32
        f = xc @ e32.T
        points[s : s + chunk] = f
        xc -= f @ e32
        acc += np.einsum("ij,ij->j", xc, xc)
    return points, np.sqrt(acc / x.shape[0])
