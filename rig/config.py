"""Typed configuration of the rig and the paper's per-scene defaults."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from .displacement import ALL_DOF_NAMES

__all__ = [
    "AUTO_EXPOSURE_LIMITS",
    "DOF_NAMES",
    "ROBOTS",
    "SCENES",
    "Cancelled",
    "RigConfig",
    "SceneDefaults",
    "scene_defaults",
]

SCENES: tuple[str, ...] = ("pcb", "hole-slot", "socket")
SceneName = Literal["pcb", "hole-slot", "socket", "mesh"]
RobotName = Literal["scara", "arm6"]
ROBOTS: tuple[str, ...] = ("scara", "arm6")
# every displacement name either robot knows; the SCARA has the first four
DOF_NAMES = ALL_DOF_NAMES

DEFAULT_SUPERSAMPLE = 2  # chosen by `python -m rig.bench` (supersampling table)
AUTO_EXPOSURE_LIMITS = (1.0 / 32.0, 32.0)  # exposure multipliers the camera can set


class Cancelled(Exception):
    """An acquisition was cancelled through its ``cancel`` event."""


@dataclass(frozen=True)
class SceneDefaults:
    """The paper's learning set-up for a scene.

    ``half_range`` is per dof, in metres (x, y, z) or radians (theta); the grid
    has ``grid`` samples per dof spanning [-half_range, +half_range].
    """

    name: str
    dofs: tuple[str, ...]
    half_range: tuple[float, ...]
    grid: int
    window_px: int
    dims: int


_DEFAULTS = {
    "pcb": SceneDefaults("pcb", ("x", "y"), (0.01, 0.01), 21, 128, 15),
    "hole-slot": SceneDefaults(
        "hole-slot", ("x", "y", "theta"), (0.01, 0.01, float(np.radians(10))), 11, 128, 10
    ),
    "socket": SceneDefaults(
        "socket", ("x", "y", "theta"), (0.01, 0.01, float(np.radians(10))), 13, 96, 10
    ),
    "mesh": SceneDefaults(
        "mesh", ("x", "y", "theta"), (0.01, 0.01, float(np.radians(10))), 11, 128, 10
    ),
}


def scene_defaults(name: str) -> SceneDefaults:
    """The paper's defaults for scene ``name`` (one of :data:`SCENES`, or ``"mesh"``)."""
    try:
        return _DEFAULTS[name]
    except KeyError:
        raise ValueError(
            f"unknown scene {name!r}; choose one of {', '.join(SCENES)} or 'mesh'"
        ) from None


