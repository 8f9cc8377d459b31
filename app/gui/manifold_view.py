"""Geometry for the eigenspace view: the manifold seen in its three leading eigen-coordinates.

As in the paper's Figures 5(b), 6(b) and 7(b), the K-dimensional parametric
manifold is shown by its first three coordinates (the projections on the
three most prominent eigenvectors; PCA orders coordinates by eigenvalue). Two
parameters give a surface; three give the theta = 0 slice as a surface plus
the rest of the manifold as points; more than three (the six-axis arm's, or
any scattered set) give the learning projections as a point cloud. Everything
is coloured by displacement: its size, or one chosen DOF.
Pure numpy: no viser here, so it is tested without a server.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "EigenView",
    "ManifoldGeometry",
    "displacement_colors",
    "grid_shape",
    "manifold_geometry",
]


@dataclass(frozen=True)
class EigenView:
    """Maps eigen-coordinates f (K,) to a point of the 3-D scene [m].

    ``p = origin + scale * (f[:3] - center)``: the manifold's first three
    coordinates, centred and scaled to fit a box of ``size_m`` beside the rig.
    """

    center: NDArray[np.float64]  # (3,) eigen-coordinates
    scale: float  # metres per eigen-coordinate unit
    origin: NDArray[np.float64]  # (3,) world [m]

    @classmethod
    def fit(
        cls, points: NDArray[np.floating], *, origin: tuple[float, float, float], size_m: float
    ) -> EigenView:
        """Fit the view to manifold points (N, K>=3 ... or fewer, padded with zeros)."""
        p3 = leading3(points)
        lo, hi = p3.min(axis=0), p3.max(axis=0)
        extent = float(np.max(hi - lo))
        scale = size_m / extent if extent > 0 else 1.0
        return cls(center=(lo + hi) / 2, scale=scale, origin=np.asarray(origin, dtype=np.float64))

    def to_world(self, f: NDArray[np.floating]) -> NDArray[np.float64]:
        """World points (..., 3) [m] of eigen-coordinates (..., K)."""
        return self.origin + self.scale * (leading3(f) - self.center)


def leading3(f: NDArray[np.floating]) -> NDArray[np.float64]:
    """The first three coordinates of (..., K) points, zero-padded when K < 3."""
    a = np.asarray(f, dtype=np.float64)
    if a.shape[-1] >= 3:
        return a[..., :3]
    pad = np.zeros((*a.shape[:-1], 3 - a.shape[-1]))
    return np.concatenate([a, pad], axis=-1)


def grid_shape(q: NDArray[np.floating]) -> tuple[tuple[int, ...], NDArray[np.intp]] | None:
    """Recognise manifold samples laid out on a full grid.

    Parameters
    ----------
    q : ndarray of shape (N, m)
        Displacement of each manifold point.

    Returns
    -------
    (shape, order) or None
        ``shape`` is the number of distinct values per parameter and
        ``order`` the permutation that sorts points into C order on that
        grid (``points[order].reshape(*shape, K)``); None if the samples are
        not a full grid.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] == 0:
        return None
    span = np.ptp(q, axis=0)
    tol = np.where(span > 0, span * 1e-6, 1e-12)
    keys = np.round(q / tol).astype(np.int64)
    shape = tuple(int(np.unique(keys[:, j]).size) for j in range(q.shape[1]))
    if int(np.prod(shape)) != q.shape[0]:
        return None
    order = np.lexsort(tuple(keys[:, j] for j in reversed(range(q.shape[1]))))
    return shape, order


def displacement_colors(
    q: NDArray[np.floating],
    half_range: NDArray[np.floating] | None = None,
    *,
    dof: int | None = None,
) -> NDArray[np.uint8]:
    """RGB colours (N, 3) uint8 for displacements (N, m).

    Each parameter is divided by its half range (or its largest magnitude), so
    x, y and theta count alike. With ``dof`` None: viridis of the normalised
    |q|, the centre (q = 0) dark, the box edge bright. With ``dof`` = j: a
    diverging map of parameter j alone, blue at -half range, white at 0, red at
    +half range, so that in a cloud of many DOFs one of them can be followed.
    """
    from matplotlib import colormaps

    q = np.asarray(q, dtype=np.float64)
    h = (
        np.max(np.abs(q), axis=0)
        if half_range is None
        else np.asarray(half_range, dtype=np.float64)
    )
    h = np.where(h > 0, h, 1.0)
    if dof is not None:
        if not 0 <= dof < q.shape[1]:
            raise ValueError(f"colour by parameter {dof}: the manifold has {q.shape[1]}")
        s = np.clip(q[:, dof] / h[dof], -1.0, 1.0)
        rgba = colormaps["coolwarm"]((s + 1.0) / 2.0)
    else:
        r = np.linalg.norm(q / h, axis=1) / np.sqrt(q.shape[1])
        rgba = colormaps["viridis"](np.clip(r, 0.0, 1.0))
    return (rgba[:, :3] * 255).astype(np.uint8)


