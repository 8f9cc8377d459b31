"""The eigenspace beside the rig: the manifold, the current projection, its trail and
its nearest manifold point (their gap is the distance d of the locate)."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .manifold_view import EigenView, ManifoldGeometry

__all__ = ["TRAIL_LEN", "EigenScene"]

#: Projections kept in the trail (about two seconds of frames at the view rate).
TRAIL_LEN = 30
#: Marker radius as a fraction of the manifold's drawn size (easy to find, not hiding it).
MARKER_FRACTION = 0.045


class EigenScene:
    """Scene nodes under ``/eigen``; one thread at a time (the view thread, or a job).

    Parameters
    ----------
    server : viser.ViserServer
    origin : (3,) float
        Centre of the eigenspace box [m, world].
    size_m : float
        Side of the box the manifold is scaled into [m].
    """

    def __init__(self, server: Any, *, origin: tuple[float, float, float], size_m: float) -> None:
        self.server = server
        self.origin = np.asarray(origin, dtype=np.float64)
        self.size_m = float(size_m)
        self.view: EigenView | None = None
        self._nodes: list[Any] = []
        self._points: NDArray[np.float64] | None = None  # dense manifold points (N, K)
        self.marker: Any = None
        self.nearest: Any = None
        self.gap_line: Any = None
        self.trail_line: Any = None
        self._trail: deque[NDArray[np.float64]] = deque(maxlen=TRAIL_LEN)
        server.scene.add_label(
            "/eigen/label",
            "eigenspace (e1, e2, e3)",
            position=(origin[0], origin[1], origin[2] + size_m * 0.65),
        )

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The box the manifold is drawn in (lo, hi) [m, world], its label included."""
        half = self.size_m / 2
        lo = self.origin - half
        hi = self.origin + half
        hi[2] = self.origin[2] + self.size_m * 0.7
        return lo, hi

    def drawn_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """:meth:`bounds` once a manifold is drawn, else None."""
        return self.bounds() if self.view is not None else None

    def _remove(self) -> None:
        for node in (*self._nodes, self.marker, self.nearest, self.gap_line, self.trail_line):
            if node is not None:
                node.remove()
        self._nodes = []
        self.marker = self.nearest = self.gap_line = self.trail_line = None
        self._trail.clear()

    def set_manifold(
        self, geometry: ManifoldGeometry | None, view: EigenView | None, model: Any = None
    ) -> None:
        """Draw (or with None, clear) the manifold; resets the trail.

        ``model`` (its dense ``manifold_points``) lets the nearest manifold point
        be drawn beside each projection.
        """
        self._remove()
        self.view = view
        self._points = (
            np.asarray(model.manifold_points, dtype=np.float64) if model is not None else None
        )
        if geometry is None or view is None:
            return
        self._draw_geometry(geometry)
        scene = self.server.scene
        r = MARKER_FRACTION * self.size_m
        self.marker = scene.add_icosphere(
            "/eigen/current", radius=r, color=(230, 30, 30), position=view.origin
        )
        self.nearest = scene.add_icosphere(
            "/eigen/nearest", radius=0.6 * r, color=(250, 250, 250), position=view.origin
        )

    def recolour(self, geometry: ManifoldGeometry) -> None:
        """Redraw the manifold's surface and points as ``geometry`` (new colours, the same
        view); the markers and the trail stay, so any thread may call it while frames
        are drawn."""
        if self.view is None:
            return
        old, self._nodes = self._nodes, []
        for node in old:
            node.remove()
        self._draw_geometry(geometry)

    def _draw_geometry(self, geometry: ManifoldGeometry) -> None:
        scene = self.server.scene
        if len(geometry.surface_faces):
            import trimesh

            # Both windings, so the surface shows from either side; vertex colours by displacement.
            faces = np.concatenate([geometry.surface_faces, geometry.surface_faces[:, ::-1]])
            rgba = np.c_[
                geometry.surface_colors, np.full(len(geometry.surface_colors), 255, np.uint8)
            ]
            mesh = trimesh.Trimesh(
                geometry.surface_vertices, faces, vertex_colors=rgba, process=False
            )
            self._nodes.append(scene.add_mesh_trimesh("/eigen/manifold", mesh))
        if len(geometry.points):
            self._nodes.append(
                scene.add_point_cloud(
                    "/eigen/manifold_points",
                    points=geometry.points.astype(np.float32),
                    colors=geometry.point_colors,
                    point_size=0.004,
                    point_shape="circle",
                )
            )

    def set_projection(self, f: NDArray[np.float64]) -> None:
        """Move the current-projection marker to eigen-coordinates ``f`` (K,), with a short
        trail, and the nearest manifold point beside it joined by a line (the gap d)."""
        if self.view is None or self.marker is None:
            return
        f = np.asarray(f, dtype=np.float64)
        p = self.view.to_world(f)
        self.marker.position = p
        if self._points is not None and self._points.shape[1] == f.shape[0]:
            near = self._points[int(np.argmin(np.sum((self._points - f) ** 2, axis=1)))]
            q = self.view.to_world(near)
            self.nearest.position = q
            seg = np.asarray([[p, q]], dtype=np.float32)
            self.gap_line = self._segments(self.gap_line, "/eigen/gap", seg, (250, 250, 250), 2.0)
        self._trail.append(p)
        if len(self._trail) >= 2:
            pts = np.asarray(self._trail)
            segs = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
            self.trail_line = self._segments(
                self.trail_line, "/eigen/trail", segs, (230, 60, 60), 3.0
            )

    def _segments(
        self,
        handle: Any,
        name: str,
        segs: NDArray[np.float32],
        color: tuple[int, int, int],
        thickness_px: float,
    ) -> Any:
        """Move the line segments ``handle`` to ``segs`` (N, 2, 3), or add them if new."""
        if handle is None:
            return self.server.scene.add_line_segments(
                name, points=segs, colors=color, thickness=thickness_px, thickness_units="screen"
            )
        handle.points = segs
        return handle
