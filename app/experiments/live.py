"""Tracking from a real or recorded camera, with or without a robot (``track --camera``).

Every frame the camera gives is located on the model's manifold (eq. 14-15);
the estimate -- the camera's displacement from the desired pose -- is
recorded per frame.  Without a robot that is all (a dry run: the estimate of
a recorded video, or of a live camera held by hand).  With a robot
(:class:`app.devices.Robot`, e.g. the TCP adapter) each in-range estimate
sets the robot's reference to its reading minus ``gain`` times the estimate,
a proportional visual servo; a lost frame (out of range, d above the lost
threshold, on the learned box's edge) holds the last reference.  A robot that
refuses a move (``Unreachable``) or stops answering (``DeviceError``), or a
camera that stops, ends the run with its frames kept and the reason in
``stop_reason``; a video file that ends is the normal end.

Works with any model file (learned in the simulator or from images on disk,
grid or scattered): it needs only ``model.locate``, the model's DOFs
(``metadata["dofs"]``) and its learned box (``model.axes``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.devices import Camera, DeviceError, Robot, Unreachable
from eigenspace.threads import blas_threads

from .config import DOF_COLUMNS, DOF_NAMES
from .events import check_cancel
from .positioning import locate as _locate

__all__ = ["LiveFrame", "LiveResult", "model_dofs", "track_camera"]


def model_dofs(model: Any) -> tuple[str, ...]:
    """The DOF names of a model's axes (``metadata["dofs"]``), checked against its axes."""
    dofs = tuple((getattr(model, "metadata", {}) or {}).get("dofs") or ())
    if len(dofs) != len(model.axes) or any(d not in DOF_NAMES for d in dofs):
        raise ValueError(
            "the model does not name its DOFs (metadata 'dofs'): learn it with "
            "`eigenservo learn` or `eigenservo learn --images`"
        )
    return dofs


@dataclass(frozen=True)
class LiveFrame:
    """One located frame.

    Attributes
    ----------
    index : int
    time_s : float
        The camera's time of the frame [s] (``Frame.time_s``).
    q : ndarray of shape (m,)
        The estimate over the model's DOFs (m, rad).
    distance : float
    in_range : bool
        Acted on (when there is a robot): in range, not lost, off the box edge.
    target : ndarray of shape (4,) or (7,), or None
        The reference sent to the robot (m, rad), None if none was sent.
    locate_s, cycle_s : float
        Wall time of the locate call, and of grab + locate + command [s].
    window : ndarray of shape (H, W) uint8
    """

    index: int
    time_s: float
    q: np.ndarray
    distance: float
    in_range: bool
    target: np.ndarray | None
    locate_s: float
    cycle_s: float
    window: np.ndarray


@dataclass(frozen=True)
class LiveResult:
    """The frames of a :func:`track_camera` run.

    ``to_json()``: ``frames``, ``dofs``, ``source``, ``robot``, ``lost_frames``,
    ``stop_reason``, ``source_fps``, ``locate_ms`` / ``cycle_ms`` {median,
    p95, max}, ``cycle_hz`` (1000 / median cycle), ``keeps_up`` (median cycle
    within one frame of the source's rate, None if it gives none) and
    ``results``: one ``{"frame", "time_s", "q": {"x_mm": ...}, "distance",
    "in_range"[, "target": {...}]}`` per frame, in the ``poses.csv`` units.
    """

    dofs: tuple[str, ...]
    frames: tuple[LiveFrame, ...]
    stop_reason: str | None
    source: str
    robot: str | None
    source_fps: float

    def to_json(self) -> dict[str, Any]:
        names = [DOF_COLUMNS[d][0] for d in self.dofs]
        factor = np.array([DOF_COLUMNS[d][1] for d in self.dofs])

        def ms(values: list[float]) -> dict[str, float | None]:
            a = np.array(values) * 1e3
            if not a.size:
                return {"median": None, "p95": None, "max": None}
            return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
                    "max": float(a.max())}  # fmt: skip

        rows: list[dict[str, Any]] = []
        for f in self.frames:
            row: dict[str, Any] = {
                "frame": f.index,
                "time_s": f.time_s,
                "q": {n: float(v) for n, v in zip(names, f.q * factor, strict=True)},
                "distance": f.distance,
                "in_range": f.in_range,
            }
            if f.target is not None:
                row["target"] = {
                    DOF_COLUMNS[d][0]: float(v * DOF_COLUMNS[d][1])
                    for d, v in zip(DOF_NAMES, f.target, strict=False)
                }
            rows.append(row)
        cycle = ms([f.cycle_s for f in self.frames])
        med = cycle["median"]
        return {
            "frames": len(self.frames),
            "dofs": list(self.dofs),
            "source": self.source,
            "robot": self.robot,
            "lost_frames": sum(not f.in_range for f in self.frames),
            "stop_reason": self.stop_reason,
            "source_fps": self.source_fps or None,
            "locate_ms": ms([f.locate_s for f in self.frames]),
            "cycle_ms": cycle,
            "cycle_hz": 1e3 / med if med else None,
            "keeps_up": (med <= 1e3 / self.source_fps) if med and self.source_fps else None,
            "results": rows,
        }


