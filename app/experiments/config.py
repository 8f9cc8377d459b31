"""Typed, frozen, validated configs of the experiments.

All fields are SI (metres, radians, seconds, hertz) unless the name says
otherwise.  A config is validated on construction and raises
:class:`~app.experiments.errors.ConfigError` naming the field.  ``to_dict`` /
``from_dict`` round-trip through JSON (model metadata, run folders).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from .errors import ConfigError

__all__ = [
    "DOF_NAMES",
    "Controller",
    "LearnConfig",
    "PositionConfig",
    "PositionMode",
    "TrackConfig",
    "config_from_dict",
    "config_to_dict",
]

DOF_NAMES = ("x", "y", "z", "theta")
PositionMode = Literal["single_shot", "closed_loop"]
Controller = Literal["pid", "alpha_beta", "kalman"]


def _check(cond: bool, name: str, value: object, allowed: str) -> None:
    if not cond:
        raise ConfigError(f"{name}={value!r} is invalid: {allowed}")


@dataclass(frozen=True)
class LearnConfig:
    """How to learn a model: scene, window, the displacement grid and the eigenspace.

    Attributes
    ----------
    scene : str
        One of ``rig.SCENES`` ("pcb", "hole-slot", "socket").
    dofs : tuple of str
        Learned DOFs, a subset of ("x", "y", "z", "theta") in that order.
    half_range : tuple of float
        Half-width of the learned box per DOF: metres for x/y/z, radians for
        theta (the paper's 2 cm x 2 cm is ``(0.01, 0.01)``).
    grid : tuple of int
        Samples per DOF, R_l (>= 3 for a quadratic B-spline), M = prod(grid).
    window_px : int
        Side of the square fixed window [px].
    dims : int
        Eigenspace dimension K.
    seed : int
        Sensor-noise seed of the acquisition.
    noise : bool
        Sensor noise on (the paper's conditions).
    supersample : int or None
        Render supersampling factor; None = the rig's default.
    prefilter : {"gaussian", "highpass"} or None
        Image prefilter passed to ``eigenspace.fit`` (None = none).
    prefilter_sigma_px : float
        Its Gaussian standard deviation [px].
    density : int or None
        Manifold resampling density per DOF passed to ``eigenspace.fit``.
    mesh_path, texture_path : str or None
        A user object (mesh, optional texture) instead of the scene's own.
    workers : int or None
        Acquisition processes (None = the rig's default).
    threshold_images : int
        Held-out renders at seeded random displacements inside the box (not
        learning images) from which the out-of-range threshold on d is set:
        1.5 x the largest d among them (``eigenspace.calibrate_threshold_from_images``).
        0 keeps ``eigenspace.fit``'s spacing heuristic (half a learning step);
        otherwise >= 10.  The scene defaults use 30.
    auto_exposure : bool
        The rig's per-frame auto-exposure (``rig.RigConfig.auto_exposure``) while
        learning and in every world made for this model: a brighter or dimmer
        light changes the exposure instead of clipping the 8-bit sensor.  Off by
        default, in the scene defaults too (the paper's fixed exposure; see
        ``learn.SCENE_AUTO_EXPOSURE``).
    """

    scene: str = "pcb"
    dofs: tuple[str, ...] = ("x", "y")
    half_range: tuple[float, ...] = (0.01, 0.01)
    grid: tuple[int, ...] = (21, 21)
    window_px: int = 128
    dims: int = 15
    seed: int = 0
    noise: bool = True
    supersample: int | None = None
    prefilter: Literal["gaussian", "highpass"] | None = None
    prefilter_sigma_px: float = 1.0
    density: int | None = None
    mesh_path: str | None = None
    texture_path: str | None = None
    workers: int | None = None
    threshold_images: int = 0
    auto_exposure: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "dofs", tuple(self.dofs))
        object.__setattr__(self, "half_range", tuple(float(v) for v in self.half_range))
        object.__setattr__(self, "grid", tuple(int(v) for v in self.grid))
        _check(
            isinstance(self.scene, str) and bool(self.scene), "scene", self.scene, "a scene name"
        )
        _check(len(self.dofs) >= 1, "dofs", self.dofs, "at least one of x, y, z, theta")
        for d in self.dofs:
            _check(d in DOF_NAMES, "dofs", self.dofs, "each one of x, y, z, theta")
        _check(len(set(self.dofs)) == len(self.dofs), "dofs", self.dofs, "no repeats")
        _check(
            list(self.dofs) == sorted(self.dofs, key=DOF_NAMES.index),
            "dofs",
            self.dofs,
            "in the order x, y, z, theta",
        )
        n = len(self.dofs)
        _check(
            len(self.half_range) == n, "half_range", self.half_range, f"{n} values (one per dof)"
        )
        _check(len(self.grid) == n, "grid", self.grid, f"{n} values (one per dof)")
        for d, h in zip(self.dofs, self.half_range, strict=True):
            limit = math.radians(90) if d == "theta" else 0.1
            _check(
                math.isfinite(h) and 0 < h <= limit,
                "half_range",
                self.half_range,
                f"{d} half-range must be in (0, {'90 deg' if d == 'theta' else '10 cm'}]",
            )
        for g in self.grid:
            _check(3 <= g <= 129, "grid", self.grid, "3..129 samples per dof")
        _check(math.prod(self.grid) <= 70_000, "grid", self.grid, "at most 70000 images in all")
        _check(16 <= self.window_px <= 512, "window_px", self.window_px, "16..512 pixels")
        _check(1 <= self.dims <= 64, "dims", self.dims, "1..64")
        _check(
            self.dims < math.prod(self.grid),
            "dims",
            self.dims,
            f"fewer than the {math.prod(self.grid)} learning images",
        )
        _check(self.workers is None or self.workers >= 1, "workers", self.workers, ">= 1")
        _check(
            self.supersample is None or 1 <= self.supersample <= 8,
            "supersample",
            self.supersample,
            "1..8",
        )
        _check(self.density is None or self.density >= 2, "density", self.density, ">= 2")
        _check(
            self.prefilter in (None, "gaussian", "highpass"),
            "prefilter",
            self.prefilter,
            "none, gaussian or highpass",
        )
        _check(self.prefilter_sigma_px > 0, "prefilter_sigma_px", self.prefilter_sigma_px, "> 0")
        _check(
            self.threshold_images == 0 or 10 <= self.threshold_images <= 1000,
            "threshold_images",
            self.threshold_images,
            "0 (spacing heuristic) or 10..1000 held-out renders",
        )

    @property
    def n_images(self) -> int:
        """M = prod(grid), the number of learning images."""
        return math.prod(self.grid)


@dataclass(frozen=True)
class PositionConfig:
    """Positioning trials (the paper's "Positioning Experiments").

    Attributes
    ----------
    trials : int
        Number of random displacements (1000 in the paper).
    seed : int
        Seed of the displacements (the sensor noise is the rig's, seeded by the
        learning seed and the pose).
    mode : {"single_shot", "closed_loop"}
        One estimate and one move (the paper), or repeat until the estimate is
        below the tolerance or ``max_iterations`` moves were made.
    max_iterations : int
        Moves allowed in closed loop.
    tolerance_m, tolerance_rad : float
        Closed loop stops once |estimate| (x-y norm, and |theta|) is below these.
    range_fraction : float
        Displacements are drawn uniformly from this fraction of the learned box.
    noise : bool
        Sensor noise on.
    repeatability_m : float
        Robot repeatability (std of the move error) passed to the rig.
    workers : int or None
        Worker processes, each with its own ``rig.World`` and the model loaded
        from file; None = all cores, 1 = in this thread.
    robust : bool
        Locate with the occlusion-tolerant ``model.locate_robust`` (slower);
        an untrusted result counts as out of range and is never acted on.
    """

    trials: int = 1000
    seed: int = 0
    mode: PositionMode = "single_shot"
    max_iterations: int = 5
    tolerance_m: float = 2e-6
    tolerance_rad: float = math.radians(0.002)
    range_fraction: float = 1.0
    noise: bool = True
    repeatability_m: float = 0.0
    workers: int | None = None
    robust: bool = False

    def __post_init__(self) -> None:
        _check(isinstance(self.robust, bool), "robust", self.robust, "true or false")
        _check(1 <= self.trials <= 1_000_000, "trials", self.trials, "1..1000000")
        _check(self.mode in get_args(PositionMode), "mode", self.mode, "single_shot or closed_loop")
        _check(1 <= self.max_iterations <= 100, "max_iterations", self.max_iterations, "1..100")
        _check(self.tolerance_m >= 0, "tolerance_m", self.tolerance_m, ">= 0")
        _check(self.tolerance_rad >= 0, "tolerance_rad", self.tolerance_rad, ">= 0")
        _check(0 < self.range_fraction <= 1.5, "range_fraction", self.range_fraction, "(0, 1.5]")
        _check(self.repeatability_m >= 0, "repeatability_m", self.repeatability_m, ">= 0")
        _check(self.workers is None or self.workers >= 1, "workers", self.workers, ">= 1")


@dataclass(frozen=True)
class TrackConfig:
    """Tracking the object on the turntable (the paper's "Visual Tracking", Fig. 7).

    Attributes
    ----------
    speed_m_s : float
        Linear speed of the object's desired pose on its circle [m/s].
    duration_s : float
        Simulated duration [s].
    frame_rate_hz : float
        Simulated camera frame rate [Hz].
    delay_frames : int
        Processing delay: an image captured at frame k acts at frame k + delay (>= 1).
    controller : {"pid", "alpha_beta", "kalman"}
        Control law that turns the delayed estimates into the robot's reference.
    kp, ki, kd : float
        PID gains on the measured pose error (dimensionless, per frame).
    alpha, beta : float
        alpha-beta filter gains (predictive law).
    process_noise, measurement_noise_m : float
        Kalman filter: white-acceleration spectral density [m^2/s^3] and
        measurement std [m] (theta uses the same values in rad).
    lead_s : float
        Extra prediction horizon for the joints' lag [s] (predictive laws), on
        top of the processing delay and the one frame until the joints arrive.
    lost_distance : float or None
        d above which a frame counts as lost and the robot holds; None = the
        model's own in-range threshold.
    settle_s : float
        Start-up time excluded from the reported error statistics [s] (the
        predictive laws need a few frames to learn the velocity); the full
        series is still recorded and ``rms_distance_error_mm_all`` covers it.
        At most half of ``duration_s`` is excluded.
    noise : bool
        Sensor noise on.
    seed : int
        Reserved (the rig's noise is seeded by the learning seed and the pose).
    joint_max_speed_m_s : float or None
        Not used by the engine (the rig's joints have their own finite speed);
        recorded for the run's documentation when given.
    robust : bool
        Locate with the occlusion-tolerant ``model.locate_robust`` (slower);
        an untrusted result is a lost frame (the robot holds).
    """

    speed_m_s: float = 0.05
    duration_s: float = 10.0
    frame_rate_hz: float = 30.0
    delay_frames: int = 1
    controller: Controller = "kalman"
    kp: float = 1.0
    ki: float = 0.0
    kd: float = 0.0
    alpha: float = 0.7
    beta: float = 0.3
    process_noise: float = 1e-3
    measurement_noise_m: float = 1e-4
    lead_s: float = 0.0
    lost_distance: float | None = None
    settle_s: float = 1.0
    noise: bool = True
    seed: int = 0
    joint_max_speed_m_s: float | None = field(default=None, repr=False)
    robust: bool = False

    def __post_init__(self) -> None:
        _check(isinstance(self.robust, bool), "robust", self.robust, "true or false")
        _check(0 <= self.speed_m_s <= 1.0, "speed_m_s", self.speed_m_s, "0..1 m/s")
        _check(0 < self.duration_s <= 3600, "duration_s", self.duration_s, "(0, 3600] s")
        _check(1 <= self.frame_rate_hz <= 1000, "frame_rate_hz", self.frame_rate_hz, "1..1000 Hz")
        _check(1 <= self.delay_frames <= 30, "delay_frames", self.delay_frames, "1..30 frames")
        _check(
            self.controller in get_args(Controller),
            "controller",
            self.controller,
            "one of pid, alpha_beta, kalman",
        )
        _check(0 < self.alpha <= 1, "alpha", self.alpha, "(0, 1]")
        _check(0 <= self.beta <= 2, "beta", self.beta, "[0, 2]")
        _check(self.process_noise > 0, "process_noise", self.process_noise, "> 0")
        _check(self.measurement_noise_m > 0, "measurement_noise_m", self.measurement_noise_m, "> 0")
        _check(0 <= self.lead_s <= 1, "lead_s", self.lead_s, "0..1 s")
        _check(0 <= self.settle_s <= 60, "settle_s", self.settle_s, "0..60 s")
        _check(
            self.lost_distance is None or self.lost_distance > 0,
            "lost_distance",
            self.lost_distance,
            "> 0",
        )

    @property
    def frame_dt_s(self) -> float:
        """Time between camera frames [s]."""
        return 1.0 / self.frame_rate_hz

    @property
    def effective_settle_s(self) -> float:
        """``settle_s`` capped at half the duration."""
        return min(self.settle_s, 0.5 * self.duration_s)

    @property
    def n_frames(self) -> int:
        """Number of camera frames in ``duration_s``."""
        return max(1, round(self.duration_s * self.frame_rate_hz))


_CONFIGS: dict[str, type] = {
    "LearnConfig": LearnConfig,
    "PositionConfig": PositionConfig,
    "TrackConfig": TrackConfig,
}


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON-able dict of a config, with its type under ``"type"``."""
    out: dict[str, Any] = {"type": type(config).__name__}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def config_from_dict(data: Mapping[str, Any], cls: type | None = None) -> Any:
    """Inverse of :func:`config_to_dict`; unknown keys raise :class:`ConfigError`."""
    data = dict(data)
    name = data.pop("type", None)
    if cls is None:
        if name not in _CONFIGS:
            raise ConfigError(f"unknown config type {name!r}")
        cls = _CONFIGS[name]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{cls.__name__} has no field(s) {', '.join(unknown)}")
    for k, v in list(data.items()):
        if isinstance(v, list):
            data[k] = tuple(v)
    return cls(**data)
