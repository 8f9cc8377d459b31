"""Where the 3-D camera stands: the rig, the manifold, or both, clear of the panels.

The page's canvas is partly covered: the camera panel is docked on the left
(the canvas starts right of it) and the control panel floats over the right
part of the canvas. :func:`frame_boxes` finds the camera, looking along a
fixed direction, that brings every corner of the given boxes inside the
free part of the canvas, as close as it can: for a distance D the corners
bound the camera's sideways and vertical offsets to intervals (one pinhole
inequality per corner and side), and the smallest D whose intervals are not
empty is found by bisection.

:class:`CameraDirector` applies it: the initial camera for new pages
(framed for the window sizes of :data:`INITIAL_CANVASES`), and each page's own camera (framed for its
reported canvas size), moved once, smoothly.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CONTROL_PANEL_PX",
    "INITIAL_CANVASES",
    "RIG_BOX",
    "CameraDirector",
    "CameraPose",
    "View",
    "fits",
    "frame_boxes",
    "frame_for_all",
    "free_rect",
]

View = Literal["both", "rig", "manifold"]

#: Width of the floating control panel over the canvas's right edge, margins included [px]
#: (viser's "large" control width, measured in Chromium: 384 px panel + 16 px margin).
CONTROL_PANEL_PX = 400
#: The rig's extent: robot (base at the origin, arm up to ~0.5 m), table and object [m, world].
RIG_BOX = (np.array([-0.12, -0.22, -0.02]), np.array([0.75, 0.22, 0.55]))
#: Direction the camera looks along (from front-left, above): world frame, z up.
VIEW_DIRECTION = np.array([-0.06, 1.0, -0.62])
#: Vertical field of view [rad] set for every page.
FOV_Y_RAD = np.deg2rad(50.0)
#: Margin kept free around the framed boxes [px].
MARGIN_PX = 24


@dataclass(frozen=True)
class CameraPose:
    """A camera in the world frame [m]: where it stands and the point it looks at."""

    position: NDArray[np.float64]
    look_at: NDArray[np.float64]


def free_rect(canvas_w_px: int, canvas_h_px: int) -> tuple[float, float, float, float]:
    """The part of the canvas no panel covers, with the margin: (u0, u1, v0, v1) [px].

    A page reports its canvas in drawing-buffer pixels: CSS pixels times its pixel
    ratio, which viser's adaptive DPR lowers to 0.75 x ``devicePixelRatio`` while the
    page draws slowly. The panel is CSS pixels wide, so on a ratio-1 screen taking it
    as that many buffer pixels overstates it (the framing errs on the safe side); on a
    high-DPI screen (ratio 2) it understates it and the right edge can fall under it.
    """
    return (
        float(MARGIN_PX),
        float(canvas_w_px - CONTROL_PANEL_PX - MARGIN_PX),
        float(MARGIN_PX),
        float(canvas_h_px - MARGIN_PX),
    )


def _basis(direction: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    d = direction / np.linalg.norm(direction)
    r = np.cross(d, np.array([0.0, 0.0, 1.0]))
    r /= np.linalg.norm(r)
    u = np.cross(r, d)
    return r, u, d


def corners(lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 8 corners (8, 3) of the box [lo, hi]."""
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def project(
    points: NDArray[np.float64],
    position: NDArray[np.float64],
    look_at: NDArray[np.float64],
    fov_y_rad: float,
    canvas_w_px: int,
    canvas_h_px: int,
) -> NDArray[np.float64]:
    """Pixel coordinates (N, 2) (u right, v down, from the canvas's top left) of world points
    (N, 3) seen by a pinhole camera at ``position`` looking at ``look_at`` with z up."""
    r, u, d = _basis(np.asarray(look_at, float) - np.asarray(position, float))
    rel = np.asarray(points, float) - np.asarray(position, float)
    f = (canvas_h_px / 2) / np.tan(fov_y_rad / 2)
    z = rel @ d
    return np.c_[canvas_w_px / 2 + f * (rel @ r) / z, canvas_h_px / 2 - f * (rel @ u) / z]