def _off_edge(q: np.ndarray, axes: Any) -> bool:
    # an optimum on the learned box's boundary was clamped: the true q is likely beyond
    lo = np.array([float(a[0]) for a in axes])
    hi = np.array([float(a[-1]) for a in axes])
    tol = 1e-9 * (hi - lo)
    return bool(np.all(q > lo + tol) and np.all(q < hi - tol))


def track_camera(
    model: Any,
    camera: Camera,
    *,
    robot: Robot | None = None,
    gain: float = 1.0,
    max_frames: int | None = None,
    duration_s: float | None = None,
    lost_distance: float | None = None,
    robust: bool = False,
    on_frame: Callable[[LiveFrame], None] | None = None,
    cancel: threading.Event | None = None,
    source: str = "",
    robot_name: str | None = None,
) -> LiveResult:
    """Locate every frame of ``camera``; with ``robot``, servo it on the estimates.

    Parameters
    ----------
    model : eigenspace.EigenspaceModel
        Any model whose metadata names its DOFs (:func:`model_dofs`).
    camera : app.devices.Camera
        Its windows must have the model's ``image_shape``.
    robot : app.devices.Robot, optional
        None: a dry run (nothing is commanded).
    gain : float
        Fraction of the estimate corrected per frame, in (0, 1].
    max_frames : int, optional
        Stop after this many frames.
    duration_s : float, optional
        Stop once the camera's clock has advanced this much from the first frame [s].
    lost_distance : float, optional
        d above which a frame is lost (default: the model's threshold).
    robust : bool
        Locate with ``model.locate_robust``.
    on_frame : callable, optional
        Called with each :class:`LiveFrame` (on this thread).
    source, robot_name : str
        How the camera and the robot are named in the results.

    Returns
    -------
    LiveResult
    """
    from app.devices.opencv_camera import CameraEnded

    if not 0 < gain <= 1:
        raise ValueError(f"gain={gain!r} is invalid: (0, 1]")
    dofs = model_dofs(model)
    thr = float(lost_distance if lost_distance is not None else model.threshold)
    shape = tuple(model.input_shape)
    index = [DOF_NAMES.index(d) for d in dofs]
    if robot is not None and len(robot.hand_q(dofs)) <= max(index):
        raise ValueError(f"the robot does not move all of the model's DOFs {', '.join(dofs)}")
    frames: list[LiveFrame] = []
    stop: str | None = None
    t_first: float | None = None
    with blas_threads(1):  # one BLAS thread in the frame loop (see eigenspace.threads)
        while max_frames is None or len(frames) < max_frames:
            check_cancel(cancel)
            c0 = time.perf_counter()
            try:
                frame = camera.grab()
            except CameraEnded:
                break
            except DeviceError as exc:
                stop = f"stopped after {len(frames)} frames: {exc}"
                break
            if frame.window.shape != shape:
                h, w = shape
                raise ValueError(
                    f"the camera's window is {frame.window.shape[1]}x{frame.window.shape[0]} px, "
                    f"the model's is {w}x{h} px"
                )
            t_first = frame.time_s if t_first is None else t_first
            if duration_s is not None and frame.time_s - t_first > duration_s:
                break
            c1 = time.perf_counter()
            loc, _ = _locate(model, frame.window, robust)
            c2 = time.perf_counter()
            q = np.asarray(loc.q, dtype=float)
            ok = (
                bool(loc.in_range)
                and bool(getattr(loc, "trusted", True))
                and float(loc.distance) <= thr
                and _off_edge(q, model.axes)
            )
            target = None
            if robot is not None and ok:
                try:
                    hand = np.asarray(robot.hand_q(dofs), dtype=float)
                    target = hand.copy()
                    target[index] -= gain * q
                    robot.set_target(target)
                except (Unreachable, DeviceError) as exc:
                    stop = f"stopped at frame {len(frames)}: {exc}"
                    target = None
            c3 = time.perf_counter()
            rec = LiveFrame(len(frames), frame.time_s, q, float(loc.distance), ok, target,
                            c2 - c1, c3 - c0, frame.window)  # fmt: skip
            frames.append(rec)
            if on_frame is not None:
                on_frame(rec)
            if stop is not None:
                break
    fps = float(getattr(camera, "fps", 0.0) or 0.0)
    return LiveResult(dofs, tuple(frames), stop, source, robot_name, fps)
