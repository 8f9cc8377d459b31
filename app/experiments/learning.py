"""Learning: grid of displacements -> images -> eigenspace model (the paper's "Learning").

The robot is moved through a grid of displacements around the desired pose
(per-DOF half-ranges and sample counts, M = prod R_l images, eq. 3), the fixed
window is acquired at each, and ``eigenspace.fit`` computes the eigenspace
(eq. 4-10) and the quadratic B-spline manifold (eq. 11-12).  The model file
carries the :class:`LearnConfig` that made it in its metadata, so positioning
and tracking can rebuild the same world.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import eigenspace
import rig
from app.devices import Camera, Robot, Unreachable
from eigenspace.learnability import Learnability, learnability
from eigenspace.uncertainty import calibrate_covariance

from .config import ANGLE_DOFS, LearnConfig, config_from_dict, config_to_dict
from .errors import ConfigError, ExperimentError, LearnabilityError, ModelMismatch
from .events import Cancelled, ProgressFn, check_cancel, emit

__all__ = [
    "LearnResult",
    "LoadedModel",
    "acquire_held_out",
    "acquire_images",
    "acquire_learning_sets",
    "acquire_through",
    "calibrate_on_held_out",
    "fit_images",
    "grid_axes",
    "grid_points",
    "held_out_points",
    "learn",
    "learn_config_for_scene",
    "learnability_of",
    "learning_points",
    "load_model",
    "rig_config",
    "to_full_q",
    "user_object_appearance",
]

METADATA_KEY = "eigenservo_learn_config"
DOF_INDEX = {name: i for i, name in enumerate(rig.DOF_NAMES)}


#: The prefilter of every scene's default config (``eigenservo learn``, scripted
#: runs): a 1 px Gaussian.  The rig's textures are sharper than the paper's optics;
#: unfiltered, the manifold interpolates the learning steps less well and the
#: spacing-calibrated out-of-range threshold flags in-range images.  PCB 16 x 16,
#: 200 single-shot trials (``eigenservo learn --scene pcb --grid 16,16`` then
#: ``eigenservo position --trials 200``): 50 flagged, 0.148 mm mean without;
#: see the README for the figures with it.  ``prefilter="none"`` turns it off.
SCENE_PREFILTER: dict[str, Any] = {"prefilter": "gaussian", "prefilter_sigma_px": 1.0}
#: Held-out renders that set the out-of-range threshold in the scene defaults
#: (``LearnConfig.threshold_images``).
SCENE_THRESHOLD_IMAGES = 30
#: The scene defaults meter the exposure every frame (the rig's auto-exposure):
#: it keeps the error within 1% from illumination gain x0.25 to x4 instead of
#: clipping the 8-bit sensor, at the same accuracy under the nominal light
#: (``docs/robustness.md``).  It lifts an empty table's dim, uniform window to
#: mid-grey, which d of eq. (15) alone does not tell from the socket's faint face;
#: the ordinary locate's residual test (``EigenspaceModel.residual_range``,
#: calibrated on the held-out renders) flags it.  ``auto_exposure=False``
#: (``--no-auto-exposure``) keeps the paper's fixed exposure.
SCENE_AUTO_EXPOSURE = True
THRESHOLD_MARGIN = 1.5  # threshold = margin x the largest held-out d
#: A scattered model's box tolerance (held-out views up to its box's faces) is this many
#: times the largest overshoot among them, not THRESHOLD_MARGIN: the overshoot's tail
#: is long.  On the six-axis arm's coarse model (1000 held-out renders, largest overshoot
#: 0.42 learning steps) 2 of 400 in-box starts at seed 1, apart from the reported seed 0,
#: overshot by 0.637 and 0.647 (1.53 x) and were called out of range at 1.5 x; none of the
#: 400 at seed 3.
BOX_TOLERANCE_MARGIN = 2.0


def learn_config_for_scene(scene: str, **overrides: Any) -> LearnConfig:
    """A :class:`LearnConfig` with the scene's defaults (``rig.scene_defaults``), then overrides.

    The defaults include :data:`SCENE_PREFILTER` (a 1 px Gaussian prefilter;
    ``prefilter="none"`` (or ``"None"``) asks for no prefilter) and
    :data:`SCENE_THRESHOLD_IMAGES` held-out renders for the out-of-range threshold
    (``threshold_images=0``: the spacing heuristic).  Overrides that
    are None keep the default.  ``scene="mesh"`` (a user object) needs
    ``mesh_path`` in the overrides.
    """
    if scene not in rig.SCENES and not (scene == "mesh" and overrides.get("mesh_path")):
        raise ConfigError(f"unknown scene {scene!r} (choose one of {', '.join(rig.SCENES)})")
    d = rig.scene_defaults(scene)
    dofs = tuple(d.dofs)
    grid: Any = d.grid  # an int (same count per dof) or one count per dof
    grid_t = (
        (int(grid),) * len(dofs) if isinstance(grid, int | np.integer) else tuple(map(int, grid))
    )
    base: dict[str, Any] = {
        "scene": scene,
        "dofs": dofs,
        "half_range": tuple(float(h) for h in d.half_range),
        "grid": grid_t,
        "window_px": int(d.window_px),
        "dims": int(d.dims),
        "threshold_images": SCENE_THRESHOLD_IMAGES,
        "auto_exposure": SCENE_AUTO_EXPOSURE,
        **SCENE_PREFILTER,
    }
    base.update({k: v for k, v in overrides.items() if v is not None})
    if isinstance(base["prefilter"], str) and base["prefilter"].strip().lower() == "none":
        base["prefilter"] = None
    return LearnConfig(**base)


def rig_config(
    config: LearnConfig,
    *,
    seed: int | None = None,
    noise: bool | None = None,
    repeatability_m: float = 0.0,
    noise_seed: int | None = None,
) -> rig.RigConfig:
    """The ``rig.RigConfig`` of the world a model was (or will be) learned in.

    ``seed`` should stay the learning seed: the rig uses it for the object's
    procedural texture as well as for the sensor noise.  ``noise_seed`` seeds
    the sensor noise alone (None: ``seed``'s noise).
    """
    kwargs: dict[str, Any] = {
        "scene": config.scene,
        "robot": config.robot,
        "seed": config.seed if seed is None else seed,
        "window_px": config.render_window_px,
        "noise": config.noise if noise is None else noise,
        "mesh_path": config.mesh_path,
        "texture_path": config.texture_path,
        "mesh_scale": config.mesh_scale,
        "on_turntable": config.turntable,
        "window_centers_px": config.window_centers_px,
        "repeatability_m": repeatability_m,
        "auto_exposure": config.auto_exposure,
        "noise_seed": noise_seed,
    }
    if config.supersample is not None:
        kwargs["supersample"] = config.supersample
    if config.texture_scale != 1.0:
        kwargs["texture_scale"] = config.texture_scale
    if config.texture_prefilter_px:
        kwargs["texture_prefilter_px"] = config.texture_prefilter_px
    return rig.RigConfig(**kwargs)


def user_object_appearance(config: LearnConfig) -> str | None:
    """For a user mesh: read it, check the window sees only the object, say what it looks like.

    Returns the appearance line (which texture or colours the renderer uses), or
    None when ``config`` is not a user mesh.  Raises FileNotFoundError / ValueError
    (bad mesh, missing or unreadable texture, object smaller than the window) before
    anything is rendered or written.
    """
    if config.mesh_path is None:
        return None
    obj = rig.load_user_object(config.mesh_path, config.texture_path, config.mesh_scale)
    rig.check_window_on_object(obj, config.window_px)
    return obj.appearance


def _check_windows_resolved(config: LearnConfig) -> None:
    if config.windows > 1 and config.window_centers_px is None:
        raise ConfigError(
            "windows > 1 needs the window centres: pass the config through "
            "app.experiments.windows.with_windows first (learn() does)"
        )


def _describe_box(config: LearnConfig) -> str:
    parts = [
        f"{d} +-{np.degrees(h):g} deg" if d in ANGLE_DOFS else f"{d} +-{h * 1e3:g} mm"
        for d, h in zip(config.dofs, config.half_range, strict=True)
    ]
    return ", ".join(parts)


def grid_axes(config: LearnConfig) -> tuple[np.ndarray, ...]:
    """Learning samples per DOF, ``linspace(-h, h, R_l)`` (m or rad)."""
    return tuple(np.linspace(-h, h, n) for h, n in zip(config.half_range, config.grid, strict=True))


def grid_points(config: LearnConfig) -> np.ndarray:
    """All learning displacements, shape (M, m), C order over the axes (last DOF fastest)."""
    axes = grid_axes(config)
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in mesh], axis=1)


def learning_points(config: LearnConfig) -> np.ndarray:
    """The learning displacements, shape (M, m) (m or rad).

    The grid (:func:`grid_points`), or with ``sampling="sobol"`` ``samples``
    scrambled Sobol points over the box seeded by the learning seed, q = 0 first
    (``eigenspace.sobol_poses``).
    """
    if config.scattered:
        assert config.samples is not None
        if config.box_axes is not None:
            u = eigenspace.sobol_poses(config.samples, [1.0] * len(config.dofs), seed=config.seed)
            return u @ box_matrix(config).T
        return eigenspace.sobol_poses(config.samples, config.half_range, seed=config.seed)
    return grid_points(config)


def box_matrix(config: LearnConfig) -> np.ndarray:
    """B (m, m) of the learned box {B u : u in [-1, 1]^m}: ``box_axes``, or diag(half_range)."""
    m = len(config.dofs)
    if config.box_axes is None:
        return np.diag(np.asarray(config.half_range, dtype=float))
    return np.asarray(config.box_axes, dtype=float).reshape(m, m)


def to_full_q(q: np.ndarray, dofs: tuple[str, ...]) -> np.ndarray:
    """Embed (..., m) displacements over ``dofs`` into (..., 4) = (x, y, z, theta), or
    (..., 7) over all of ``rig.DOF_NAMES`` when ``dofs`` has rx, ry or rz (the arm's)."""
    q = np.asarray(q, dtype=float)
    width = 4 if all(DOF_INDEX[d] < 4 for d in dofs) else len(rig.DOF_NAMES)
    out = np.zeros((*q.shape[:-1], width))
    for j, d in enumerate(dofs):
        out[..., DOF_INDEX[d]] = q[..., j]
    return out


def held_out_points(config: LearnConfig) -> np.ndarray:
    """Displacements of the held-out threshold renders, shape (threshold_images, m).

    Seeded by the learning seed (a stream distinct from the positioning trials'
    ``default_rng([seed, i])``), uniform in ``held_out_fraction`` of the box (default
    90 %: an estimate on the box edge is out of range by the box test anyway).
    """
    rng = np.random.default_rng([config.seed, 1, 0x7E57])
    if config.box_axes is not None:
        u = rng.uniform(-1.0, 1.0, (config.threshold_images, len(config.dofs)))
        return (u * config.held_out_fraction) @ box_matrix(config).T
    half = np.asarray(config.half_range) * config.held_out_fraction
    return rng.uniform(-1.0, 1.0, (config.threshold_images, len(config.dofs))) * half


def face_points(config: LearnConfig) -> np.ndarray:
    """Displacements of the held-out renders on the box's faces, shape (threshold_images, m).

    For the face test (``EigenspaceModel.face_threshold``,
    :func:`eigenspace.face_displacements`); seeded by the learning seed, a stream
    distinct from :func:`held_out_points`'.
    """
    rng = np.random.default_rng([config.seed, 1, 0xFACE])
    if config.box_axes is not None:
        # a box along other axes (a shaped cascade stage): the faces of {B u : |u| <= 1}
        m = len(config.dofs)
        u = eigenspace.face_displacements([1.0] * m, config.threshold_images, rng)
        return u @ box_matrix(config).T
    return eigenspace.face_displacements(config.half_range, config.threshold_images, rng)


def acquire_faces(config: LearnConfig, *, cancel: threading.Event | None = None) -> np.ndarray:
    """Render the held-out images of :func:`face_points`, (threshold_images, H, W) uint8."""
    qs = to_full_q(face_points(config), config.dofs)
    check_cancel(cancel)
    try:
        images = rig.acquire(rig_config(config), qs, workers=config.workers, cancel=cancel)
    except rig.Cancelled as exc:
        raise Cancelled("learning cancelled during the held-out renders") from exc
    return np.asarray(images)


def acquire_held_out(
    config: LearnConfig,
    *,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
) -> np.ndarray:
    """Render the held-out images of :func:`held_out_points`, (threshold_images, H, W) uint8.

    With the sensor noise of the learning config.  Raises as :func:`acquire_images`.
    """
    qs = to_full_q(held_out_points(config), config.dofs)
    check_cancel(cancel)
    emit(progress, "acquire", 0, len(qs), "held-out threshold renders")
    try:
        images = rig.acquire(rig_config(config), qs, workers=config.workers, cancel=cancel)
    except rig.Cancelled as exc:
        raise Cancelled("learning cancelled during the held-out renders") from exc
    emit(progress, "acquire", len(qs), len(qs), "held-out threshold renders")
    return np.asarray(images)


LEARNABILITY_KEY = "learnability"


def learnability_of(config: LearnConfig, images: np.ndarray) -> Learnability:
    """The Cramer-Rao bound of q from the learning images (``eigenspace.learnability``).

    Under the rig's sensor-noise model (``rig.sensor_noise_var``); reported in mm
    and deg.
    """
    scale = [np.degrees(1.0) if d in ANGLE_DOFS else 1e3 for d in config.dofs]
    units = ["deg" if d in ANGLE_DOFS else "mm" for d in config.dofs]
    return learnability(
        images, grid_axes(config), rig.sensor_noise_var, dofs=config.dofs, units=units,
        scale=scale, noisy=config.noise,
    )  # fmt: skip


def check_learnable(config: LearnConfig, report: Learnability) -> None:
    """Raise :class:`LearnabilityError` when a DOF cannot be observed (unless ``allow_weak``)."""
    weak = report.weak_dofs
    if not weak or config.allow_weak:
        return
    d = report.to_dict()["predicted_std"]
    why = ", ".join(
        f"{k}: predicted std {'unbounded' if d[k] is None else f'{d[k]:.3g} {u}'} > half the "
        f"{s * f:.3g} {u} learning step"
        for k, u, s, f in zip(config.dofs, report.units, report.step, report.scale, strict=True)
        if k in weak
    )
    raise LearnabilityError(
        f"the window cannot tell {', '.join(weak)} apart ({why}): it sees too little "
        f"detail (a featureless or uniform object). Give the object a texture (--texture IMG), "
        f"use a bigger --window or look at another place, or pass --allow-weak to learn anyway"
    )


def weak_warning(model: Any) -> str | None:
    """The warning a model learned with ``--allow-weak`` carries into every output, or None."""
    rep = (getattr(model, "metadata", {}) or {}).get(LEARNABILITY_KEY) or {}
    weak = rep.get("weak_dofs") or []
    if not weak:
        return None
    return (
        f"warning: this model was learned with --allow-weak; the window cannot tell "
        f"{', '.join(weak)} apart (Cramer-Rao std above half a learning step)"
    )


@dataclass(frozen=True)
class LearnResult:
    """A learned model and how it was made.

    Attributes
    ----------
    model : eigenspace.EigenspaceModel
        Axes in metres / radians, metadata holding ``config``.
    config : LearnConfig
    path : Path or None
        Where the model was saved.
    acquire_s, fit_s : float
        Wall-clock time of image acquisition and of the eigenspace fit [s].
    images : ndarray of shape (M, H, W) uint8 or None
        The learning images (kept only if asked for).
    learnability : Learnability or None
        The Cramer-Rao report of the learning images (also in the model's metadata).
    stage_s : dict of str to float
        Wall time [s] per stage, in order: ``"render"`` (the learning images and, from
        :func:`learn` on the simulator, the held-out renders, made by the same workers),
        the fit's steps (scattered: ``"normalize"``, ``"pca"``, ``"project"``,
        ``"manifold"``; grid: ``"eigenspace"``), ``"calibrate"`` (the thresholds set on
        the held-out renders, and those renders when not made before), ``"write"`` (the
        model file).
    """

    model: Any
    config: LearnConfig
    path: Path | None
    acquire_s: float
    fit_s: float
    images: np.ndarray | None = None
    learnability: Learnability | None = None
    stage_s: dict[str, float] = field(default_factory=dict)

    @property
    def learn_s(self) -> float:
        """Total learning time [s] (acquisition + fit)."""
        return self.acquire_s + self.fit_s

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (timings, sizes, explained variance)."""
        return {
            "config": config_to_dict(self.config),
            "model": str(self.path) if self.path else None,
            "images": self.config.n_images,
            "learn_s": self.learn_s,
            "acquire_s": self.acquire_s,
            "fit_s": self.fit_s,
            "stage_s": dict(self.stage_s),
            "dims": int(self.model.dims),
            "threshold": float(self.model.threshold),
            "explained_variance": np.asarray(self.model.explained_variance).tolist(),
            **(
                {LEARNABILITY_KEY: self.learnability.to_dict()}
                if self.learnability is not None
                else {}
            ),
        }


@dataclass(frozen=True)
class LoadedModel:
    """A model file and the :class:`LearnConfig` stored in it.

    ``fine`` / ``fine_path`` optionally hold a second model (e.g. learned from the
    same images without the prefilter), or a tuple of models over smaller boxes
    (a cascade, coarse to fine) and their paths: closed-loop positioning uses them
    after the first move (see :func:`app.experiments.positioning.locate_cascade`).
    """

    model: Any
    config: LearnConfig
    path: Path | None
    fine: Any = None
    fine_path: Path | tuple[Path | None, ...] | None = None
    #: a second model of the same box whose q gives ``assist_dofs`` of the coarse locate
    #: (:mod:`app.experiments.assist`), its file
    assist: Any = None
    assist_path: Path | None = None
    assist_dofs: tuple[str, ...] = ()

    @property
    def trial_model(self) -> Any:
        """The coarse model the trials locate with: ``model``, or it with its assist
        (:class:`~app.experiments.assist.AssistedModel`)."""
        if self.assist is None:
            return self.model
        from .assist import AssistedModel

        return AssistedModel(self.model, self.assist, self.config.dofs, self.assist_dofs)

    def with_assist(self, assist: LoadedModel, dofs: Any) -> LoadedModel:
        """This model with ``assist`` giving ``dofs`` of its locate (see :attr:`trial_model`).

        The assist must be learned on the same scene over the same DOFs and box
        (:class:`ModelMismatch` otherwise); ``dofs`` a non-empty proper subset of them
        (:class:`ConfigError`).
        """
        from .assist import AssistedModel

        dofs = tuple(dofs)
        c, a = self.config, assist.config
        if (a.scene, a.dofs) != (c.scene, c.dofs) or not np.allclose(a.half_range, c.half_range):
            raise ModelMismatch(
                f"assist model {assist.path} was learned on {a.scene} over "
                f"{','.join(a.dofs)} in another box than the model ({c.scene} over "
                f"{','.join(c.dofs)}): it must be learned over the same box"
            )
        AssistedModel(self.model, assist.model, c.dofs, dofs)  # checks the DOFs
        return replace(self, assist=assist.model, assist_path=assist.path, assist_dofs=dofs)

    def with_stages(self, stages: Any) -> LoadedModel:
        """This model with ``stages`` (loaded models, coarse to fine) as its fine stages.

        Every stage must be learned on the same scene over the same DOFs
        (:class:`ModelMismatch` otherwise).  The camera then renders with the finest
        stage's supersampling: the last moves are decided there, while a coarser
        stage's error lies far above what a render's supersampling changes (a coarse
        model learned at the rig's default locates a finer render as well).  No
        stages: the model unchanged.
        """
        stages = tuple(stages)
        if not stages:
            return self
        for fine in stages:
            if (fine.config.scene, fine.config.dofs) != (self.config.scene, self.config.dofs):
                raise ModelMismatch(
                    f"fine model {fine.path} was learned on {fine.config.scene} over "
                    f"{','.join(fine.config.dofs)}, the model on {self.config.scene} over "
                    f"{','.join(self.config.dofs)}"
                )
        config = replace(self.config, supersample=stages[-1].config.supersample)
        if len(stages) == 1:
            return replace(self, config=config, fine=stages[0].model, fine_path=stages[0].path)
        return replace(
            self,
            config=config,
            fine=tuple(f.model for f in stages),
            fine_path=tuple(f.path for f in stages),
        )


def acquire_images(
    config: LearnConfig,
    *,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
) -> np.ndarray:
    """Move over the learning poses and acquire the window at each displacement.

    Returns
    -------
    ndarray of shape (M, H, W) uint8
        One image per row of :func:`learning_points` (the grid in C order over
        the axes, or the scattered poses).

    Raises
    ------
    ConfigError
        Unknown scene.
    rig.Unreachable
        The range cannot be reached by the robot.
    Cancelled
    """
    return acquire_learning_sets(config, held_out=False, progress=progress, cancel=cancel)[0]


def acquire_learning_sets(
    config: LearnConfig,
    *,
    held_out: bool = True,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """:func:`acquire_images` and, with ``held_out`` and ``config.threshold_images``, the
    renders of :func:`acquire_held_out` and :func:`acquire_faces`, through one pool of
    workers (``rig.acquire_sets``: each worker starts once; the same images).

    Returns ``(images, held_out, faces)``, the last two None without held-out renders.
    Raises as :func:`acquire_images`.
    """
    if config.scene not in rig.SCENES and not (config.scene == "mesh" and config.mesh_path):
        raise ConfigError(f"unknown scene {config.scene!r} (choose one of {', '.join(rig.SCENES)})")
    user_object_appearance(config)
    _check_windows_resolved(config)
    check_cancel(cancel)
    rc = rig_config(config)
    learn_rc = rc if config.learn_supersample is None else replace(
        rc, supersample=config.learn_supersample
    )  # fmt: skip
    sets = [(learn_rc, to_full_q(learning_points(config), config.dofs))]
    if held_out and config.threshold_images:
        sets += [(rc, to_full_q(held_out_points(config), config.dofs)),
                 (rc, to_full_q(face_points(config), config.dofs))]  # fmt: skip
    total = sum(len(q) for _, q in sets)
    emit(progress, "acquire", 0, total)

    def _acq_progress(done: Any, *rest: Any) -> None:
        emit(progress, "acquire", int(getattr(done, "done", done)), total)

    try:
        images = rig.acquire_sets(
            sets, workers=config.workers, progress=_acq_progress, cancel=cancel
        )
    except rig.Cancelled as exc:
        raise Cancelled("learning cancelled during acquisition") from exc
    except rig.Unreachable as exc:
        raise ExperimentError(
            f"the learning range {_describe_box(config)} cannot be reached by the robot ({exc})"
        ) from exc
    check_cancel(cancel)
    emit(progress, "acquire", total, total)
    if len(images) == 1:
        return np.asarray(images[0]), None, None
    return np.asarray(images[0]), np.asarray(images[1]), np.asarray(images[2])


def acquire_through(
    robot: Robot,
    camera: Camera,
    qs: np.ndarray,
    *,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
    on_image: Callable[[int, np.ndarray], None] | None = None,
) -> np.ndarray:
    """Move ``robot`` to each displacement and take ``camera``'s window there.

    The learning acquisition on any robot (the simulator's own is
    ``rig.acquire``, a pool of worlds, which gives the same images).

    Parameters
    ----------
    robot, camera : app.devices.Robot, app.devices.Camera
    qs : ndarray of shape (M, 4) or (M, 7)
        Displacements (m, rad), e.g. ``to_full_q(learning_points(config), config.dofs)``.
    on_image : callable, optional
        ``on_image(i, image)`` as each image arrives (e.g. to write it to disk,
        so that a robot that stops answering loses none of them).

    Returns
    -------
    ndarray of shape (M, H, W) uint8

    Raises
    ------
    ExperimentError
        A displacement the robot cannot reach (nothing is fitted).
    Cancelled
    """
    images: list[np.ndarray] = []
    emit(progress, "acquire", 0, len(qs))
    for i, q in enumerate(np.asarray(qs, float)):
        check_cancel(cancel)
        try:
            robot.move_to(q)
        except Unreachable as exc:
            raise ExperimentError(f"learning sample {i} cannot be reached: {exc}") from exc
        images.append(np.asarray(camera.window()))
        if on_image is not None:
            on_image(i, images[-1])
        emit(progress, "acquire", i + 1, len(qs))
    return np.stack(images)


def calibrate_on_held_out(model: Any, held_out: np.ndarray, faces: np.ndarray | None = None) -> Any:
    """The model with its out-of-range threshold and residual tests set from held-out renders.

    Shared by the local fit and the cluster's (``app.cluster``), so both models agree.

    Parameters
    ----------
    model : eigenspace.EigenspaceModel
    held_out : ndarray of shape (threshold_images, H, W)
        From :func:`acquire_held_out` (or the same displacements rendered elsewhere):
        the model's metadata config gives their displacements (:func:`held_out_points`),
        against which ``covariance_scale`` is calibrated.
    faces : ndarray of shape (threshold_images, H, W), optional
        From :func:`acquire_faces`: the face test's threshold (none without them).
    """
    # held-out views up to the box's faces (held_out_fraction 1) are themselves the views
    # the edge and face tests would judge: their largest d gets the threshold's margin
    config = config_of(model)
    to_faces = config.held_out_fraction >= 1.0
    edge_margin = THRESHOLD_MARGIN if to_faces else 1.0
    if model.layout == "scattered" and to_faces:
        # held-out views up to the box's faces: those that the refinement puts beyond a
        # face (widely scattered estimates) stay in range, with BOX_TOLERANCE_MARGIN
        tol = eigenspace.calibrate_box_tolerance_from_images(
            model, held_out, margin=BOX_TOLERANCE_MARGIN
        )
        if tol > model.box_tolerance:
            model = model.replace(box_tolerance=tol)
    cal = eigenspace.calibrate_threshold_from_images(model, held_out, margin=THRESHOLD_MARGIN)
    _check_registered(model, cal.distances, "held-out")
    # the robust projection's residual cut from the same renders, with the same margin
    # (below the smallest in-range residual, as the threshold is above the largest d); a
    # registered window has no robust locate
    cut = (None if model.registration is not None else
           eigenspace.calibrate_min_residual_from_images(model, held_out, margin=THRESHOLD_MARGIN))
    # the ordinary locate's residual test (distance from feature space), the same way
    rr = eigenspace.calibrate_residual_range_from_images(model, held_out, margin=THRESHOLD_MARGIN)
    model = model.replace(
        threshold=cal.threshold,
        robust_min_residual=None if cut is None else cut.min_residual,
        residual_range=rr.residual_range,
        # the edge test: near the box's boundary d may not exceed the largest held-out d
        edge_threshold=edge_margin * float(cal.distances.max()),
    )
    # the level of Location.covariance from the same renders, whose true q is known: the
    # manifold's interpolation error, nearly all of the error on the scenes, is mostly
    # tangential and the residual alone under-predicts it (eigenspace.uncertainty)
    cov = calibrate_covariance(model, held_out, held_out_points(config))
    model = model.replace(covariance_scale=cov.scale)
    if faces is not None:
        # the face test: an estimate the box clamps may not have a d above what
        # renders on the faces give (a view just outside fits a face; eigenspace.robust.faces)
        face = eigenspace.calibrate_face_threshold_from_images(model, faces)
        _check_registered(model, face.distances, "box-face")
        model = model.replace(face_threshold=edge_margin * face.threshold)
    return model


def _check_registered(model: Any, distances: np.ndarray, what: str) -> None:
    """ConfigError when a window that follows lost some of the renders that set its tests
    (their d would set the threshold so high that every view passed)."""
    from eigenspace.registered import lost_views

    lost = lost_views(model, distances)
    if lost.size:
        raise ConfigError(
            f"{lost.size} of the {len(distances)} {what} renders (the first: {int(lost[0])}) "
            "cannot be registered: the object leaves the window's margin over the box; learn "
            "with a larger --follow margin or a smaller box"
        )


def fit_images(
    config: LearnConfig,
    images: np.ndarray,
    *,
    out: str | Path | None = None,
    acquire_s: float = 0.0,
    keep_images: bool = False,
    progress: ProgressFn | None = None,
    held_out: np.ndarray | None = None,
    cancel: threading.Event | None = None,
    faces: np.ndarray | None = None,
) -> LearnResult:
    """Fit the eigenspace and manifold to images from :func:`acquire_images` (and save).

    Parameters
    ----------
    config : LearnConfig
        The config the images were acquired with (its ``dims``, ``prefilter``,
        ``density``, ``threshold_images`` are used here; it is stored in the
        model's metadata).
    images : ndarray of shape (M, H, W)
    out : path, optional
        Save the model there (``.npz``).
    acquire_s : float
        Acquisition time to report in the result [s].
    held_out : ndarray of shape (threshold_images, H, W), optional
        The held-out renders (:func:`acquire_held_out`); rendered here when
        ``config.threshold_images > 0`` and not given (their time counts in ``fit_s``),
        together with ``faces``.
    faces : ndarray of shape (threshold_images, H, W), optional
        With ``held_out``: the face renders (:func:`acquire_faces`) for the face test;
        without them a given ``held_out`` sets no face threshold (a robot's renders).
    """
    emit(progress, "fit", 0, 1)
    t1 = time.perf_counter()
    # the Cramer-Rao report differences neighbouring grid images; scattered poses have none
    report = None if config.scattered else learnability_of(config, images)
    if report is not None:
        check_learnable(config, report)
    prefilter = (
        None
        if config.prefilter is None
        else {"kind": config.prefilter, "sigma_px": config.prefilter_sigma_px}
    )
    metadata: dict[str, Any] = {METADATA_KEY: config_to_dict(config), "dofs": list(config.dofs)}
    if report is not None:
        metadata[LEARNABILITY_KEY] = report.to_dict()
    stage_s: dict[str, float] = {"render": acquire_s}
    if config.scattered:
        model = eigenspace.fit(
            images,
            poses=learning_points(config),  # metres / radians
            dims=config.dims,
            prefilter=prefilter,
            metadata=metadata,
            seed=config.seed,
            smoothing=config.rbf_smoothing,
            timings=stage_s,
            registration=(
                eigenspace.Registration(config.window_px) if config.follow_margin_px else None
            ),
        )
        if config.estimate != "forward":
            model = model.replace(estimate=config.estimate)
    else:
        model = eigenspace.fit(
            images,
            grid_axes(config),  # metres / radians
            dims=config.dims,
            order=2,  # quadratic B-spline, as the paper
            density=config.density,
            prefilter=prefilter,
            metadata=metadata,
            seed=config.seed,
        )
    if max(config.inbetween_factors) > 1:
        from .inbetween import refine_model

        model = refine_model(model, config, images, factor=config.inbetween_factors)
    if not config.scattered:
        stage_s["eigenspace"] = time.perf_counter() - t1
    t_cal = time.perf_counter()
    if config.threshold_images:
        # the out-of-range threshold from renders between the learning samples:
        # their d is the interpolation + truncation + noise residual of eq. (15)
        if held_out is None:
            held_out = acquire_held_out(config, progress=progress, cancel=cancel)
            faces = acquire_faces(config, cancel=cancel)
        model = calibrate_on_held_out(model, held_out, faces)
    fit_s = time.perf_counter() - t1
    stage_s["calibrate"] = time.perf_counter() - t_cal
    emit(progress, "fit", 1, 1)
    path = None
    if out is not None:
        emit(progress, "save", 0, 1)
        t_write = time.perf_counter()
        path = Path(model.save(out))
        stage_s["write"] = time.perf_counter() - t_write
        emit(progress, "save", 1, 1)
    return LearnResult(
        model, config, path, acquire_s, fit_s, images if keep_images else None, report, stage_s
    )


def _writes_to(writer: Any, points: np.ndarray) -> Callable[[int, np.ndarray], None]:
    """An ``on_image`` that writes image i, taken at ``points[i]``, with ``writer``."""

    def sink(i: int, image: np.ndarray) -> None:
        writer.add(image, points[i])

    return sink


def learn(
    config: LearnConfig,
    *,
    out: str | Path | None = None,
    keep_images: bool = False,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
    robot: Robot | None = None,
    camera: Camera | None = None,
    record_to: str | Path | None = None,
) -> LearnResult:
    """Acquire the learning images over the grid and fit the model.

    ``learn = acquire_images + fit_images`` on this machine's process pool, or,
    with ``config.cluster``, :func:`app.cluster.learn_on_cluster` (the same
    stages on Dask workers; the same model to round-off).

    Parameters
    ----------
    config : LearnConfig
    out : path, optional
        Save the model there (``.npz``).
    keep_images : bool
        Keep the (M, H, W) uint8 images in the result.
    progress : callable, optional
        Receives :class:`Progress` events: ``"acquire"`` per image, then ``"fit"``, ``"save"``.
    cancel : threading.Event, optional
        Raises :class:`Cancelled` once set.
    robot, camera : app.devices.Robot, app.devices.Camera, optional
        Acquire on these (:func:`acquire_through`, one image after the other)
        instead of the simulator; ``camera`` defaults to ``robot``.  The
        config still says the grid, the window and the eigenspace options.
    record_to : path, optional
        With ``robot``: write each image as it arrives into this folder, a
        learning set (:class:`app.experiments.recorded.SetWriter`; the
        held-out images in its ``held_out/``), so that what a robot gave
        before it stopped answering is kept (``learn --images`` reads it).
    """
    from .windows import with_windows

    if config.cluster is not None:
        from app.cluster import learn_on_cluster

        # shards of large sets go to the model's folder (the run folder), removed after the fit
        work = Path(out).parent if out is not None else None
        return learn_on_cluster(
            config, config.cluster, out=out, work_dir=work, keep_images=keep_images,
            progress=progress, cancel=cancel,
        )  # fmt: skip
    t0 = time.perf_counter()
    held_out = faces = None
    if robot is not None:
        cam: Camera = camera if camera is not None else robot  # type: ignore[assignment]
        with contextlib.ExitStack() as stack:
            sinks: list[Callable[[int, np.ndarray], None] | None] = [None, None]
            if record_to is not None:
                from .recorded import SetWriter

                for k, (sub, pts) in enumerate(
                    ((Path(record_to), learning_points(config)),
                     (Path(record_to) / "held_out", held_out_points(config)))
                ):  # fmt: skip
                    if k == 1 and not config.threshold_images:
                        break
                    sinks[k] = _writes_to(stack.enter_context(SetWriter(sub, config.dofs)), pts)
            images = acquire_through(
                robot, cam, to_full_q(learning_points(config), config.dofs), progress=progress,
                cancel=cancel, on_image=sinks[0],
            )  # fmt: skip
            if config.threshold_images:
                qs = to_full_q(held_out_points(config), config.dofs)
                held_out = acquire_through(
                    robot, cam, qs, progress=progress, cancel=cancel, on_image=sinks[1]
                )
    else:
        config = with_windows(config)
        images, held_out, faces = acquire_learning_sets(config, progress=progress, cancel=cancel)
    acquire_s = time.perf_counter() - t0
    check_cancel(cancel)
    return fit_images(
        config, images, out=out, acquire_s=acquire_s, keep_images=keep_images, progress=progress,
        held_out=held_out, cancel=cancel, faces=faces,
    )  # fmt: skip


def config_of(model: Any) -> LearnConfig:
    """The :class:`LearnConfig` stored in a model's metadata."""
    meta = getattr(model, "metadata", {}) or {}
    if METADATA_KEY not in meta:
        raise ModelMismatch(
            "the model has no eigenservo learn config in its metadata "
            "(was it made by `eigenservo learn`?)"
        )
    return config_from_dict(meta[METADATA_KEY], LearnConfig)


def config_for_recorded(model: Any) -> LearnConfig:
    """A :class:`LearnConfig` standing for a model learned from a folder (``learn --images``).

    Its DOFs (``metadata["dofs"]``), a symmetric box over the model's learned
    axes (the larger end per DOF) and their sample counts: what positioning
    on a real robot needs (where trials start, the learned box).

    Raises
    ------
    ModelMismatch
        The model names no DOFs.
    """
    dofs = tuple((getattr(model, "metadata", {}) or {}).get("dofs") or ())
    axes = [np.asarray(a, dtype=float) for a in model.axes]
    if len(dofs) != len(axes) or any(d not in DOF_INDEX for d in dofs):
        raise ModelMismatch("the model names no DOFs (metadata 'dofs'): learn it with eigenservo")
    half = tuple(float(max(abs(a.min()), abs(a.max()))) for a in axes)
    grid = tuple(max(3, len(a)) for a in axes)
    return learn_config_for_scene(
        "pcb", dofs=dofs, half_range=half, grid=grid, window_px=int(model.image_shape[1]),
        threshold_images=0,
    )  # fmt: skip


def load_model(path: str | Path) -> LoadedModel:
    """Load a model file made by :func:`learn` together with its :class:`LearnConfig`."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"model file {str(p)!r} does not exist")
    model = eigenspace.load(p)
    return LoadedModel(model, config_of(model), p)


def check_scene(loaded: LoadedModel, scene: str | None) -> None:
    """Raise :class:`ModelMismatch` if the model was learned on another scene."""
    if scene is not None and scene != loaded.config.scene:
        raise ModelMismatch(
            f"the model was learned on scene {loaded.config.scene!r}, not {scene!r}"
        )