def frame_boxes(
    boxes: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
    *,
    canvas_w_px: int,
    canvas_h_px: int,
    fov_y_rad: float = FOV_Y_RAD,
    direction: NDArray[np.float64] = VIEW_DIRECTION,
) -> CameraPose:
    """The closest camera along ``direction`` that shows every box inside :func:`free_rect`.

    Raises
    ------
    ValueError
        If the canvas leaves no free part (narrower than the control panel).
    """
    u0, u1, v0, v1 = free_rect(canvas_w_px, canvas_h_px)
    if u1 <= u0 or v1 <= v0:
        raise ValueError(f"a {canvas_w_px} x {canvas_h_px} px canvas has no part free of panels")
    pts = np.concatenate([corners(lo, hi) for lo, hi in boxes])
    base = pts.mean(axis=0)
    r, u, d = _basis(np.asarray(direction, float))
    pr, pu, pd = (pts - base) @ r, (pts - base) @ u, (pts - base) @ d
    f = (canvas_h_px / 2) / np.tan(fov_y_rad / 2)
    cu, cv = canvas_w_px / 2, canvas_h_px / 2

    def intervals(dist: float) -> tuple[float, float, float, float]:
        z = pd + dist  # depth of each corner
        # u = cu + f (pr - a) / z in [u0, u1]  <=>  a in [pr - (u1 - cu) z / f, pr - (u0 - cu) z / f]
        a_lo = float(np.max(pr - (u1 - cu) * z / f))
        a_hi = float(np.min(pr - (u0 - cu) * z / f))
        # v = cv - f (pu - b) / z in [v0, v1]  <=>  b in [pu - (cv - v0) z / f, pu - (cv - v1) z / f]
        b_lo = float(np.max(pu - (cv - v0) * z / f))
        b_hi = float(np.min(pu - (cv - v1) * z / f))
        return a_lo, a_hi, b_lo, b_hi

    def fits(dist: float) -> bool:
        a_lo, a_hi, b_lo, b_hi = intervals(dist)
        return a_lo <= a_hi and b_lo <= b_hi

    near = float(np.max(-pd)) + 0.05  # every corner in front of the camera
    far = near + 1.0
    while not fits(far):
        far *= 2.0
    for _ in range(50):
        mid = (near + far) / 2
        if fits(mid):
            far = mid
        else:
            near = mid
    a_lo, a_hi, b_lo, b_hi = intervals(far)
    look_at = base + r * (a_lo + a_hi) / 2 + u * (b_lo + b_hi) / 2
    return CameraPose(position=look_at - far * d, look_at=look_at)


def client_of(camera: Any) -> Any:
    """The client a viser camera handle belongs to."""
    return camera.client


#: Canvases (beside the 344 px docked panel) the initial camera is framed for: windows of
#: 1280 x 720, 1400 x 900, 1920 x 1080 and 1280 x 1024.
INITIAL_CANVASES = ((936, 720), (1056, 900), (1576, 1080), (936, 1024))


def fits(
    pose: CameraPose,
    boxes: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
    canvas_w_px: int,
    canvas_h_px: int,
    fov_y_rad: float = FOV_Y_RAD,
) -> bool:
    """Every corner of ``boxes`` inside :func:`free_rect` of the canvas, seen from ``pose``."""
    pts = np.concatenate([corners(lo, hi) for lo, hi in boxes])
    uv = project(pts, pose.position, pose.look_at, fov_y_rad, canvas_w_px, canvas_h_px)
    u0, u1, v0, v1 = free_rect(canvas_w_px, canvas_h_px)
    tol = 0.5
    return bool(
        np.all((uv[:, 0] >= u0 - tol) & (uv[:, 0] <= u1 + tol))
        and np.all((uv[:, 1] >= v0 - tol) & (uv[:, 1] <= v1 + tol))
    )


def frame_for_all(
    boxes: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
    canvases: tuple[tuple[int, int], ...] = INITIAL_CANVASES,
) -> CameraPose:
    """A camera that frames ``boxes`` in every one of ``canvases`` (w, h) [px]: the closest
    of the per-canvas framings that fits them all (else the farthest)."""
    poses = [frame_boxes(boxes, canvas_w_px=w, canvas_h_px=h) for w, h in canvases]
    poses.sort(key=lambda p: float(np.linalg.norm(p.position - p.look_at)))
    for pose in poses:
        if all(fits(pose, boxes, w, h) for w, h in canvases):
            return pose
    return poses[-1]


