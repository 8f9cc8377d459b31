"""Synthetic ground truth for tests and benchmarks (no simulator).

* :func:`texture_spectrum` / :func:`shifted_windows` — a periodic band-limited
  random texture and windows of it shifted by exact sub-pixel amounts (a
  Fourier shift is exact for a band-limited periodic signal);
* :func:`warped_windows` — windows rotated and translated by a supersampled
  warp (render at ``supersample`` x, area-average down);
* :func:`plane_windows` — a textured plane seen by a pinhole camera under a
  known 6-DOF displacement (x, y, z, rx, ry, rz, or fewer), rendered exactly
  by the plane-to-image homography, supersampled and area-averaged;
* :func:`to_sensor` — 8-bit quantisation with Gaussian noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation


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


@dataclass(frozen=True)
class PlaneCamera:
    """A pinhole camera above a textured plane, for :func:`plane_windows`.

    At the desired pose (q = 0) the camera looks straight down at the plane
    z = 0 from ``height_mm``; its image x axis is the world x axis and its
    image y axis is world -y (camera frame: x right, y down, z forward along
    world -z).  One window pixel then covers ``mm_per_px`` on the plane,
    and so does one texture pixel (the texture is sampled at that pitch).

    Attributes
    ----------
    height_mm : float
        Distance from the camera to the plane at q = 0.
    mm_per_px : float
        Footprint of one pixel on the plane at q = 0 (focal length
        ``height_mm / mm_per_px`` pixels).
    """

    height_mm: float = 120.0
    mm_per_px: float = 0.25

    @property
    def focal_px(self) -> float:
        """Focal length in pixels."""
        return self.height_mm / self.mm_per_px


#: Displacement components of :func:`plane_windows`, in this order.
PLANE_DOFS = ("x", "y", "z", "rx", "ry", "rz")


def full_plane_poses(poses: np.ndarray, dofs: Sequence[str] | None = None) -> np.ndarray:
    """(M, n) poses over the named DOF -> (M, 6) over :data:`PLANE_DOFS` (zeros elsewhere).

    ``dofs`` defaults to the first n of :data:`PLANE_DOFS`.
    """
    p = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    names = tuple(dofs) if dofs is not None else PLANE_DOFS[: p.shape[1]]
    if (
        len(names) != p.shape[1]
        or len(set(names)) != len(names)
        or not set(names) <= set(PLANE_DOFS)
    ):
        raise ValueError(
            f"dofs must name the {p.shape[1]} pose columns, distinct, from {PLANE_DOFS}; got {names}"
        )
    q = np.zeros((p.shape[0], 6))
    for i, n in enumerate(names):
        q[:, PLANE_DOFS.index(n)] = p[:, i]
    return q


def plane_homographies(poses: np.ndarray, window: int, camera: PlaneCamera) -> np.ndarray:
    """Image-to-plane homographies, (M, 3, 3): plane (X, Y, 1) ~ H (u, v, 1), mm and px.

    Parameters
    ----------
    poses : ndarray of shape (M, 6)
        (x, y, z [mm], rx, ry, rz [deg]): the camera's translation in the world
        axes and its small rotations about its own axes at the desired pose
        (intrinsic x-y-z); see :func:`full_plane_poses` for fewer DOF.
    window : int
        Window side [px]; the principal point is its centre.
    camera : PlaneCamera
    """
    q = np.asarray(poses, dtype=np.float64)
    fpx = camera.focal_px
    c = window / 2.0
    kmat = np.array([[fpx, 0.0, c], [0.0, fpx, c], [0.0, 0.0, 1.0]])
    r_wc0 = np.diag([1.0, -1.0, -1.0])  # camera-to-world at the desired pose
    r_cam = Rotation.from_euler("XYZ", q[:, 3:], degrees=True).as_matrix()
    out = np.empty((len(q), 3, 3))
    for j in range(len(q)):
        r_wc = r_wc0 @ r_cam[j]
        centre = np.array([q[j, 0], q[j, 1], camera.height_mm + q[j, 2]])
        # a plane point P = (X, Y, 0) is seen at K R_wc^T (P - C): columns e1, e2, -C
        h_plane_to_img = (
            kmat
            @ r_wc.T
            @ np.column_stack([np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), -centre])
        )
        out[j] = np.linalg.inv(h_plane_to_img)
    return out


def plane_windows(
    texture: np.ndarray,
    poses: np.ndarray,
    window: int,
    *,
    dofs: Sequence[str] | None = None,
    camera: PlaneCamera | None = None,
    supersample: int = 4,
    order: int = 3,
    contrast: float = 45.0,
    mean: float = 128.0,
) -> np.ndarray:
    """Windows of a textured plane under 1-6 DOF camera displacements.

    Exact up to the supersampling: every sub-pixel sample is mapped to the
    plane by the homography of its pose (:func:`plane_homographies`) and the
    texture is interpolated there by cubic splines (periodic, so the plane is
    textured everywhere); ``supersample`` x ``supersample`` samples are
    averaged per pixel (the pixel's area).

    Parameters
    ----------
    texture : ndarray of shape (S, S), float
        One texture pixel = ``camera.mm_per_px`` on the plane; texture pixel
        (i, j) is centred at plane point ((j + 0.5 - S/2) p, -(i + 0.5 - S/2) p).
    poses : ndarray of shape (M, n), n = 1..6
        Displacements over ``dofs`` (mm for x, y, z; deg for rx, ry, rz; see
        :func:`plane_homographies`).  rz is the roll about the optical axis
        (theta of the paper with the opposite sign: the camera looks down).
    dofs : sequence of str, optional
        Names of the columns, from :data:`PLANE_DOFS`; default its first n.
    window : int
    camera : PlaneCamera, optional
    supersample : int
    order : int
        Spline order of the texture interpolation (3: cubic, exact for the
        band-limited textures here to ~1e-3 of their contrast; 1: bilinear,
        four times cheaper, for large benchmark sets).

    Returns
    -------
    ndarray of shape (M, window, window), float64 grey levels.
    """
    cam = camera if camera is not None else PlaneCamera()
    poses = full_plane_poses(poses, dofs)
    s = texture.shape[0]
    coeffs = ndimage.spline_filter(texture, order=order, mode="grid-wrap") if order > 1 else texture
    scale = contrast / texture.std()
    n = window * supersample
    u = (np.arange(n) + 0.5) / supersample  # pixel-centre convention, origin at the corner
    vv, uu = np.meshgrid(u, u, indexing="ij")
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(n * n)])
    hs = plane_homographies(poses, window, cam)
    out = np.empty((len(poses), window, window))
    p = cam.mm_per_px
    for j in range(len(poses)):
        w = hs[j] @ pix
        x_mm, y_mm = w[0] / w[2], w[1] / w[2]
        col = x_mm / p + s / 2.0 - 0.5
        row = -y_mm / p + s / 2.0 - 0.5
        fine = ndimage.map_coordinates(
            coeffs, np.stack([row, col]), order=order, mode="grid-wrap", prefilter=False
        )
        img = fine.reshape(window, supersample, window, supersample).mean(axis=(1, 3))
        out[j] = mean + scale * (img - texture.mean())
    return out
