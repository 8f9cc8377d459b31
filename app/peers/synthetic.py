"""A broadband synthetic planar scene with exact, known sub-pixel geometry.

Used by the tests to check that every baseline recovers a known displacement:
the object plane carries a periodic random texture (pink-ish noise, band
limited below 0.4 cycles per window pixel), upsampled 4x by Fourier zero
padding so that any shift or rotation is a smooth interpolation of a
band-limited signal; it is seen through the window by the model of
:mod:`app.peers.calibration`, and each pixel is the mean of
``supersample**2`` sub-pixel samples (a box filter, like a sensor).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy import ndimage

from app.peers.calibration import Calibration, rot2

_TEXTURE_PX = 256  # texture period, in window pixels at q = 0
_UP = 4  # Fourier upsampling of the texture


@dataclass(frozen=True)
class SyntheticScene:
    """Random texture on a plane, seen through a (size, size) window.

    Attributes
    ----------
    size : int
        Window side [px].
    calibration : Calibration
        Geometry from plane to window (the ground truth the tests compare to).
    seed : int
        Texture seed.
    cutoff_cycles_per_px : float
        Highest spatial frequency of the texture at q = 0 [cycles/px] (< 0.5).
    supersample : int
        Sub-pixel samples per axis.
    """

    size: int = 64
    calibration: Calibration = field(
        default_factory=lambda: Calibration(
            metres_per_pixel=1e-4,
            P_image_world=np.array([[1.0, 0.0], [0.0, -1.0]]),  # mirrored, like a downward camera
            centre_px=np.array([28.0, 36.0]),
        )
    )
    seed: int = 0
    cutoff_cycles_per_px: float = 0.4
    supersample: int = 3

    @cached_property
    def _texture(self) -> np.ndarray:
        """Cubic-spline coefficients of the periodic texture (zero mean, unit std), (1024, 1024)."""
        rng = np.random.default_rng(self.seed)
        n = _TEXTURE_PX
        f = np.fft.fftfreq(n)
        fr = np.hypot(f[:, None], f[None, :])
        spectrum = (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))) / (
            1.0 + fr / 0.05
        )
        spectrum[fr > self.cutoff_cycles_per_px] = 0.0
        big = np.zeros((n * _UP, n * _UP), dtype=complex)
        h = n // 2
        big[:h, :h] = spectrum[:h, :h]
        big[:h, -h:] = spectrum[:h, -h:]
        big[-h:, :h] = spectrum[-h:, :h]
        big[-h:, -h:] = spectrum[-h:, -h:]
        tex = np.fft.ifft2(big).real
        tex = (tex - tex.mean()) / tex.std()
        # cubic B-spline coefficients once, so each image is only an evaluation
        return ndimage.spline_filter(tex, order=3, mode="grid-wrap")

    def image(self, q: np.ndarray) -> np.ndarray:
        """Window image (size, size) float in [0, 1] with the hand at q = (x, y, theta)."""
        x, y, theta = (float(v) for v in np.asarray(q, dtype=float))
        cal = self.calibration
        n = self.supersample
        sub = (np.arange(n) + 0.5) / n - 0.5
        g = (np.arange(self.size)[:, None] + sub[None, :]).ravel()
        vv, uu = np.meshgrid(g, g, indexing="ij")
        pix = np.stack([uu.ravel(), vv.ravel()], axis=1) - cal.centre_px  # (N, 2)
        # invert u = c + P R(-theta)(p - t)/s  ->  p = t + s R(theta) P^T (u - c)
        M = cal.metres_per_pixel * rot2(theta) @ cal.P_image_world.T
        p = pix @ M.T + np.array([x, y])
        texel = (p / cal.metres_per_pixel + _TEXTURE_PX / 2) * _UP  # (N, 2) as (col, row)
        val = ndimage.map_coordinates(
            self._texture, [texel[:, 1], texel[:, 0]], order=3, mode="grid-wrap", prefilter=False
        )
        img = val.reshape(self.size, n, self.size, n).mean(axis=(1, 3))
        return np.clip(0.5 + 0.1 * img, 0.0, 1.0)

    def learning_set(
        self, half_range: tuple[float, float, float], grid: tuple[int, int, int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Learning images (M, size, size) and their q (M, 3) over a full grid."""
        axes = [
            np.linspace(-h, h, n) if n > 1 else np.zeros(1)
            for h, n in zip(half_range, grid, strict=True)
        ]
        mesh = np.meshgrid(*axes, indexing="ij")
        qs = np.stack([m.ravel() for m in mesh], axis=1)
        return np.stack([self.image(q) for q in qs]), qs
