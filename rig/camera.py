"""The eye-in-hand pinhole camera, its window, and the sensor model.

Camera frame (OpenCV convention): x right, y down, z along the optical axis.
Intrinsics are those of the full sensor (``SENSOR_W`` x ``SENSOR_H`` pixels);
the window is a fixed box of it, rendered directly with an off-axis (cropped)
projection so only the window's pixels are rasterised.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CameraState",
    "Intrinsics",
    "WindowGeometry",
    "auto_exposure",
    "gl_projection",
    "gl_view",
    "sensor_image",
    "sensor_noise_var",
    "window_geometry",
]

WORKING_DISTANCE = 0.12  # m, camera optical centre to object surface at q = 0
PIXEL_FOOTPRINT = 0.25e-3  # m per window pixel on the object plane at q = 0
SENSOR_W, SENSOR_H = 512, 384
FOCAL_PX = WORKING_DISTANCE / PIXEL_FOOTPRINT  # 480 px
NEAR, FAR = 0.01, 2.0
FULL_WELL_E = 20000.0  # electrons at full scale
READ_NOISE_DN = 0.6  # read noise std [DN]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics [px] of an image of ``width`` x ``height`` pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def scaled(self, factor: float) -> Intrinsics:
        """The same optics sampled ``factor`` times more densely."""
        return Intrinsics(
            self.fx * factor,
            self.fy * factor,
            self.cx * factor,
            self.cy * factor,
            round(self.width * factor),
            round(self.height * factor),
        )

    def crop(self, u0: int, v0: int, width: int, height: int) -> Intrinsics:
        """Intrinsics of the sub-image with top-left pixel corner (u0, v0)."""
        return Intrinsics(self.fx, self.fy, self.cx - u0, self.cy - v0, width, height)


SENSOR = Intrinsics(FOCAL_PX, FOCAL_PX, SENSOR_W / 2, SENSOR_H / 2, SENSOR_W, SENSOR_H)


@dataclass(frozen=True)
class CameraState:
    """The camera for drawing its frustum.

    ``position`` (3,) [m] and ``wxyz`` (4,) are ``T_world_camera`` (OpenCV
    camera frame: z forward, y down); intrinsics are of the full sensor.
    """

    position: NDArray[np.float64]
    wxyz: NDArray[np.float64]
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclass(frozen=True)
class WindowGeometry:
    """One fixed window of the sensor and how it is rendered.

    Attributes
    ----------
    box_sensor : (u0, v0, width, height)
        The window in full-sensor pixels (top-left corner).
    K : Intrinsics
        The window's own (cropped, supersampled) intrinsics.
    proj : list of 16 floats
        Its column-major OpenGL projection.
    ray_u, ray_v : ndarray of shape (w, w)
        Normalised image coordinates (x / z, y / z) of the window pixel centres.
    corner_rays : ndarray of shape (4, 3)
        Camera-frame rays through the window's corners.
    """

    box_sensor: tuple[float, float, float, float]
    K: Intrinsics
    proj: list[float]
    ray_u: NDArray[np.float64]
    ray_v: NDArray[np.float64]
    corner_rays: NDArray[np.float64]


def window_geometry(
    center_px: tuple[float, float] | None, window_px: int, supersample: int
) -> WindowGeometry:
    """The square window of ``window_px`` pixels centred at ``center_px`` of the sensor.

    ``center_px`` (u, v) [px] in the full 512 x 384 sensor image (None: the principal
    point).  The corner is rounded to whole pixels, so the window is a crop of the sensor.
    Raises ValueError when the window does not lie inside the sensor.
    """
    w = int(window_px)
    cu, cv = (SENSOR.cx, SENSOR.cy) if center_px is None else map(float, center_px)
    u0, v0 = round(cu - w / 2), round(cv - w / 2)
    if u0 < 0 or v0 < 0 or u0 + w > SENSOR_W or v0 + w > SENSOR_H:
        raise ValueError(
            f"a {w} px window centred at ({cu:g}, {cv:g}) does not fit the {SENSOR_W} x "
            f"{SENSOR_H} sensor (centres from ({w / 2:g}, {w / 2:g}) to "
            f"({SENSOR_W - w / 2:g}, {SENSOR_H - w / 2:g}))"
        )
    K_win = SENSOR.crop(u0, v0, w, w)
    K = K_win.scaled(supersample)
    u = (np.arange(w) + 0.5 - K_win.cx) / K_win.fx
    v = (np.arange(w) + 0.5 - K_win.cy) / K_win.fy
    ray_u, ray_v = np.meshgrid(u, v)
    cu4 = (np.array([0.0, w, w, 0.0]) - K_win.cx) / K_win.fx
    cv4 = (np.array([0.0, 0.0, w, w]) - K_win.cy) / K_win.fy
    corners = np.stack([cu4, cv4, np.ones(4)], axis=1)
    return WindowGeometry(
        (float(u0), float(v0), float(w), float(w)), K, gl_projection(K), ray_u, ray_v, corners
    )


def gl_projection(K: Intrinsics, near: float = NEAR, far: float = FAR) -> list[float]:
    """Column-major OpenGL projection (16,) reproducing pinhole ``K`` in pybullet's TinyRenderer.

    Rendered on a K.width x K.height viewport, pixel (column i, row j) then shows the ray
    through (i + 0.5, j + 0.5) of ``K``, the pixel's centre, as :class:`Intrinsics` and
    the window's rays have it.  TinyRenderer does not sample there: it evaluates a
    triangle at the integer viewport point (i, H - 1 - j), y up, then flips the buffer
    to rows from the top, so an unshifted frustum puts pixel (i, j) at (i, j + 1) of K,
    half a sample left of and below its centre.  The frustum is built for the principal
    point (cx - 1/2, cy + 1/2) instead.  In window pixels the offset is 1/(2 s) at
    supersampling s, so without it renders at different s would be shifted against each
    other (1/4 px between 1 and 2) and against the pinhole model.
    """
    cx, cy = K.cx - 0.5, K.cy + 0.5  # TinyRenderer's sample points, see above
    left = -cx / K.fx * near
    right = (K.width - cx) / K.fx * near
    top = cy / K.fy * near
    bottom = -(K.height - cy) / K.fy * near
    P = np.array(
        [
            [2 * near / (right - left), 0.0, (right + left) / (right - left), 0.0],
            [0.0, 2 * near / (top - bottom), (top + bottom) / (top - bottom), 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return P.flatten(order="F").tolist()


_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def gl_view(T_world_camera: NDArray[np.float64]) -> list[float]:
    """Column-major OpenGL view matrix (16,) for an OpenCV-convention camera pose."""
    V = _CV_TO_GL @ np.linalg.inv(T_world_camera)
    return V.flatten(order="F").tolist()


def area_average(img: NDArray[Any], factor: int) -> NDArray[np.float64]:
    """Average ``factor`` x ``factor`` blocks: (H*f, W*f) -> (H, W); the pixel integrates area."""
    if factor == 1:
        return img.astype(np.float64)
    h, w = img.shape[0] // factor, img.shape[1] // factor
    return img.reshape(h, factor, w, factor).mean(axis=(1, 3), dtype=np.float64)


def auto_exposure(
    signal: NDArray[np.float64],
    *,
    target: float,
    percentile: float,
    limits: tuple[float, float],
    step_ev: float = 0.0,
) -> float:
    """The exposure multiplier that puts a high percentile of ``signal`` at ``target``.

    A deterministic one-shot auto-exposure (a metering step, no loop state):
    ``e = target / P(signal)``, clamped to ``limits``, where ``P`` is the
    ``percentile``-th percentile of the pre-noise signal (radiance times
    illumination gain, full scale 1).  Metering a high percentile rather than
    the mean keeps the bright parts of the window below saturation.  With
    ``step_ev > 0`` the exposure is rounded to the camera's steps of ``step_ev``
    stops (powers of 2; 1/3 EV is common), so the metered percentile lands
    within a factor 2^(step_ev / 2) of ``target``.

    Parameters
    ----------
    signal : (H, W) pre-noise sensor signal, full scale 1.
    target : grey level (fraction of full scale, 0 < target <= 1) for the percentile.
    percentile : in (0, 100].
    limits : (lowest, highest) exposure multiplier the camera can set.
    step_ev : exposure step [stops]; 0 = continuous.

    Returns
    -------
    The exposure multiplier (dimensionless), in ``limits``.
    """
    level = float(np.percentile(signal, percentile))
    lo, hi = limits
    if not np.isfinite(level) or level <= target / hi:
        return float(hi)  # dark (or empty) window: the longest exposure
    e = target / level
    if step_ev > 0:
        e = 2.0 ** (round(np.log2(e) / step_ev) * step_ev)
    return float(min(max(e, lo), hi))


def sensor_image(
    radiance: NDArray[np.float64],
    *,
    gain: float,
    rng: np.random.Generator | None,
    exposure: float = 1.0,
    full_well_e: float = FULL_WELL_E,
    read_noise_dn: float = READ_NOISE_DN,
) -> NDArray[np.uint8]:
    """Radiance in [0, 1] -> 8-bit sensor image with shot + read noise and quantisation.

    The collected signal is ``radiance * gain * exposure`` (illumination gain
    times exposure time), clipped at the full well (1), then shot noise (from the
    collected electrons), read noise and 8-bit quantisation are applied, in that
    order, like a real sensor.  ``rng=None`` gives the noiseless image (gain,
    exposure, clipping and quantisation only).
    """
    # in place (every learning render comes through here), in float64: for a float64
    # radiance the same operations in the same order as the expressions in the comments
    s = np.multiply(radiance, gain * exposure, dtype=np.float64)
    np.clip(s, 0.0, 1.0, out=s)
    dn = s * 255.0
    if rng is not None:
        # shot noise (Gaussian approximation of Poisson in electrons) plus read noise [DN]:
        # dn + shot * N1 + read_noise_dn * N2, N1 drawn before N2, shot = sqrt(s fw) 255 / fw
        shot = np.sqrt(np.multiply(s, full_well_e, out=s), out=s)
        shot *= 255.0 / full_well_e
        noise = rng.standard_normal(s.shape)
        noise *= shot
        dn += noise
        rng.standard_normal(out=noise)
        noise *= read_noise_dn
        dn += noise
    np.rint(dn, out=dn)
    np.clip(dn, 0, 255, out=dn)
    return dn.astype(np.uint8)


def sensor_noise_var(
    dn: NDArray[Any],
    *,
    full_well_e: float = FULL_WELL_E,
    read_noise_dn: float = READ_NOISE_DN,
) -> NDArray[np.float64]:
    """Noise variance [DN^2] of :func:`sensor_image` at grey levels ``dn`` (any shape).

    Shot noise (``dn * 255 / full_well_e``), read noise and the 8-bit quantisation
    (1/12); a clipped pixel (0 or 255) carries no information, whatever its variance.
    """
    d = np.asarray(dn, dtype=np.float64)
    return np.clip(d, 0.0, 255.0) * (255.0 / full_well_e) + read_noise_dn**2 + 1.0 / 12.0
