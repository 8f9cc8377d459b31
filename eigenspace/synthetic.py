"""Synthetic ground truth for tests and benchmarks (no simulator).

* :func:`texture_spectrum` / :func:`shifted_windows` — a periodic band-limited
  random texture and windows of it shifted by exact sub-pixel amounts (a
  Fourier shift is exact for a band-limited periodic signal);
* :func:`warped_windows` — windows rotated and translated by a supersampled
  warp (render at ``supersample`` x, area-average down);
* :func:`to_sensor` — 8-bit quantisation with Gaussian noise.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def texture_spectrum(size: int = 256, *, seed: int = 0, blur_px: float = 1.5) -> np.ndarray:
    """Spectrum (size, size) complex of a random periodic texture.

    White noise with a Gaussian low-pass of standard deviation ``blur_px``
    pixels (like a camera's optics), so the texture is rich but band-limited.
    """
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((size, size))
    f = np.fft.fftfreq(size)
    fy, fx = np.meshgrid(f, f, indexing="ij")
    envelope = np.exp(-2.0 * (np.pi * blur_px) ** 2 * (fx**2 + fy**2))
    spec = np.fft.fft2(noise) * envelope
    spec[0, 0] = 0.0
    return spec


def shifted_windows(
    spectrum: np.ndarray,
    shifts_px: np.ndarray,
    window: int,
    *,
    contrast: float = 45.0,
    mean: float = 128.0,
) -> np.ndarray:
    """Windows of the texture shifted by (dx, dy) pixels, float grey levels.

    Parameters
    ----------
    spectrum : ndarray of shape (S, S), complex
    shifts_px : ndarray of shape (M, 2)
        (dx, dy): the window content moves by +dx columns, +dy rows.
    window : int
        Window side, cut from the texture's centre.

    Returns
    -------
    ndarray of shape (M, window, window), float64, grey levels (about mean +- 3 contrast).
    """
    s = spectrum.shape[0]
    f = np.fft.fftfreq(s)
    base = np.real(np.fft.ifft2(spectrum))
    scale = contrast / base.std()
    o = (s - window) // 2
    out = np.empty((len(shifts_px), window, window))
    for j, (dx, dy) in enumerate(np.asarray(shifts_px, dtype=np.float64)):
        phase = np.exp(-2j * np.pi * (f[:, None] * dy + f[None, :] * dx))
        img = np.real(np.fft.ifft2(spectrum * phase))
        out[j] = mean + scale * img[o : o + window, o : o + window]
    return out


def warped_windows(
    texture: np.ndarray,
    poses: np.ndarray,
    window: int,
    *,
    supersample: int = 4,
    contrast: float = 45.0,
    mean: float = 128.0,
) -> np.ndarray:
    """Windows of a texture under (dx, dy, theta) by a supersampled warp.

    Parameters
    ----------
    texture : ndarray of shape (S, S), float
        Sampled on the window's pixel grid; interpolated by cubic splines.
    poses : ndarray of shape (M, 3)
        (dx px, dy px, theta deg): window content rotated by theta about the
        window centre (counter-clockwise in x right / y down image axes is
        clockwise on screen), then shifted by (dx, dy).
    window : int
    supersample : int
        Render at this factor and area-average down.

    Returns
    -------
    ndarray of shape (M, window, window), float64 grey levels.
    """
    s = texture.shape[0]
    coeffs = ndimage.spline_filter(texture, order=3, mode="grid-wrap")
    scale = contrast / texture.std()
    n = window * supersample
    # Sub-pixel sample centres in window pixel units, origin at the window centre.
    u = (np.arange(n) + 0.5) / supersample - window / 2.0
    yy, xx = np.meshgrid(u, u, indexing="ij")
    c = s / 2.0
    out = np.empty((len(poses), window, window))
    for j, (dx, dy, th) in enumerate(np.asarray(poses, dtype=np.float64)):
        t = np.deg2rad(th)
        # Output pixel p shows texture point R(-t)(p - d): content moved by R(t), then d.
        px, py = xx - dx, yy - dy
        sx = np.cos(t) * px + np.sin(t) * py
        sy = -np.sin(t) * px + np.cos(t) * py
        # pixel-centre convention: texture pixel i covers [i, i+1), centre i + 0.5
        coords = np.stack([sy + c - 0.5, sx + c - 0.5])
        fine = ndimage.map_coordinates(coeffs, coords, order=3, mode="grid-wrap", prefilter=False)
        img = fine.reshape(window, supersample, window, supersample).mean(axis=(1, 3))
        out[j] = mean + scale * (img - texture.mean())
    return out


def texture(size: int = 256, *, seed: int = 0, blur_px: float = 1.5) -> np.ndarray:
    """A random band-limited periodic texture (size, size), zero mean."""
    return np.real(np.fft.ifft2(texture_spectrum(size, seed=seed, blur_px=blur_px)))


def to_sensor(images: np.ndarray, *, noise_sigma: float = 2.0, seed: int = 0) -> np.ndarray:
    """Add Gaussian noise (grey levels) and quantise to uint8 like a camera."""
    rng = np.random.default_rng(seed)
    noisy = images + (rng.normal(0.0, noise_sigma, images.shape) if noise_sigma > 0 else 0.0)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def grid(*axes: np.ndarray) -> np.ndarray:
    """All grid points of the axes in C order, shape (M, m)."""
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in mesh], axis=1)
