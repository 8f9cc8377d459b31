"""Image validation, optional prefilter and unit-energy normalisation (eq. 3).

The prefilter is described by data (a name and parameters), never by a
callable, so that it can be stored in a model file and applied identically at
learning and at locate time.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy import ndimage

from .errors import ImageError

PrefilterKind = Literal["gaussian", "highpass"]
_KINDS: tuple[str, ...] = ("gaussian", "highpass")


@dataclass(frozen=True)
class Prefilter:
    """A named image prefilter applied before normalisation.

    Parameters
    ----------
    kind : {"gaussian", "highpass"}
        ``"gaussian"`` blurs with a Gaussian of standard deviation ``sigma_px``
        (suppresses sensor noise and aliasing); ``"highpass"`` subtracts that
        blur from the image (removes slow illumination gradients).
    sigma_px : float
        Gaussian standard deviation in pixels, > 0.
    """

    kind: PrefilterKind
    sigma_px: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"prefilter kind must be one of {_KINDS}, got {self.kind!r}")
        if not (np.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise ValueError(
                f"prefilter sigma_px must be a finite number > 0, got {self.sigma_px!r}"
            )
        object.__setattr__(self, "sigma_px", float(self.sigma_px))

    def to_dict(self) -> dict[str, Any]:
        """Return the JSON-serialisable description stored in model files."""
        return {"kind": self.kind, "sigma_px": self.sigma_px}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Prefilter:
        """Rebuild from :meth:`to_dict` output."""
        unknown = set(d) - {"kind", "sigma_px"}
        if unknown:
            raise ValueError(f"unknown prefilter parameter(s): {sorted(unknown)}")
        if "kind" not in d:
            raise ValueError("prefilter description needs a 'kind'")
        return cls(kind=d["kind"], sigma_px=float(d.get("sigma_px", 1.0)))

    def apply(self, images: np.ndarray) -> np.ndarray:
        """Filter a stack of images.

        Parameters
        ----------
        images : ndarray of shape (M, H, W), float64

        Returns
        -------
        ndarray of shape (M, H, W), float64
        """
        # Filter only the two image axes, never across the stack: the same
        # correlations as ndimage.gaussian_filter(images, (0, s, s), mode="nearest"),
        # with the kernel computed once.
        w = gaussian_weights(self.sigma_px)
        blurred = ndimage.correlate1d(images, w, axis=1, output=np.float64, mode="nearest")
        ndimage.correlate1d(blurred, w, axis=2, output=blurred, mode="nearest")
        if self.kind == "gaussian":
            return blurred
        return images - blurred

    def apply_blocked(self, image: np.ndarray) -> np.ndarray:
        """Filter one image in float32 into the blocked pixel order (the float32 locate).

        The same filter as :meth:`apply_one` (float32), but the output is left in
        the order the horizontal pass produces it, column blocks of 16 first:
        ``out[b, i, j]`` is pixel (i, 16 b + j).  Eq. (3) and (14) do not care about
        the order of the pixels as long as the eigenvectors are stored in the same
        order (:func:`to_blocked`), so the transposes and reordering copies of
        :meth:`apply_one` are not needed: each axis is one pad and one batched
        matrix product on an overlapping view.

        Parameters
        ----------
        image : ndarray of shape (H, W)
            Any real dtype (uint8 camera images are converted while padding).

        Returns
        -------
        ndarray of shape (ceil(W / 16), H, 16), float32, C-contiguous
            Entries of the last block past column W are zero.
        """
        h, w = image.shape
        t = _banded_kernel(self.sigma_px)  # (16 + 2r, 16)
        tt = _banded_kernel_t(self.sigma_px)  # its transpose, contiguous
        r = (t.shape[0] - _BLOCK) // 2
        nbv, nbh = -(-h // _BLOCK), -(-w // _BLOCK)
        f4 = np.float32
        # vertical pass: rows edge-padded ("nearest"), blocks of 16 output rows as a view
        p = np.empty((nbv * _BLOCK + 2 * r, w), dtype=f4)
        p[r : r + h] = image
        p[:r] = image[0]
        p[r + h :] = image[h - 1]
        s0, s1 = p.strides
        v = np.ndarray((nbv, _BLOCK + 2 * r, w), f4, p, 0, (_BLOCK * s0, s0, s1))
        y = (tt @ v).reshape(nbv * _BLOCK, w)
        # horizontal pass: columns edge-padded, blocks of 16 output columns as a view
        q = np.empty((h, nbh * _BLOCK + 2 * r), dtype=f4)
        q[:, r : r + w] = y[:h]
        q[:, :r] = y[:h, :1]
        q[:, r + w :] = y[:h, w - 1 : w]
        s0, s1 = q.strides
        z = np.ndarray((nbh, h, _BLOCK + 2 * r), f4, q, 0, (_BLOCK * s1, s0, s1)) @ t
        if w % _BLOCK:
            z[-1, :, w - (nbh - 1) * _BLOCK :] = 0.0
        if self.kind == "highpass":
            np.subtract(to_blocked(image, f4), z, out=z)
        return z

    def apply_one(self, image: np.ndarray, dtype: type = np.float64) -> np.ndarray:
        """Filter one image (the locate hot path): the same filter as :meth:`apply`.

        Parameters
        ----------
        image : ndarray of shape (H, W)
            Any real dtype (uint8 camera images are filtered without a float copy).
        dtype : numpy float type
            Output precision (float64, or float32 for the float32 locate).

        Returns
        -------
        ndarray of shape (H, W), ``dtype``
        """
        if dtype is np.float32:
            # Two banded matrix products (each 16 output columns from 16 + 2r
            # inputs, one BLAS call per axis): about twice as fast as correlate1d.
            t = _banded_kernel(self.sigma_px)
            out = _blur_rows(_blur_rows(image, t).T, t).T
        else:
            w = gaussian_weights(self.sigma_px)
            out = ndimage.correlate1d(image, w, axis=0, output=dtype, mode="nearest")
            ndimage.correlate1d(out, w, axis=1, output=out, mode="nearest")
        if self.kind == "gaussian":
            return out
        return np.subtract(image, out, dtype=dtype)


@functools.lru_cache(maxsize=16)
def gaussian_weights(sigma_px: float) -> np.ndarray:
    """The 1-D Gaussian kernel of ``ndimage.gaussian_filter`` (truncate 4), read-only.

    Radius ``int(4 sigma + 0.5)``, weights exp(-x^2 / (2 sigma^2)) normalised to sum 1.
    """
    radius = int(4.0 * float(sigma_px) + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    w = np.exp(-0.5 / (float(sigma_px) ** 2) * x * x)
    w /= w.sum()
    w.setflags(write=False)
    return w


_BLOCK = 16


@functools.lru_cache(maxsize=16)
def _banded_kernel(sigma_px: float) -> np.ndarray:
    """(16 + 2r, 16) float32 matrix: column j holds the kernel at rows j .. j + 2r."""
    w = gaussian_weights(sigma_px)
    r = (w.size - 1) // 2
    t = np.zeros((_BLOCK + 2 * r, _BLOCK), dtype=np.float32)
    for j in range(_BLOCK):
        t[j : j + 2 * r + 1, j] = w
    t.setflags(write=False)
    return t


@functools.lru_cache(maxsize=16)
def _banded_kernel_t(sigma_px: float) -> np.ndarray:
    """The transpose of :func:`_banded_kernel`, C-contiguous (the vertical pass)."""
    t = np.ascontiguousarray(_banded_kernel(sigma_px).T)
    t.setflags(write=False)
    return t


def to_blocked(x: np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """Arrays over (..., H, W) reordered to the blocked pixel order of :meth:`Prefilter.apply_blocked`.

    Parameters
    ----------
    x : ndarray of shape (..., H, W)

    Returns
    -------
    ndarray of shape (..., ceil(W / 16), H, 16), ``dtype``, C-contiguous
        Zero past column W.
    """
    w = x.shape[-1]
    nbh = -(-w // _BLOCK)
    pad = np.zeros((*x.shape[:-1], nbh * _BLOCK), dtype=dtype)
    pad[..., :w] = x
    blocked = pad.reshape(*x.shape[:-1], nbh, _BLOCK)
    return np.ascontiguousarray(np.moveaxis(blocked, -2, -3))


def _blur_rows(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Correlate every row of ``x`` (H, W) with the kernel of ``t``, mode "nearest", float32.

    The row is edge-padded by r, cut into blocks of 16 outputs with their 16 + 2r
    inputs (an overlapping view, copied once into a (H * nb, 16 + 2r) matrix) and
    multiplied by ``t``.
    """
    h, w = x.shape
    r = (t.shape[0] - _BLOCK) // 2
    nb = -(-w // _BLOCK)
    p = np.empty((h, nb * _BLOCK + 2 * r), dtype=np.float32)
    p[:, r : r + w] = x
    p[:, :r] = x[:, :1]
    p[:, r + w :] = x[:, -1:]
    s0, s1 = p.strides
    # the overlapping windows as a view (np.ndarray on p's buffer: as_strided costs
    # ~12 us of Python here), copied once by the reshape
    win = np.ndarray((h, nb, _BLOCK + 2 * r), np.float32, p, 0, (s0, _BLOCK * s1, s1)).reshape(
        h * nb, _BLOCK + 2 * r
    )
    return (win @ t).reshape(h, nb * _BLOCK)[:, :w]


def as_prefilter(prefilter: Prefilter | Mapping[str, Any] | None) -> Prefilter | None:
    """Coerce ``None``, a :class:`Prefilter` or its dict form to a Prefilter or None."""
    if prefilter is None or isinstance(prefilter, Prefilter):
        return prefilter
    if isinstance(prefilter, Mapping):
        return Prefilter.from_dict(prefilter)
    raise TypeError(
        "prefilter must be None, an eigenspace.Prefilter or a dict like "
        f"{{'kind': 'gaussian', 'sigma_px': 1.0}}, got {type(prefilter).__name__} "
        "(callables are not accepted: a model file must describe its prefilter by name)"
    )


def as_image_stack(
    images: Any,
    image_shape: tuple[int, int] | None = None,
    *,
    single: bool = False,
) -> np.ndarray:
    """Validate images and return them as a float64 (M, H, W) stack.

    Parameters
    ----------
    images : array_like
        ``(M, H, W)`` or ``(M, N)`` (flattened) when ``single`` is False;
        ``(H, W)`` or ``(N,)`` when ``single`` is True.  Any real numeric dtype.
    image_shape : (H, W), optional
        The expected image size.  Required to interpret flattened input.
    single : bool
        Whether one image (not a stack) is expected.

    Raises
    ------
    ImageError
        Non-numeric dtype, wrong dimensionality or size, NaN or inf values.
    """
    arr = np.asarray(images)
    what = "image" if single else "images"
    if arr.dtype == np.bool_ or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ImageError(
            f"{what} must have a real numeric dtype (uint8 or float), got dtype {arr.dtype}"
        )
    if single:
        arr = arr[np.newaxis]
    if arr.ndim == 2:
        if image_shape is None:
            raise ImageError(
                f"flattened {what} of shape {np.shape(images)} need an image_shape to be interpreted; "
                "pass (M, H, W) images instead"
            )
        if arr.shape[1] != image_shape[0] * image_shape[1]:
            raise ImageError(
                f"{what} have {arr.shape[1]} pixels per image but the model expects "
                f"{image_shape[0]}x{image_shape[1]} = {image_shape[0] * image_shape[1]}"
            )
        arr = arr.reshape(arr.shape[0], *image_shape)
    elif arr.ndim != 3:
        expected = "(H, W) or (N,)" if single else "(M, H, W) or (M, N)"
        raise ImageError(
            f"{what} must have shape {expected}, got an array of shape {np.shape(images)}"
        )
    if image_shape is not None and arr.shape[1:] != tuple(image_shape):
        raise ImageError(
            f"image size {arr.shape[1]}x{arr.shape[2]} does not match the model's "
            f"{image_shape[0]}x{image_shape[1]} (H x W); use a window of the learned size"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0 or arr.shape[2] == 0:
        raise ImageError(f"{what} must not be empty, got shape {np.shape(images)}")
    out = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(out)):
        bad = np.unique(np.nonzero(~np.isfinite(out))[0])
        where = "" if single else f" (image indices {bad[:10].tolist()})"
        raise ImageError(f"{what} contain NaN or inf values{where}")
    return out


def normalize(images: np.ndarray, prefilter: Prefilter | None = None) -> np.ndarray:
    """Prefilter and normalise images to unit energy (eq. 3: i_hat = i / ||i||).

    Parameters
    ----------
    images : ndarray of shape (M, H, W), float64
        Already validated by :func:`as_image_stack`.
    prefilter : Prefilter, optional

    Returns
    -------
    ndarray of shape (M, H*W), float64
        One unit-norm row per image.

    Raises
    ------
    ImageError
        If an image has zero energy (all zero, or constant under a high-pass).
    """
    x = prefilter.apply(images) if prefilter is not None else images
    flat = x.reshape(x.shape[0], -1)
    # eq. (3) is scale-free: divide by each image's largest |value| first, so that
    # squaring cannot overflow (values ~1e154) or underflow (~1e-170)
    peak = np.max(np.abs(flat), axis=1, keepdims=True)
    flat = flat / np.where(peak > 0, peak, 1.0)
    norms = np.linalg.norm(flat, axis=1)
    # eq. (3) needs ||i|| > 0; relative test catches "constant image under highpass".
    # after the peak scaling a usable image has norm >= 1 (highpass: relative to its input)
    scale = np.max(np.abs(images.reshape(images.shape[0], -1)), axis=1)
    rel = np.where(peak[:, 0] > 0, scale / np.where(peak[:, 0] > 0, peak[:, 0], 1.0), 1.0)
    bad = (peak[:, 0] == 0) | (norms <= 1e-12 * np.maximum(rel, 1.0) * np.sqrt(flat.shape[1]))
    if np.any(bad):
        idx = np.nonzero(bad)[0]
        which = f"image {idx[0]}" if flat.shape[0] > 1 else "the image"
        raise ImageError(
            f"{which} has zero energy (all-zero image{', or constant under the prefilter' if prefilter else ''}); "
            f"its norm is zero so it cannot be normalised (eq. 3) — {len(idx)} such image(s)"
        )
    return flat / norms[:, np.newaxis]