@dataclass(frozen=True)
class RigConfig:
    """Everything that defines a rig; two equal configs give bit-identical images.

    Parameters
    ----------
    scene : the object ("pcb", "hole-slot", "socket"; "mesh" for a user mesh,
        implied by ``mesh_path``).
    robot : the arm carrying the camera: "scara" (x, y, z, theta) or "arm6", a
        six-axis arm (x, y, z, theta, rx, ry, rz); the same hand, camera and light.
    seed : seeds the object's procedural texture/geometry and the sensor noise.
    window_px : side of the square camera window [px] (paper: 128 or 96).
    window_centers_px : several windows of ``window_px`` (the paper's footnote 1): their
        centres (u, v) [px] in the full 512 x 384 sensor image; the window image is
        their contents stacked top to bottom, (n * window_px, window_px).  None: one
        window at the principal point.
    supersample : render factor per axis; pixels are area-averaged down.
    texture_scale : the pcb's board texture resampled (cubic) by this factor before it is
        loaded: the same picture at another texel pitch.  TinyRenderer samples textures
        nearest-texel, and at 1 the render samples fall 3.2 texels apart at q = 0 (1.6 at
        supersample 4), so their rounding errors take only 5 phases and add up to a
        staircase in the pose (period 0.2 texel, 8 um); a pitch incommensurate with the
        samples (1.37: 125 phases) spreads them.  1 for the other scenes.
    texture_prefilter_px : a Gaussian low-pass of the scene's texture image before it is
        loaded, its standard deviation in window pixels on the object at q = 0 (a pixel is
        ``camera.PIXEL_FOOTPRINT``, 0.25 mm; 0: none): a lens's blur, as a mipmap
        prefilters for its footprint; in window pixels, not render samples, so that
        learning at another ``supersample`` sees the same world.  The built-in scenes
        only.  It does not make the window smoother in the pose below a pixel: a
        nearest-texel lookup I(round(u)) departs from I(u) by about grad I . (round(u) - u),
        and the pose's signal is grad I . du/dq, so a low-pass lowers both alike; the
        rounding is a position error (up to half a texel, 20 um on the pcb) that only
        finer texels (``texture_scale`` > 1) or sample phases that do not repeat
        (``texture_scale``, ``supersample`` 3) average away.  Measured on the arm's
        256 px window (results/render-smoothness-arm6-prefilter.json): 0.5 px leaves the
        line roughness as it was and raises the departure from a quadratic in a
        0.015 x box along the weak x - ry diagonal (35 -> 49 um).
    noise : add shot + read noise (seeded by ``noise_seed``, or ``seed``, and the pose).
    temporal_noise : also seed the noise by a frame counter, so a still hand sees fresh
        noise every frame (still reproducible for the same sequence of calls); default
        off: the same pose and seed give the same image bit for bit.
    gain : global illumination gain: multiplies the radiance reaching the sensor
        (a brighter or dimmer hand light and room).
    exposure : manual camera exposure multiplier (exposure time x analogue gain) on
        the signal before clipping, noise and 8-bit quantisation (1 = nominal).  With
        ``auto_exposure`` it is an exposure compensation on the metered exposure.
    auto_exposure : meter every frame: the exposure is chosen from the window's own
        pre-noise signal so that its ``auto_exposure_percentile``-th percentile lands
        at grey level ``auto_exposure_target`` (fraction of 255), clamped to
        ``AUTO_EXPOSURE_LIMITS``; then noise and quantisation as usual.  Deterministic
        (a function of the frame), so equal configs still give equal images.
    auto_exposure_target : metered grey level, fraction of full scale in (0, 1].
    auto_exposure_percentile : metered percentile of the window, in (0, 100].
    auto_exposure_step_ev : the camera's exposure step [stops] (1/3 EV, as common
        cameras; 0 = continuous).  Metered levels land within 2^(step/2) of the target.
    ambient : ambient light coefficient (the hand light dominates).
    falloff : inverse-square brightness fall-off of the hand light across the image.
    mesh_path, texture_path : user object (any mesh trimesh reads) and optional image.
    mesh_scale : factor from the mesh file's units to metres (0.001 for mm files).
    on_turntable : a user mesh stands on the turntable, where the socket stands (to track it).
    repeatability_m : Adept-class positioning repeatability; each commanded pose is
        reached with a seeded error uniform in +-repeatability_m per axis (0 = exact).
    full_image_scale : resolution of ``capture().rgb`` relative to the 512 x 384 sensor.
    light_tilt_deg : perturbation: the hand light's direction rotated by this angle [deg]
        about the horizontal axis perpendicular to it (a light mounted off its design).
    empty : perturbation: no object (the window sees the bare table).
    noise_seed : seeds the sensor noise independently of the object (``seed``);
        None uses ``seed`` (the images of older versions, bit for bit).
    """

    scene: SceneName = "pcb"
    seed: int = 0
    robot: RobotName = "scara"
    window_px: int = 128
    window_centers_px: tuple[tuple[float, float], ...] | None = None
    supersample: int = DEFAULT_SUPERSAMPLE
    texture_scale: float = 1.0
    texture_prefilter_px: float = 0.0
    noise: bool = True
    temporal_noise: bool = False
    gain: float = 1.0
    ambient: float | None = None
    falloff: bool = True
    mesh_path: str | Path | None = None
    texture_path: str | Path | None = None
    mesh_scale: float = 1.0
    on_turntable: bool = False
    repeatability_m: float = 0.0
    full_image_scale: float = 0.5
    light_tilt_deg: float = 0.0
    empty: bool = False
    exposure: float = 1.0
    auto_exposure: bool = False
    auto_exposure_target: float = 0.7
    auto_exposure_percentile: float = 99.0
    auto_exposure_step_ev: float = 1.0 / 3.0
    noise_seed: int | None = None

    @property
    def window_shape(self) -> tuple[int, int]:
        """(H, W) of :meth:`World.window`: the windows stacked top to bottom."""
        n = 1 if self.window_centers_px is None else len(self.window_centers_px)
        return (n * self.window_px, self.window_px)

    def __post_init__(self) -> None:
        if self.mesh_path is not None:
            if self.scene not in ("pcb", "mesh"):
                raise ValueError(f"mesh_path is set, so scene must be 'mesh', not {self.scene!r}")
            object.__setattr__(self, "scene", "mesh")
        if self.scene not in (*SCENES, "mesh"):
            raise ValueError(f"unknown scene {self.scene!r}; choose one of {', '.join(SCENES)}")
        if self.robot not in ROBOTS:
            raise ValueError(f"unknown robot {self.robot!r}; choose one of {', '.join(ROBOTS)}")
        if self.scene == "mesh" and self.mesh_path is None:
            raise ValueError("scene 'mesh' needs mesh_path")
        if self.on_turntable and self.mesh_path is None:
            raise ValueError("on_turntable only applies to a user mesh (set mesh_path)")
        if self.texture_path is not None and self.mesh_path is None:
            raise ValueError("texture_path only applies to a user mesh (set mesh_path)")
        if not isinstance(self.window_px, int | np.integer) or not 8 <= self.window_px <= 384:
            raise ValueError(f"window_px must be an integer in 8..384, got {self.window_px!r}")
        if self.window_centers_px is not None:
            from .camera import window_geometry

            centres = tuple((float(u), float(v)) for u, v in self.window_centers_px)
            if not 1 <= len(centres) <= 16:
                raise ValueError(f"window_centers_px needs 1..16 centres, got {len(centres)}")
            for ctr in centres:
                window_geometry(ctr, int(self.window_px), 1)  # raises if it leaves the sensor
            object.__setattr__(self, "window_centers_px", centres)
        if not isinstance(self.supersample, int | np.integer) or not 1 <= self.supersample <= 8:
            raise ValueError(f"supersample must be an integer in 1..8, got {self.supersample!r}")
        if not (np.isfinite(self.texture_scale) and 0.5 <= self.texture_scale <= 2.0):
            raise ValueError(f"texture_scale must be in [0.5, 2], got {self.texture_scale!r}")
        if self.texture_scale != 1.0 and self.scene != "pcb":
            raise ValueError(f"texture_scale applies to the pcb only, not {self.scene!r}")
        if not (np.isfinite(self.texture_prefilter_px) and 0.0 <= self.texture_prefilter_px <= 4.0):
            raise ValueError(
                f"texture_prefilter_px must be in [0, 4] px, got {self.texture_prefilter_px!r}"
            )
        if self.texture_prefilter_px and self.scene == "mesh":
            raise ValueError("texture_prefilter_px applies to the built-in scenes, not a user mesh")
        if not (np.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"gain must be positive, got {self.gain!r}")
        if self.ambient is not None and not 0.0 <= self.ambient <= 1.0:
            raise ValueError(f"ambient must be in [0, 1], got {self.ambient!r}")
        if not (np.isfinite(self.repeatability_m) and 0.0 <= self.repeatability_m <= 1e-3):
            raise ValueError(
                f"repeatability_m must be in [0, 1e-3] m, got {self.repeatability_m!r}"
            )
        if not (np.isfinite(self.mesh_scale) and self.mesh_scale > 0):
            raise ValueError(f"mesh_scale must be positive, got {self.mesh_scale!r}")
        if not 0.1 <= self.full_image_scale <= 2.0:
            raise ValueError(f"full_image_scale must be in [0.1, 2], got {self.full_image_scale!r}")
        if not (np.isfinite(self.light_tilt_deg) and abs(self.light_tilt_deg) <= 90.0):
            raise ValueError(f"light_tilt_deg must be in [-90, 90], got {self.light_tilt_deg!r}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.noise_seed is not None and (
            isinstance(self.noise_seed, bool)
            or int(self.noise_seed) != self.noise_seed
            or self.noise_seed < 0
        ):
            raise ValueError(
                f"noise_seed must be None or a non-negative integer, got {self.noise_seed!r}"
            )
        lo, hi = AUTO_EXPOSURE_LIMITS
        if not (np.isfinite(self.exposure) and lo <= self.exposure <= hi):
            raise ValueError(f"exposure must be in [{lo:g}, {hi:g}], got {self.exposure!r}")
        if not isinstance(self.auto_exposure, bool | np.bool_):
            raise ValueError(f"auto_exposure must be True or False, got {self.auto_exposure!r}")
        if not (np.isfinite(self.auto_exposure_target) and 0.0 < self.auto_exposure_target <= 1.0):
            raise ValueError(
                f"auto_exposure_target must be in (0, 1], got {self.auto_exposure_target!r}"
            )
        if not (
            np.isfinite(self.auto_exposure_step_ev) and 0.0 <= self.auto_exposure_step_ev <= 2.0
        ):
            raise ValueError(
                f"auto_exposure_step_ev must be in [0, 2] stops, got {self.auto_exposure_step_ev!r}"
            )
        if not (
            np.isfinite(self.auto_exposure_percentile)
            and 0.0 < self.auto_exposure_percentile <= 100.0
        ):
            raise ValueError(
                "auto_exposure_percentile must be in (0, 100], "
                f"got {self.auto_exposure_percentile!r}"
            )
