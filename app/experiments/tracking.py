"""Visual tracking of the object on the turntable (the paper's "Visual Tracking", Fig. 4, 7).

Every simulated camera frame (``frame_rate_hz``) the window is rendered and
located on the manifold; the estimate — the hand's displacement from the
moving desired pose — becomes available ``delay_frames`` frames later (the
vision processing delay), is turned into a measurement of the desired pose
with the robot's joint readings at capture time, and a control law
(:mod:`app.experiments.control`) sets the reference of the finite-speed
joint controller (the robot's ``set_target``, :mod:`app.devices`), which
then follows during ``world.step``.  A frame whose d exceeds the lost threshold (or that the
model judges out of range, or whose estimate is clamped at the learned box's
edge) is a lost frame: the law is not fed and the robot holds its last reference.
With ``config.robust`` each frame is located by the occlusion-tolerant
``model.locate_robust``; a frame it does not trust is lost as well.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import rig
from app.devices import Unreachable
from app.devices.simulated import SimulatedRig
from eigenspace.threads import blas_threads
from rig.frames import angle_difference_rad

from .config import LearnConfig, TrackConfig, config_to_dict
from .errors import ModelMismatch
from .events import ProgressFn, TrackStep, check_cancel, emit
from .learning import LoadedModel, load_model, rig_config, to_full_q
from .positioning import in_learned_range
from .positioning import locate as _locate
from .stats import axis_error, summary

__all__ = ["TrackResult", "desired_from_relative", "track", "turntable_radius_m"]


def desired_from_relative(hand: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """The desired pose (x, y, theta) from the hand's pose and its displacement from it.

    ``rel`` is the hand relative to the desired pose *in the desired pose's
    frame* (as ``world.relative_q``): hand_xy = d_xy + R(d_theta) rel_xy,
    hand_theta = d_theta + rel_theta.

    Parameters
    ----------
    hand, rel : ndarray of shape (3,)
        (x [m], y [m], theta [rad]).
    """
    th = float(angle_difference_rad(hand[2], rel[2]))
    c, s = math.cos(th), math.sin(th)
    x = hand[0] - (c * rel[0] - s * rel[1])
    y = hand[1] - (s * rel[0] + c * rel[1])
    return np.array([x, y, th])


SPEED_POINT = "the object's origin (the socket's centre)"


def turntable_radius_m(world: Any) -> float:
    """Distance of the object's origin from the turntable axis [m] (to set a speed in m/s).

    ``TrackConfig.speed_m_s`` is the speed of this point, the object's origin
    (``T_world_object``; the socket's centre, 0.12 m from the axis, where 90 deg
    of table is 19 cm of travel as in the paper).  The desired pose of the hand,
    nearer the axis, moves slower.  Measured from the chord the origin travels
    for a turn of 90 deg (r = chord / (2 sin 45 deg)); the turntable is put back.
    """
    a0 = float(world.turntable_angle)
    try:
        world.set_turntable_angle(a0 + math.pi / 2)
        p1 = np.asarray(world.object_pose()[0], float)
        world.set_turntable_angle(a0)
        p0 = np.asarray(world.object_pose()[0], float)
    finally:
        world.set_turntable_angle(a0)
    if np.allclose(p0, p1, atol=1e-12):
        raise ModelMismatch(
            "this scene has no turntable (tracking needs a scene with one, e.g. socket)"
        )
    chord = float(np.linalg.norm(p1[:2] - p0[:2]))
    return chord / (2 * math.sin(math.pi / 4))


@dataclass(frozen=True)
class TrackResult:
    """Time series of a tracking run (Fig. 7(c-f)) and its statistics.

    Arrays have one row per frame F.  Poses are (x [m], y [m], theta [rad]) in
    the rest frame of the desired pose (q = 0 at t = 0).

    ``to_json()`` gives ``rms_distance_error_mm``, ``max_distance_error_mm``
    (after ``settle_s``), ``rms_distance_error_mm_all``, ``lost_frames``,
    ``cycle_ms`` {``median``, ``mean``, ``p95``, ``max``}, ``cycle_hz``
    (1000 / median), ``render_ms``/``locate_ms``/``control_ms`` medians,
    ``translation_error_mm`` / ``rotation_error_deg`` (mean, std, median, p95,
    max of the distance and |theta| errors after ``settle_s``), ``axis_error``
    (the same per DOF x, y [mm], theta [deg], keyed by name), and
    ``series`` {``t_s``, ``desired_x_mm``, ``desired_y_mm``,
    ``desired_theta_deg``, ``actual_*``, ``estimate_*``, ``distance``,
    ``error_mm``, ``lost``, ``cycle_ms``}.
    """

    config: TrackConfig
    learn_config: LearnConfig
    t_s: np.ndarray
    desired: np.ndarray
    actual: np.ndarray
    reference: np.ndarray
    estimate: np.ndarray
    distance: np.ndarray
    lost: np.ndarray
    error_m: np.ndarray
    render_s: np.ndarray
    locate_s: np.ndarray
    control_s: np.ndarray
    lost_threshold: float
    speed_rad_s: float
    stop_reason: str | None = None
    speed_radius_m: float = float("nan")  # the object's origin from the turntable axis [m]
    rejected_fraction: np.ndarray | None = None  # (F,) robust mode: window fraction rejected

    @property
    def cycle_s(self) -> np.ndarray:
        """Wall-clock render + locate + control per frame [s]."""
        return self.render_s + self.locate_s + self.control_s

    def _settled(self) -> np.ndarray:
        return self.t_s >= self.config.effective_settle_s

    def to_json(self, *, series: bool = True) -> dict[str, Any]:
        ok = self._settled()
        e_mm = self.error_m * 1e3
        cyc = self.cycle_s * 1e3

        def med(a: np.ndarray) -> float:
            return float(np.median(a)) if a.size else float("nan")

        out: dict[str, Any] = {
            "frames": int(self.t_s.size),
            "speed_mm_s": self.config.speed_m_s * 1e3,
            "speed_point": SPEED_POINT,
            "speed_radius_mm": self.speed_radius_m * 1e3,
            "speed_deg_s": math.degrees(self.speed_rad_s),
            "frame_rate_hz": self.config.frame_rate_hz,
            "delay_frames": self.config.delay_frames,
            "controller": self.config.controller,
            "settle_s": self.config.effective_settle_s,
            "rms_distance_error_mm": float(np.sqrt(np.mean(e_mm[ok] ** 2))),
            "max_distance_error_mm": float(np.max(e_mm[ok])),
            "mean_distance_error_mm": float(np.mean(e_mm[ok])),
            "rms_distance_error_mm_all": float(np.sqrt(np.mean(e_mm**2))),
            "rms_theta_error_deg": float(
                np.degrees(
                    np.sqrt(
                        np.mean(angle_difference_rad(self.actual[ok, 2], self.desired[ok, 2]) ** 2)
                    )
                )
            ),
            "lost_frames": int(self.lost.sum()),
            "lost_threshold": self.lost_threshold,
            "stop_reason": self.stop_reason,
            "cycle_ms": {
                "median": med(cyc),
                "mean": float(cyc.mean()),
                "p95": float(np.percentile(cyc, 95)),
                "max": float(cyc.max()),
            },
            "cycle_hz": 1e3 / med(cyc),
            "render_ms": {"median": med(self.render_s * 1e3)},
            "locate_ms": {"median": med(self.locate_s * 1e3)},
            "control_ms": {"median": med(self.control_s * 1e3)},
            "robust": self.config.robust,
            "config": config_to_dict(self.config),
        }
        # per tracked DOF (the turntable moves the desired pose in x, y, theta), after settling
        theta_err = angle_difference_rad(self.actual[ok, 2], self.desired[ok, 2])
        xy_err = self.actual[ok, :2] - self.desired[ok, :2]
        out["translation_error_mm"] = summary(e_mm[ok])
        out["rotation_error_deg"] = summary(np.degrees(np.abs(theta_err)))
        out["axis_error"] = axis_error(np.column_stack([xy_err, theta_err]), ("x", "y", "theta"))
        if self.rejected_fraction is not None and self.rejected_fraction.size:
            out["rejected_fraction"] = {
                "mean": float(self.rejected_fraction.mean()),
                "max": float(self.rejected_fraction.max()),
            }
        if series:
            out["series"] = {
                "t_s": self.t_s,
                "desired_x_mm": self.desired[:, 0] * 1e3,
                "desired_y_mm": self.desired[:, 1] * 1e3,
                "desired_theta_deg": np.degrees(self.desired[:, 2]),
                "actual_x_mm": self.actual[:, 0] * 1e3,
                "actual_y_mm": self.actual[:, 1] * 1e3,
                "actual_theta_deg": np.degrees(self.actual[:, 2]),
                "estimate_x_mm": self.estimate[:, 0] * 1e3,
                "estimate_y_mm": self.estimate[:, 1] * 1e3,
                "estimate_theta_deg": np.degrees(self.estimate[:, 2]),
                "distance": self.distance,
                "error_mm": e_mm,
                "lost": self.lost,
                "cycle_ms": cyc,
            }
        return out


def _xyt(q4: np.ndarray) -> np.ndarray:
    q4 = np.asarray(q4, float)
    return np.array([q4[0], q4[1], q4[3]])


def track(
    model: LoadedModel | str | Path,
    config: TrackConfig,
    *,
    progress: ProgressFn | None = None,
    on_step: Any = None,
    cancel: threading.Event | None = None,
    world: Any = None,
) -> TrackResult:
    """Track the turning object for ``config.duration_s`` simulated seconds.

    Parameters
    ----------
    model : LoadedModel or path
        Learned on a scene with a turntable (``socket``).
    config : TrackConfig
    progress : callable, optional
        :class:`Progress` events of stage ``"track"`` (every few frames).
    on_step : callable, optional
        Called with a :class:`TrackStep` every frame.
    cancel : threading.Event, optional
    world : rig.World, optional
        An existing world of the model's scene, owned by the calling thread
        (the GUI's); None = make one from the model's config and close it after.
        The world is reset to q = 0 with the turntable at rest first.

    Returns
    -------
    TrackResult
    """
    loaded = model if isinstance(model, LoadedModel) else load_model(model)
    # the compiled locate (seconds on a fresh numba cache) before the first frame, not in it
    loaded.model.warm_up()
    learn = loaded.config
    dofs = learn.dofs
    thr = float(
        config.lost_distance if config.lost_distance is not None else loaded.model.threshold
    )
    from .control import make_controller

    law = make_controller(config)
    n, dt = config.n_frames, config.frame_dt_s
    cols: dict[str, list[Any]] = {
        k: []
        for k in (
            "t",
            "des",
            "act",
            "ref",
            "est",
            "d",
            "lost",
            "err",
            "render",
            "locate",
            "control",
            "rejected",
        )
    }
    # the rig seed also makes the object's texture: it must be the learning seed
    cfg = rig_config(learn, noise=config.noise, noise_seed=config.seed)
    own = world is None
    if own:
        world = rig.World(cfg)
    # the robot and its camera through the device seam; the turntable, the
    # simulated clock and the true desired pose are the scene's (``world``)
    dev = SimulatedRig(world)
    try:
        world.turntable_speed_rad_s = 0.0
        world.set_turntable_angle(0.0)
        radius = turntable_radius_m(world)
        omega = config.speed_m_s / radius if radius > 0 else 0.0
        zero = np.zeros(4)
        dev.move_to(zero)
        dev.set_target(zero)
        world.turntable_speed_rad_s = omega
        law.reset(np.zeros(3))
        ref = np.zeros(3)
        pending: deque[tuple[float, np.ndarray | None, np.ndarray]] = deque()
        last_est = np.full(3, np.nan)
        t_start = float(world.time)
        stop_reason: str | None = None
        emit(progress, "track", 0, n)
        # one BLAS thread in the frame loop (see eigenspace.threads)
        with blas_threads(1):
            for k in range(n):
                check_cancel(cancel)
                t = float(world.time) - t_start
                c0 = time.perf_counter()
                image = dev.window()
                c1 = time.perf_counter()
                loc, frac = _locate(loaded.model, image, config.robust)
                c2 = time.perf_counter()
                hand = _xyt(dev.hand_q())  # the robot's own joint readings at capture
                d = float(loc.distance)
                lost = not in_learned_range(loc, learn.half_range, thr)
                z = None if lost else desired_from_relative(hand, _xyt(to_full_q(loc.q, dofs)))
                pending.append((t, z, hand))
                # the processing delay: act on the image captured delay_frames ago
                if len(pending) > config.delay_frames:
                    t_cap, z_cap, h_cap = pending.popleft()
                    if z_cap is None:
                        ref = law.hold(t)  # lost: hold, do not chase noise
                    else:
                        # the joints reach this reference by the next frame, where the
                        # error is measured: aim there (the predictive laws extrapolate)
                        ref = law.update(t_cap, z_cap, h_cap, t + dt)
                        last_est = z_cap
                    try:
                        dev.set_target(np.array([ref[0], ref[1], 0.0, ref[2]]))
                    except Unreachable as exc:
                        # the turntable carried the object out of the arm's reach: stop
                        # with what was recorded rather than lose the run
                        stop_reason = f"stopped at t = {t:.2f} s: {exc}"
                        break
                c3 = time.perf_counter()
                desired = _xyt(world.target_q())
                actual = _xyt(dev.hand_q())
                err = float(np.hypot(*(actual[:2] - desired[:2])))
                for key, val in (
                    ("t", t),
                    ("des", desired),
                    ("act", actual),
                    ("ref", ref.copy()),
                    ("est", last_est.copy()),
                    ("d", d),
                    ("lost", lost),
                    ("err", err),
                    ("render", c1 - c0),
                    ("locate", c2 - c1),
                    ("control", c3 - c2),
                    ("rejected", frac),
                ):
                    cols[key].append(val)
                if on_step is not None:
                    on_step(
                        TrackStep(
                            k,
                            t,
                            desired,
                            actual,
                            ref.copy(),
                            last_est.copy(),
                            d,
                            lost,
                            err,
                            c3 - c0,
                            image,
                            frac,
                        )
                    )
                if k % 10 == 9 or k == n - 1:
                    emit(progress, "track", k + 1, n)
                world.step(dt)
    finally:
        world.turntable_speed_rad_s = 0.0
        if own:
            world.close()
    return TrackResult(
        config=config,
        learn_config=learn,
        t_s=np.array(cols["t"]),
        desired=np.array(cols["des"]),
        actual=np.array(cols["act"]),
        reference=np.array(cols["ref"]),
        estimate=np.array(cols["est"]),
        distance=np.array(cols["d"]),
        lost=np.array(cols["lost"], dtype=bool),
        error_m=np.array(cols["err"]),
        render_s=np.array(cols["render"]),
        locate_s=np.array(cols["locate"]),
        control_s=np.array(cols["control"]),
        lost_threshold=thr,
        speed_rad_s=omega,
        stop_reason=stop_reason,
        speed_radius_m=radius,
        rejected_fraction=np.array(cols["rejected"], float) if config.robust else None,
    )