@dataclass(frozen=True)
class ManifoldGeometry:
    """What the eigenspace view draws, in world coordinates [m].

    surface_vertices : (V, 3); surface_faces : (F, 3) int; surface_colors : (V, 3) uint8
        A triangulated surface (empty arrays when there is none).
    points : (P, 3); point_colors : (P, 3) uint8
        Manifold samples drawn as points (theta != 0 slices, or all of a
        non-grid manifold).
    """

    surface_vertices: NDArray[np.float64]
    surface_faces: NDArray[np.int32]
    surface_colors: NDArray[np.uint8]
    points: NDArray[np.float64]
    point_colors: NDArray[np.uint8]


def _subsample_indices(n: int, max_n: int) -> NDArray[np.intp]:
    if n <= max_n:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, max_n)).astype(np.intp))


def _surface(grid_xyz: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """Triangulate a (n0, n1, 3) grid of points: two triangles per cell."""
    n0, n1, _ = grid_xyz.shape
    idx = np.arange(n0 * n1).reshape(n0, n1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    return grid_xyz.reshape(-1, 3), faces


def manifold_geometry(
    points: NDArray[np.floating],
    q: NDArray[np.floating],
    view: EigenView,
    *,
    half_range: NDArray[np.floating] | None = None,
    colour_dof: int | None = None,
    max_side: int = 64,
    max_points: int = 3000,
) -> ManifoldGeometry:
    """Surface and points of a manifold for the eigenspace view.

    Parameters
    ----------
    points : ndarray of shape (N, K)
        Manifold points (eigen-coordinates): a dense resampling of a grid, or
        the learning projections of a scattered set.
    q : ndarray of shape (N, m)
        Their displacements. A full grid of m = 2 gives a surface, of m = 3 the
        slice nearest 0 of the third parameter as a surface and the other
        slices as points; anything else (m = 1, m > 3, scattered samples) is
        drawn as points, the manifold's samples on the three leading
        eigenvectors.
    view : EigenView
        Placement in the scene.
    half_range : ndarray of shape (m,), optional
        Learned half range per parameter, for the colours.
    colour_dof : int, optional
        Colour by this parameter's signed value (:func:`displacement_colors`);
        None: by |q|.
    max_side, max_points : int
        Subsampling limits that keep the mesh light for the browser.
    """
    points = np.asarray(points, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if points.shape[0] != q.shape[0]:
        raise ValueError(f"manifold has {points.shape[0]} points but {q.shape[0]} displacements")
    empty_v = np.zeros((0, 3))
    empty_f = np.zeros((0, 3), dtype=np.int32)
    empty_c = np.zeros((0, 3), dtype=np.uint8)
    colors = displacement_colors(q, half_range, dof=colour_dof)
    world = view.to_world(points)
    grid = grid_shape(q)
    m = q.shape[1]
    if grid is None or m == 1 or m > 3:
        keep = _subsample_indices(len(world), max_points)
        return ManifoldGeometry(empty_v, empty_f, empty_c, world[keep], colors[keep])
    shape, order = grid
    w = world[order].reshape(*shape, 3)
    c = colors[order].reshape(*shape, 3)
    qg = q[order].reshape(*shape, m)
    i0 = _subsample_indices(shape[0], max_side)
    i1 = _subsample_indices(shape[1], max_side)
    if m == 2:
        verts, faces = _surface(w[np.ix_(i0, i1)])
        return ManifoldGeometry(verts, faces, c[np.ix_(i0, i1)].reshape(-1, 3), empty_v, empty_c)
    # m == 3: the theta = 0 slice as the surface, the other slices as points.
    k0 = int(np.argmin(np.abs(qg[0, 0, :, 2])))
    verts, faces = _surface(w[np.ix_(i0, i1, np.array([k0]))][:, :, 0])
    surf_c = c[np.ix_(i0, i1, np.array([k0]))][:, :, 0].reshape(-1, 3)
    others = np.setdiff1d(np.arange(shape[2]), [k0])
    n_slices = max(1, min(len(others), 8))
    ks = others[_subsample_indices(len(others), n_slices)] if len(others) else others
    side = max(2, int(np.sqrt(max_points / max(1, len(ks)))))
    j0 = _subsample_indices(shape[0], side)
    j1 = _subsample_indices(shape[1], side)
    pts = w[np.ix_(j0, j1, ks)].reshape(-1, 3)
    pc = c[np.ix_(j0, j1, ks)].reshape(-1, 3)
    return ManifoldGeometry(verts, faces, surf_c, pts, pc)