class CameraDirector:
    """Frames the rig and the manifold for new pages and, when asked, for every connected one.

    Parameters
    ----------
    server : viser.ViserServer
    manifold_bounds : callable () -> (lo, hi) or None
        The manifold's box now (None: no manifold drawn).
    """

    def __init__(self, server: Any, manifold_bounds: Any) -> None:
        self.server = server
        self._bounds = manifold_bounds
        self._lock = threading.Lock()
        self._generation = 0
        server.initial_camera.fov = float(FOV_Y_RAD)
        self.frame("both", animate=False)

    def boxes(self, view: View) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """The boxes ``view`` frames (the manifold's only once it is drawn)."""
        manifold = self._bounds()
        if view == "rig" or manifold is None:
            return [RIG_BOX]
        if view == "manifold":
            return [manifold]
        return [RIG_BOX, manifold]

    def frame_client(
        self, client: Any, view: View, timeout_s: float = 180.0, settle_s: float = 30.0
    ) -> None:
        """Frame one new page for its own canvas (own thread): once it has reported its
        camera, and again while its canvas still changes size in its first ``settle_s``
        (a page first reports its whole window, before the docked panel takes its part)."""

        def size() -> tuple[int, int] | None:
            try:
                cam = client.camera
                w, h = int(cam.image_width), int(cam.image_height)
            except Exception:  # no camera report yet, or the page left
                return None
            return (w, h) if w > 0 and h > 0 else None

        def apply(w: int, h: int) -> None:
            try:
                target = frame_boxes(self.boxes(view), canvas_w_px=w, canvas_h_px=h)
                cam = client.camera
                with client.atomic():
                    cam.fov = float(FOV_Y_RAD)
                    cam.position = target.position
                    cam.look_at = target.look_at
            except Exception:  # the page left, or a canvas too small to frame
                pass

        def run() -> None:
            deadline = time.monotonic() + timeout_s
            framed = None
            while framed is None and time.monotonic() < deadline:
                framed = size()
                if framed is None:
                    time.sleep(0.1)
            if framed is None:
                return
            apply(*framed)
            settle_end = time.monotonic() + settle_s
            while time.monotonic() < settle_end:
                time.sleep(0.25)
                now = size()
                if now is not None and now != framed:
                    framed = now
                    apply(*framed)

        threading.Thread(target=run, name="eigenservo-gui-camera", daemon=True).start()

    def frame(self, view: View, *, animate: bool, seconds: float = 0.8) -> None:
        """Frame ``view``: the initial camera (:data:`INITIAL_CANVASES`) and,
        each page for its own canvas, moved over ``seconds`` (or at once)."""
        boxes = self.boxes(view)
        pose = frame_for_all(boxes)
        self.server.initial_camera.position = tuple(pose.position)
        self.server.initial_camera.look_at = tuple(pose.look_at)
        with self._lock:
            self._generation += 1
            generation = self._generation
        moves = []
        for client in self.server.get_clients().values():
            try:
                cam = client.camera
                w, h = int(cam.image_width), int(cam.image_height)
                target = frame_boxes(boxes, canvas_w_px=w, canvas_h_px=h)
                moves.append((cam, np.asarray(cam.position), np.asarray(cam.look_at), target))
            except Exception:  # a page that has not reported its camera yet, or just left
                continue
        if not moves:
            return

        def run() -> None:
            steps = max(1, int(seconds * 30)) if animate else 1
            for i in range(1, steps + 1):
                if self._generation != generation:
                    return  # a newer framing took over
                s = i / steps
                s = s * s * (3 - 2 * s)  # smoothstep: starts and ends at rest
                for cam, p0, l0, target in moves:
                    try:
                        with client_of(cam).atomic():
                            cam.fov = float(FOV_Y_RAD)
                            cam.position = p0 + s * (target.position - p0)
                            cam.look_at = l0 + s * (target.look_at - l0)
                    except Exception:  # the page left
                        continue
                if steps > 1:
                    time.sleep(seconds / steps)

        threading.Thread(target=run, name="eigenservo-gui-camera", daemon=True).start()
