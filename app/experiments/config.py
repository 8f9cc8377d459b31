"""Typed, frozen, validated configs of the experiments.

All fields are SI (metres, radians, seconds, hertz) unless the name says
otherwise.  A config is validated on construction and raises
:class:`~app.experiments.errors.ConfigError` naming the field.  ``to_dict`` /
``from_dict`` round-trip through JSON (model metadata, run folders).

Why one module of ~700 lines: every field carries its own option declaration
(``option(...)``: help text, key, unit), which is most of the length, and the
configs share the validators and ``to_dict`` / ``from_dict``; splitting them by
command would scatter the one place an option is declared.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, get_args

from .errors import ConfigError
from .option_field import Fields, Switch, option
from .units import parse_angle_rad, parse_dof_values, parse_int_list, parse_length_m

__all__ = [
    "DOF_NAMES",
    "CameraConfig",
    "Controller",
    "InsertConfig",
    "InsertMethod",
    "LearnConfig",
    "PositionConfig",
    "PositionMode",
    "Precision",
    "RecordedConfig",
    "Sampling",
    "SnapshotConfig",
    "TrackConfig",
    "config_from_dict",
    "config_to_dict",
]

DOF_NAMES = ("x", "y", "z", "theta", "rx", "ry", "rz")
#: DOFs that are angles (radians); the others are lengths (metres)
ANGLE_DOFS = ("theta", "rx", "ry", "rz")
#: DOF -> (its name with the unit, factor from SI (m, rad) to that unit): the columns
#: of a recorded set's poses.csv, the keys of ``locate`` JSON and of the TCP robot protocol
DOF_COLUMNS: dict[str, tuple[str, float]] = {
    d: (f"{d}_deg", 180.0 / math.pi) if d in ANGLE_DOFS else (f"{d}_mm", 1e3) for d in DOF_NAMES
}
#: what each robot can move (``rig.ROBOT_DOFS``)
ROBOT_DOF_NAMES = {"scara": ("x", "y", "z", "theta"), "arm6": DOF_NAMES}
Robot = Literal["scara", "arm6"]
Sampling = Literal["grid", "sobol"]
Estimate = Literal["forward", "inverse"]
PositionMode = Literal["single_shot", "closed_loop"]
Precision = Literal["float64", "float32"]
Controller = Literal["pid", "alpha_beta", "kalman"]
InsertMethod = Literal["eigenspace", "closed_loop", "ecc", "none"]


def _check(cond: bool, name: str, value: object, allowed: str) -> None:
    if not cond:
        raise ConfigError(f"{name}={value!r} is invalid: {allowed}")


def _read_dofs(value: Any, context: Mapping[str, Any]) -> tuple[str, ...]:
    parts = value.split(",") if isinstance(value, str) else list(value)
    dofs = tuple(str(p).strip() for p in parts if str(p).strip())
    if not dofs or any(d not in DOF_NAMES for d in dofs):
        raise ConfigError(
            f"dofs={value!r} is invalid: use a comma-separated subset of x,y,z,theta,rx,ry,rz"
        )
    return dofs


def _read_range(value: Any, context: Mapping[str, Any]) -> tuple[float, ...]:
    return parse_dof_values(value, context["dofs"])


def _read_grid(value: Any, context: Mapping[str, Any]) -> tuple[int, ...]:
    return parse_int_list(value, len(context["dofs"]), name="grid")


def _read_inbetween(value: Any, context: Mapping[str, Any]) -> int | tuple[int, ...]:
    # one number stays an int (every model file before per-DOF factors says one)
    one = isinstance(value, int) or (isinstance(value, str) and "," not in value)
    factors = parse_int_list(value, 1 if one else len(context["dofs"]), name="inbetween")
    return factors[0] if len(set(factors)) == 1 else factors


def _read_prefilter(value: Any, context: Mapping[str, Any]) -> Fields:
    # "none" (or "") is kept as the string: learn_config_for_scene turns it into no prefilter,
    # while None there means "the scene's default"
    text = str(value).strip().lower()
    if text in ("", "none"):
        return Fields(prefilter="none")
    kind, _, sigma = text.partition(":")
    out = Fields(prefilter=kind.strip())
    if sigma:
        try:
            out["prefilter_sigma_px"] = float(sigma)
        except ValueError:
            raise ConfigError(
                f"prefilter={value!r} is invalid: gaussian[:SIGMA_PX], highpass[:SIGMA_PX] or none"
            ) from None
    return out


def _read_paths(value: Any, context: Mapping[str, Any]) -> tuple[str, ...]:
    parts = value.split(",") if isinstance(value, str) else list(value)
    paths = tuple(str(p).strip() for p in parts if str(p).strip())
    if not paths:
        raise ConfigError(f"fine_model={value!r} is invalid: one or more model files")
    return paths


def _read_assist_dofs(value: Any, context: Mapping[str, Any]) -> tuple[str, ...]:
    try:
        return _read_dofs(value, context)
    except ConfigError:
        raise ConfigError(
            f"assist_dofs={value!r} is invalid: use a comma-separated subset of the model's DOFs"
        ) from None


def _read_window_at(value: Any, context: Mapping[str, Any]) -> tuple[tuple[float, float], ...]:
    text = value if isinstance(value, str) else ";".join(",".join(map(str, c)) for c in value)
    try:
        centres = tuple(
            (float(a), float(b))
            for a, b in (part.split(",") for part in text.split(";") if part.strip())
        )
    except ValueError:
        raise ConfigError(
            f"window_at={value!r} is invalid: pixel centres X,Y[;X,Y...], e.g. 192,192;320,64"
        ) from None
    if not centres:
        raise ConfigError(f"window_at={value!r} is invalid: at least one X,Y centre")
    return centres


@dataclass(frozen=True)
class LearnConfig:
    """How to learn a model: scene, window, the displacement grid and the eigenspace.

    Attributes
    ----------
    scene : str
        One of ``rig.SCENES`` ("pcb", "hole-slot", "socket").
    dofs : tuple of str
        Learned DOFs, a subset of ``DOF_NAMES`` ("x", "y", "z", "theta", "rx",
        "ry", "rz") in that order; rx, ry, rz (rotations about the camera's own
        axes) need ``robot="arm6"``.
    half_range : tuple of float
        Half-width of the learned box per DOF: metres for x/y/z, radians for
        theta, rx, ry, rz (the paper's 2 cm x 2 cm is ``(0.01, 0.01)``).
    grid : tuple of int
        Samples per DOF, R_l (>= 3 for a quadratic B-spline), M = prod(grid)
        (``sampling="grid"``).
    sampling : {"grid", "sobol"}
        ``"grid"``: the tensor grid of ``grid`` (B-spline manifold, the paper);
        ``"sobol"``: ``samples`` scrambled Sobol poses over the box, q = 0 among
        them (``eigenspace.sobol_poses``; a regularization-network manifold),
        for 4-6 DOF where a grid is too many images.
    samples : int or None
        M for ``sampling="sobol"`` (a power of two keeps Sobol's balance); None
        with the grid.
    box_axes : tuple of float or None
        With ``sampling="sobol"``: the learned box along other directions than
        the DOFs, a row-major (m, m) matrix B [m, rad] whose box is {B u : u in
        [-1, 1]^m} (the learning and held-out poses are B u); ``half_range``
        must hold it (at least the row sums of |B|).  None: the box
        ``half_range`` along the DOFs.  Set by ``bench dof``'s shaped cascade
        stages (:mod:`app.experiments.dof_bench`), not a command-line option.
    estimate : {"forward", "inverse"}
        With ``sampling="sobol"``: the model's ``estimate`` (``eigenspace.EigenspaceModel``):
        q refined on the forward network, or the inverse network's q(f) (``bench dof``'s
        small cascade boxes, where it is the more accurate).
    rbf_smoothing : float or None
        With ``sampling="sobol"``: the forward network's ridge (``eigenspace.fit``'s
        ``smoothing``; None: its default, nearly interpolating).  Set by ``bench
        dof``'s small cascade boxes, where the sensor noise of the learning
        images is a fair part of their differences; not a command-line option.
    window_px : int
        Side of the square fixed window [px].
    follow_margin_px : int
        0: the window is fixed in the image (the paper's).  More: the window follows
        the object (``eigenspace.Registration``, with ``sampling="sobol"``): the
        camera renders the window plus this margin on each side, each image is
        registered affinely against the learning image at q = 0 before the
        projection, and the warp's parameters join the eigenspace point.  The
        margin must hold the view's shift over the box (the six-axis arm's box:
        up to 47 px).
    dims : int
        Eigenspace dimension K.
    seed : int
        Sensor-noise seed of the acquisition.
    noise : bool
        Sensor noise on (the paper's conditions).
    supersample : int or None
        Render supersampling factor; None = the rig's default.
    learn_supersample : int or None
        The supersampling of the learning renders alone (None: ``supersample``'s);
        the held-out renders and every later image (positioning, tracking) keep
        the camera's.  The renderer's cost is per rendered pixel, so 1 instead of
        the rig's 2 renders the learning set about 3x faster (``bench dof-timing``
        measures what it costs in held-out accuracy).
    texture_scale : float
        The pcb's board texture resampled by this factor (``rig.RigConfig.texture_scale``:
        a texel pitch incommensurate with the render samples).
    texture_prefilter_px : float
        The scene's texture low-passed by a Gaussian of this standard deviation [window px
        on the object] before it is loaded (``rig.RigConfig.texture_prefilter_px``: a
        lens's blur; 0: none).  A property of the world, so the model's positioning and
        tracking see it too.  It does not make the render smoother in the pose (the
        rig's docstring says why and what does).
    prefilter : {"gaussian", "highpass"} or None
        Image prefilter passed to ``eigenspace.fit`` (None = none).
    prefilter_sigma_px : float
        Its Gaussian standard deviation [px].
    density : int or None
        Manifold resampling density per DOF passed to ``eigenspace.fit``.
    mesh_path, texture_path : str or None
        A user object (mesh, optional texture) instead of the scene's own; without
        ``texture_path`` the mesh's own appearance (MTL textures, glTF materials,
        vertex colours) is rendered.
    mesh_scale : float
        Factor from the mesh file's units to metres (0.001 for a file in mm).
    turntable : bool
        Stand the user mesh on the turntable (where the socket stands), so that
        ``track`` can follow it.
    allow_weak : bool
        Learn even when the learnability report says a DOF cannot be observed
        (Cramer-Rao std above half a learning step); the model then carries the
        warning into every positioning output.
    windows : int
        Several windows of ``window_px`` concatenated into one vector (the paper's
        footnote 1): with no ``window_centers_px`` they are placed where the
        learnability is best (``app.experiments.windows.choose_windows``, at learn time).
    inbetween : int or tuple of int
        Fit the manifold through a grid this many times finer per axis (one factor,
        or one per DOF), its new samples synthesised from the learning images
        (``app.experiments.inbetween``; x, y, theta or x, y, z, theta grids only);
        1 = the learning grid alone.
    window_centers_px : tuple of (u, v) or None
        The windows' centres [px] in the full 512 x 384 sensor image (sets ``windows``).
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
        light changes the exposure instead of clipping the 8-bit sensor.  On in
        the scene defaults (``learning.SCENE_AUTO_EXPOSURE``); off in a bare
        ``LearnConfig()`` (the paper's fixed exposure, and what model files
        written before the option meant).
    cluster : str or None
        Where acquisition and PCA run: None = this machine's process pool;
        ``"local"`` / ``"local:N"`` = a Dask LocalCluster of N single-threaded
        worker processes; ``"tcp://HOST:PORT"`` = a running Dask scheduler
        (``app.cluster``; the model equals the local one to round-off).
    """

    scene: str = option(
        "pcb", "pcb, hole-slot or socket (a --mesh makes it a user object)", metavar="SCENE"
    )
    robot: Robot = option(
        "scara", "the arm carrying the camera: scara (x, y, z, theta) or arm6, a six-axis arm "
        "(also rx, ry, rz)",
    )  # fmt: skip
    dofs: tuple[str, ...] = option(
        ("x", "y"), "learned DOFs, a comma-separated subset of x,y,z,theta,rx,ry,rz",
        read=_read_dofs,
        metavar="DOFS", default_text="the scene's", value_text="e.g. x,y,theta",
    )  # fmt: skip
    half_range: tuple[float, ...] = option(
        (0.01, 0.01),
        "half-width of the learned box per DOF (10mm,10mm: the paper's 2 cm x 2 cm); bare "
        "numbers are metres / degrees",
        key="range", read=_read_range, metavar="RANGE", default_text="the scene's",
        value_text="lengths and angles per DOF, e.g. 1cm,1cm,10deg",
    )  # fmt: skip
    grid: tuple[int, ...] = option(
        (21, 21), "samples per DOF (one number for all)", read=_read_grid, metavar="GRID",
        default_text="the scene's", value_text="integers per DOF, e.g. 21,21",
    )  # fmt: skip
    sampling: Sampling = option(
        "grid", "learning poses: grid (--grid samples per DOF) or sobol (--samples scattered "
        "scrambled Sobol poses over the box, q = 0 among them)",
    )  # fmt: skip
    samples: int | None = option(
        None, "scattered learning poses with --sampling sobol (e.g. 8192)", metavar="N",
        default_text="none (the grid)",
    )  # fmt: skip
    estimate: Estimate = option(
        "forward", "with --sampling sobol, where a located q comes from: forward (refined on "
        "the manifold, the paper's search) or inverse (the inverse network q(f), the "
        "paper's alternative; the better over a small box)",
    )  # fmt: skip
    box_axes: tuple[float, ...] | None = None
    rbf_smoothing: float | None = None
    window_px: int = option(
        128, "window side [px]", key="window", metavar="PX", default_text="the scene's"
    )
    follow_margin_px: int = option(
        0, "with --sampling sobol: the window follows the object within this margin [px] "
        "(the camera renders the window plus it on each side; 0: a fixed window)",
        key="follow", metavar="PX",
    )  # fmt: skip
    dims: int = option(15, "eigenspace dimension K", metavar="K", default_text="the scene's")
    seed: int = option(0, "sensor-noise seed of the acquisition")
    noise: bool = option(True, "sensor noise (the paper's conditions)")
    supersample: int | None = option(None, "render supersampling factor", default_text="the rig's")
    learn_supersample: int | None = option(
        None, "supersampling of the learning renders alone (the held-out renders and later "
        "images keep --supersample)", metavar="N", default_text="--supersample's",
    )  # fmt: skip
    texture_scale: float = option(
        1.0, "pcb texture resampled by this factor (texel pitch vs render samples)"
    )
    texture_prefilter_px: float = option(
        0.0, "the scene's texture low-passed by a Gaussian of this sigma [px on the object] "
        "before rendering (a lens's blur; 0: none)",
        metavar="SIGMA_PX",
    )  # fmt: skip
    prefilter: Literal["gaussian", "highpass"] | None = option(
        None, "image prefilter before normalising (sets prefilter_sigma_px too)",
        read=_read_prefilter, metavar="KIND[:SIGMA_PX]", default_text="gaussian:1 (the scene's)",
        value_text="gaussian[:SIGMA_PX] / highpass[:SIGMA_PX] / none",
    )  # fmt: skip
    prefilter_sigma_px: float = 1.0
    density: int | None = option(
        None, "dense manifold samples per DOF", default_text="eigenspace.fit's"
    )
    mesh_path: str | None = option(
        None, "learn a user object: mesh file (OBJ/STL/...)", key="mesh", metavar="FILE"
    )
    texture_path: str | None = option(
        None, "texture image for the mesh", key="texture", metavar="FILE"
    )
    mesh_scale: float = option(
        1.0, "mesh file units to metres (0.001 for a file in mm)", metavar="S"
    )
    turntable: bool = option(
        False, "stand the user mesh on the turntable, where the socket stands (to track it)"
    )
    allow_weak: bool = option(
        False, "learn even when the learnability report says a DOF cannot be observed "
        "(the model then warns in every position output)",
    )  # fmt: skip
    windows: int = option(
        1, "several windows of --window px, concatenated (the paper's footnote 1), placed "
        "where the learnability is best", metavar="N",
    )  # fmt: skip
    inbetween: int | tuple[int, ...] = option(
        1, "fit the manifold through a grid N times finer (one N, or one per DOF), its new "
        "samples synthesised from the learning images (the view's motion, estimated from "
        "them; x, y, theta or x, y, z, theta grids; 1: the learning grid alone)",
        read=_read_inbetween, metavar="N", value_text="an integer or one per DOF, e.g. 2,2,1,2",
    )  # fmt: skip
    window_centers_px: tuple[tuple[float, float], ...] | None = option(
        None, "place the windows: their centres in the full 512 x 384 image [px] (sets "
        "--windows)", key="window_at", read=_read_window_at, metavar="X,Y[;X,Y...]",
        value_text="pixel centres, e.g. 192,192;320,64",
    )  # fmt: skip
    workers: int | None = option(None, "acquisition processes", default_text="all cores")
    threshold_images: int = option(
        0, "held-out renders at random displacements in the box that set the out-of-range "
        "threshold on d (1.5 x their largest d); 0 = half a learning step",
        metavar="N", default_text="30 (the scene's)",
    )  # fmt: skip
    held_out_fraction: float = option(
        0.9, "the part of the box (per DOF) the held-out renders are drawn from; 1 = up to "
        "its faces: the edge and face tests then take the threshold's margin too, and a "
        "scattered model's box tolerance is set on them", metavar="F",
    )  # fmt: skip
    auto_exposure: bool = option(
        False, "meter the camera's exposure every frame, so that a brighter or dimmer light "
        "does not clip the 8-bit sensor (off: the paper's fixed exposure)",
        default_text="on (the scene's)",
    )  # fmt: skip
    cluster: str | None = option(
        None, "learn on a Dask cluster: local[:N] starts N single-threaded worker processes "
        "here, tcp://HOST:PORT uses a running scheduler (app.cluster)",
        metavar="ADDRESS", default_text="the local process pool",
    )  # fmt: skip

    def __post_init__(self) -> None:
        object.__setattr__(self, "dofs", tuple(self.dofs))
        object.__setattr__(self, "half_range", tuple(float(v) for v in self.half_range))
        object.__setattr__(self, "grid", tuple(int(v) for v in self.grid))
        if self.window_centers_px is not None:
            centres = tuple((float(c[0]), float(c[1])) for c in self.window_centers_px)
            object.__setattr__(self, "window_centers_px", centres)
            object.__setattr__(self, "windows", len(centres))
        _check(
            isinstance(self.scene, str) and bool(self.scene), "scene", self.scene, "a scene name"
        )
        _check(self.robot in ROBOT_DOF_NAMES, "robot", self.robot, "scara or arm6")
        _check(len(self.dofs) >= 1, "dofs", self.dofs, "at least one of x, y, z, theta")
        for d in self.dofs:
            _check(d in DOF_NAMES, "dofs", self.dofs, "each one of x, y, z, theta, rx, ry, rz")
            _check(
                d in ROBOT_DOF_NAMES[self.robot],
                "dofs",
                self.dofs,
                f"the {self.robot} has no DOF {d!r} (its DOFs: "
                f"{', '.join(ROBOT_DOF_NAMES[self.robot])})",
            )
        _check(len(set(self.dofs)) == len(self.dofs), "dofs", self.dofs, "no repeats")
        _check(
            list(self.dofs) == sorted(self.dofs, key=DOF_NAMES.index),
            "dofs",
            self.dofs,
            "in the order x, y, z, theta, rx, ry, rz",
        )
        n = len(self.dofs)
        _check(
            len(self.half_range) == n, "half_range", self.half_range, f"{n} values (one per dof)"
        )
        for d, h in zip(self.dofs, self.half_range, strict=True):
            limit = math.radians(90) if d in ANGLE_DOFS else 0.1
            _check(
                math.isfinite(h) and 0 < h <= limit,
                "half_range",
                self.half_range,
                f"{d} half-range must be in (0, {'90 deg' if d in ANGLE_DOFS else '10 cm'}]",
            )
        _check(self.sampling in get_args(Sampling), "sampling", self.sampling, "grid or sobol")
        if self.sampling == "grid":
            _check(
                self.samples is None, "samples", self.samples,
                "only with sampling = sobol (--sampling sobol); the grid has prod(grid) images",
            )  # fmt: skip
            _check(len(self.grid) == n, "grid", self.grid, f"{n} values (one per dof)")
            for g in self.grid:
                _check(3 <= g <= 129, "grid", self.grid, "3..129 samples per dof")
            _check(math.prod(self.grid) <= 70_000, "grid", self.grid, "at most 70000 images in all")
        else:
            _check(
                self.samples is not None, "samples", self.samples,
                "sampling = sobol needs the number of poses (--samples N)",
            )  # fmt: skip
            assert self.samples is not None
            _check(
                not isinstance(self.samples, bool) and n + 2 <= self.samples <= 70_000,
                "samples", self.samples, f"{n + 2}..70000 poses for {n} DOF",
            )  # fmt: skip
        _check(
            isinstance(self.held_out_fraction, int | float)
            and 0.5 <= self.held_out_fraction <= 1.0,
            "held_out_fraction", self.held_out_fraction, "a fraction of the box in [0.5, 1]",
        )  # fmt: skip
        _check(self.estimate in ("forward", "inverse"), "estimate", self.estimate,
               "forward or inverse")  # fmt: skip
        if self.estimate == "inverse":
            _check(self.scattered, "estimate", self.estimate, "inverse only with sampling = sobol")
        if self.rbf_smoothing is not None:
            _check(
                self.scattered, "rbf_smoothing", self.rbf_smoothing, "only with sampling = sobol"
            )
            _check(
                math.isfinite(self.rbf_smoothing) and self.rbf_smoothing > 0,
                "rbf_smoothing", self.rbf_smoothing, "a positive number",
            )  # fmt: skip
        if self.box_axes is not None:
            object.__setattr__(self, "box_axes", tuple(float(v) for v in self.box_axes))
            _check(self.scattered, "box_axes", "...", "only with sampling = sobol")
            _check(
                len(self.box_axes) == n * n and all(map(math.isfinite, self.box_axes)),
                "box_axes", self.box_axes, f"{n * n} finite numbers (an {n} x {n} matrix)",
            )  # fmt: skip
            rows = [self.box_axes[i * n : (i + 1) * n] for i in range(n)]
            _check(
                all(sum(map(abs, r)) <= h * (1 + 1e-9) for r, h in zip(rows, self.half_range, strict=True)),
                "box_axes", self.box_axes, "a box inside half_range (row sums of |B| <= it)",
            )  # fmt: skip
        _check(16 <= self.window_px <= 512, "window_px", self.window_px, "16..512 pixels")
        _check(
            self.follow_margin_px == 0
            or (self.follow_margin_px > 0 and self.scattered and self.windows == 1 and self.window_centers_px is None
                and self.window_px + 2 * self.follow_margin_px <= 384),
            "follow_margin_px", self.follow_margin_px,
            "0, or with --sampling sobol and one centred window, a margin that keeps the "
            "window plus it on each side inside the 384 px sensor height",
        )  # fmt: skip
        _check(1 <= self.dims <= 64, "dims", self.dims, "1..64")
        _check(1 <= self.windows <= 16, "windows", self.windows, "1..16 windows")
        if isinstance(self.inbetween, tuple | list):
            object.__setattr__(self, "inbetween", tuple(int(v) for v in self.inbetween))
            _check(len(self.inbetween) == n, "inbetween", self.inbetween, f"1 or {n} values")
        factors = self.inbetween_factors
        _check(all(1 <= f <= 4 for f in factors), "inbetween", self.inbetween, "1..4")
        rigid = tuple(self.dofs) in (("x", "y", "theta"), ("x", "y", "z", "theta"))
        if max(factors) > 1 and (not rigid or self.scattered):
            raise ConfigError(
                f"inbetween={self.inbetween} is invalid: the synthesised samples need a grid "
                f"over x, y, theta or x, y, z, theta (the SCARA's view motion), got dofs "
                f"{','.join(self.dofs)}"
            )
        _check(
            not self.turntable or self.mesh_path is not None,
            "turntable",
            self.turntable,
            "only for a user mesh (--mesh)",
        )
        half = self.window_px / 2
        for u, v in self.window_centers_px or ():
            _check(
                half <= u <= 512 - half and half <= v <= 384 - half,
                "window_centers_px",
                self.window_centers_px,
                f"centres of {self.window_px} px windows inside the 512 x 384 sensor "
                f"(u in {half:g}..{512 - half:g}, v in {half:g}..{384 - half:g})",
            )
        _check(
            self.dims < self.n_images,
            "dims",
            self.dims,
            f"fewer than the {self.n_images} learning images",
        )
        _check(self.workers is None or self.workers >= 1, "workers", self.workers, ">= 1")
        _check(
            self.cluster is None or not self.scattered, "cluster", self.cluster,
            "learning on a cluster takes a grid (sampling = grid); learn scattered poses here",
        )  # fmt: skip
        if self.cluster is not None:
            from app.cluster.address import parse_cluster  # raises ConfigError naming the value

            object.__setattr__(self, "cluster", str(parse_cluster(self.cluster)))
        _check(
            math.isfinite(self.mesh_scale) and self.mesh_scale > 0,
            "mesh_scale",
            self.mesh_scale,
            "> 0 (mesh units to metres)",
        )
        _check(
            self.supersample is None or 1 <= self.supersample <= 8,
            "supersample",
            self.supersample,
            "1..8",
        )
        _check(
            self.learn_supersample is None or 1 <= self.learn_supersample <= 8,
            "learn_supersample", self.learn_supersample, "1..8",
        )  # fmt: skip
        _check(
            self.learn_supersample is None or self.cluster is None,
            "learn_supersample", self.learn_supersample, "on this machine's pool (not --cluster)",
        )  # fmt: skip
        _check(
            math.isfinite(self.texture_scale) and 0.5 <= self.texture_scale <= 2.0,
            "texture_scale",
            self.texture_scale,
            "0.5..2",
        )
        _check(
            math.isfinite(self.texture_prefilter_px) and 0.0 <= self.texture_prefilter_px <= 4.0,
            "texture_prefilter_px",
            self.texture_prefilter_px,
            "0..4",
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
        """M, the number of learning images: prod(grid), or ``samples`` when scattered."""
        if self.sampling == "sobol" and self.samples is not None:
            return int(self.samples)
        return math.prod(self.grid)

    @property
    def inbetween_factors(self) -> tuple[int, ...]:
        """``inbetween`` per DOF (one factor broadcast to every DOF)."""
        if isinstance(self.inbetween, tuple):
            return self.inbetween
        return (int(self.inbetween),) * len(self.dofs)

    @property
    def render_window_px(self) -> int:
        """Side of the rendered window [px]: the window, plus the margin it follows the
        object in (``follow_margin_px``) on each side."""
        return self.window_px + 2 * self.follow_margin_px

    @property
    def scattered(self) -> bool:
        """Whether the learning poses are scattered (``sampling != "grid"``)."""
        return self.sampling != "grid"

    def describe_sampling(self) -> str:
        """``"21x21"`` for a grid, ``"8192 sobol poses"`` when scattered."""
        if self.scattered:
            along = "" if self.box_axes is None else " in a box along other axes"
            return f"{self.n_images} {self.sampling} poses{along}"
        return "x".join(map(str, self.grid))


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
    fine_model : tuple of str
        Closed-loop cascade: model files over smaller boxes of the same scene and
        DOFs, coarse to fine, used after the first move (tried coarse to fine while
        each estimate fits the next box; ``app.experiments.positioning.locate_cascade``).
    fuse_moves : bool
        Closed loop: act on each estimate fused with the previous one less the move
        (:mod:`app.experiments.move_fusion`); needs stages with ``error_cov`` metadata.
    fuse_stages : bool
        Closed loop, cascade: act on the estimates of the stages that passed on the
        image, weighted by their ``error_cov`` (:func:`app.experiments.move_fusion.
        fuse_stages`), instead of the deciding stage's alone.
    assist_model : str or None
        A second model over the same box whose located q gives ``assist_dofs`` of the
        coarse locate (the single shot and the closed loop's first move;
        :mod:`app.experiments.assist`).
    assist_dofs : tuple of str
        The DOFs taken from ``assist_model`` (a proper subset of the learned ones).
    precision : {"float64", "float32"}
        Arithmetic of every locate (``EigenspaceModel.locate``'s ``precision``):
        float64, the exact reference, or float32, the fast path that tracking takes (a
        scattered model with a prefilter of 2 px or more projects at half resolution).
        The robust locate (``robust``) has no float32 path and stays in float64.
    """

    trials: int = option(1000, "random displacements")
    seed: int = option(0, "seed of the displacements")
    mode: PositionMode = option(
        "single_shot", "one estimate and one move (the paper's protocol), or repeat until "
        "below the tolerance",
        switches=(Switch("closed_loop", "closed_loop", "mode = closed_loop: repeat "
                         "estimate-and-move until below --tolerance or --max-iterations moves"),),
    )  # fmt: skip
    max_iterations: int = option(5, "moves allowed in closed loop")
    tolerance_m: float = option(
        2e-6, "closed-loop stop tolerance (x-y norm)", key="tolerance", unit="length"
    )
    tolerance_rad: float = option(
        math.radians(0.002), "closed-loop theta tolerance", key="tolerance_angle", unit="angle"
    )
    range_fraction: float = option(1.0, "draw displacements from this fraction of the box")
    noise: bool = option(True, "sensor noise")
    repeatability_m: float = option(
        0.0, "robot repeatability (std of the move error)", key="repeatability", unit="length"
    )
    workers: int | None = option(None, "worker processes", default_text="all cores")
    robust: bool = option(
        False, "occlusion-tolerant locate (model.locate_robust): rejects outlier pixels "
        "(occluders, highlights) before projecting; an untrusted image counts as out of range "
        "and is never acted on; slower than the plain locate",
    )  # fmt: skip
    fuse_moves: bool = option(
        False, "closed loop: fuse each estimate with the one before it, less the move made "
        "(a Kalman update with the deciding stages' held-out error covariances, stored by "
        "bench dof; a stage without one starts afresh)",
    )  # fmt: skip
    fuse_stages: bool = option(
        False, "closed loop, cascade: act on the estimates of the stages that passed on the "
        "image, weighted by their held-out error covariances (stored by bench dof), the "
        "deciding stage's and those of the stages before it whose error is comparable",
    )  # fmt: skip
    precision: Precision = option(
        "float64", "arithmetic of every locate: float64 (the exact reference) or float32 "
        "(the fast path that tracking takes; a scattered model blurred by 2 px or more "
        "projects at half resolution); --robust stays in float64",
    )  # fmt: skip
    fine_model: tuple[str, ...] = option(
        (), "closed loop, coarse to fine: models of the same scene and DOFs over smaller boxes "
        "(each its own eigenspace), coarse to fine; after the first move they locate the image "
        "in turn while each estimate fits the next one's box, and the last to pass its tests "
        "decides (a cascade)", read=_read_paths, metavar="FINE.npz[,...]",
        default_text="none", value_text="model files (or, in a script, learn step names)",
    )  # fmt: skip
    assist_model: str | None = option(
        None, "a second model over the same box (e.g. learned with a heavier --prefilter) "
        "whose estimate gives --assist-dofs of the coarse locate: the single shot and the "
        "closed loop's first move", metavar="ASSIST.npz",
    )  # fmt: skip
    assist_dofs: tuple[str, ...] = option(
        (), "the DOFs --assist-model gives, e.g. z,rz", read=_read_assist_dofs, metavar="DOFS",
        default_text="none", value_text="e.g. z,rz",
    )  # fmt: skip

    def __post_init__(self) -> None:
        object.__setattr__(self, "fine_model", tuple(str(p) for p in self.fine_model))
        object.__setattr__(self, "assist_dofs", tuple(str(d) for d in self.assist_dofs))
        _check(
            (self.assist_model is None) == (not self.assist_dofs), "assist_dofs",
            ",".join(self.assist_dofs) or "(none)", "given with --assist-model, and only then",
        )  # fmt: skip
        _check(isinstance(self.robust, bool), "robust", self.robust, "true or false")
        _check(isinstance(self.fuse_moves, bool), "fuse_moves", self.fuse_moves, "true or false")
        _check(
            isinstance(self.fuse_stages, bool), "fuse_stages", self.fuse_stages, "true or false"
        )
        _check(1 <= self.trials <= 1_000_000, "trials", self.trials, "1..1000000")
        _check(
            self.precision in get_args(Precision), "precision", self.precision,
            "float64 or float32",
        )  # fmt: skip
        _check(self.mode in get_args(PositionMode), "mode", self.mode, "single_shot or closed_loop")
        _check(1 <= self.max_iterations <= 100, "max_iterations", self.max_iterations, "1..100")
        _check(self.tolerance_m >= 0, "tolerance_m", self.tolerance_m, ">= 0")
        _check(self.tolerance_rad >= 0, "tolerance_rad", self.tolerance_rad, ">= 0")
        _check(0 < self.range_fraction <= 1.5, "range_fraction", self.range_fraction, "(0, 1.5]")
        _check(self.repeatability_m >= 0, "repeatability_m", self.repeatability_m, ">= 0")
        _check(self.workers is None or self.workers >= 1, "workers", self.workers, ">= 1")


@dataclass(frozen=True)
class InsertConfig:
    """Insertion trials: position with a method, then insert the part (issue 16).

    Attributes
    ----------
    trials : int
        Number of random start displacements (uniform in the learned box).
    seed : int
        Seed of the start displacements (trial i draws from ``default_rng([seed, i])``,
        as positioning does, so the same seed gives the same starts).
    method : {"eigenspace", "closed_loop", "ecc", "none"}
        How the hand is positioned before inserting: one eigenspace estimate and
        one move (the paper's single shot), eigenspace in closed loop, OpenCV's ECC
        registration against the desired image (given the true calibration; one
        move), or not at all (insert blind from the start pose).
    clearance_m : float
        Radial clearance between the part and its receptacle, per side [m].
    max_iterations : int
        Moves allowed in closed loop.
    noise : bool
        Sensor noise on.
    """

    trials: int = option(200, "random start displacements")
    seed: int = option(0, "seed of the start displacements")
    method: InsertMethod = option(
        "closed_loop", "position before inserting: eigenspace (one estimate, one move), "
        "closed-loop (eigenspace, repeated), ecc (OpenCV ECC registration, true calibration "
        "given, one move) or none (insert blind from the start)",
    )  # fmt: skip
    clearance_m: float = option(
        1e-4, "radial clearance between part and receptacle (per side)", key="clearance",
        unit="length",
    )  # fmt: skip
    max_iterations: int = option(5, "moves allowed in closed loop")
    noise: bool = option(True, "sensor noise")

    def __post_init__(self) -> None:
        _check(1 <= self.trials <= 100_000, "trials", self.trials, "1..100000")
        _check(self.method in get_args(InsertMethod), "method", self.method,
               "eigenspace, closed_loop, ecc or none")  # fmt: skip
        _check(math.isfinite(self.clearance_m) and 0 < self.clearance_m <= 2e-3, "clearance",
               f"{self.clearance_m * 1e3:g} mm", "positive, at most 2 mm")  # fmt: skip
        _check(1 <= self.max_iterations <= 100, "max_iterations", self.max_iterations, "1..100")
        _check(isinstance(self.noise, bool), "noise", self.noise, "true or false")


@dataclass(frozen=True)
class TrackConfig:
    """Tracking the object on the turntable (the paper's "Visual Tracking", Fig. 7).

    Attributes
    ----------
    speed_m_s : float
        Linear speed on its circle of the object's origin (the socket's centre,
        0.12 m from the turntable axis) [m/s]; the hand's desired pose, nearer
        the axis, moves slower (``track.turntable_radius_m``).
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
    seed : int or None
        Sensor-noise seed of the run (``rig.RigConfig.noise_seed``); None = the
        learning seed (the object's texture always keeps the learning seed).
    robust : bool
        Locate with the occlusion-tolerant ``model.locate_robust`` (slower);
        an untrusted result is a lost frame (the robot holds).
    """

    speed_m_s: float = option(
        0.05, "speed of the object's origin (the socket's centre) on its circle", key="speed",
        unit="speed",
    )  # fmt: skip
    duration_s: float = option(10.0, "simulated duration", key="duration", unit="duration")
    frame_rate_hz: float = option(30.0, "simulated camera frame rate", key="rate", unit="rate")
    delay_frames: int = option(1, "processing delay in frames (>= 1)", key="delay")
    controller: Controller = option(
        "kalman", "control law: kalman (constant-velocity), alpha_beta, pid"
    )
    kp: float = option(1.0, "PID proportional gain")
    ki: float = option(0.0, "PID integral gain per frame")
    kd: float = option(0.0, "PID derivative gain")
    alpha: float = option(0.7, "alpha-beta filter alpha")
    beta: float = option(0.3, "alpha-beta filter beta")
    # q sets the law's bandwidth.  A wide one (q = 1e-3: steady gains 0.86, 0.72 per
    # frame) with the two-frame prediction (delay + one frame to the joints) amplifies
    # white estimate noise 2.5x, negatively correlated frame to frame: the hand jitters
    # about the object with alternating sign, and off the grid node at q = 0 a coarse
    # model's estimates get worse, which feeds the jitter.  3e-5 passes the noise at
    # 1.15x (positively correlated) and lags the tracking bench's 30 mm/s circle ~0.1 mm.
    process_noise: float = option(3e-5, "Kalman white-acceleration density [m^2/s^3]")
    measurement_noise_m: float = option(
        1e-4, "Kalman measurement std", key="measurement_noise", unit="length"
    )
    lead_s: float = option(
        0.0, "extra prediction horizon for the joints' lag", key="lead", unit="duration"
    )
    lost_distance: float | None = option(
        None, "d above which a frame is lost", default_text="the model's threshold"
    )
    settle_s: float = option(
        1.0, "start-up time left out of the statistics", key="settle", unit="duration"
    )
    noise: bool = option(True, "sensor noise")
    seed: int | None = option(None, "sensor-noise seed", default_text="the learning seed")
    robust: bool = option(
        False, "occlusion-tolerant locate (model.locate_robust): rejects outlier pixels "
        "(occluders, highlights) before projecting; an untrusted frame is lost (the robot "
        "holds); slower than the plain locate",
    )  # fmt: skip

    def __post_init__(self) -> None:
        _check(isinstance(self.robust, bool), "robust", self.robust, "true or false")
        _check(0 <= self.speed_m_s <= 1.0, "speed_m_s", self.speed_m_s, "0..1 m/s")
        _check(self.seed is None or self.seed >= 0, "seed", self.seed, ">= 0")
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


def _read_q(value: Any, context: Mapping[str, Any]) -> tuple[float, ...]:
    if context.get("dofs"):
        return parse_dof_values(value, context["dofs"])
    parts = [p.strip() for p in value.split(",")] if isinstance(value, str) else list(value)
    parts = [p for p in parts if p != ""]
    if len(parts) not in (2, 3):
        raise ValueError(f"needs X,Y or X,Y,THETA (e.g. 2mm,-1mm,3deg), got {value!r}")
    q = [parse_length_m(parts[0]), parse_length_m(parts[1])]
    if len(parts) == 3:
        q.append(parse_angle_rad(parts[2]))
    return tuple(q)


@dataclass(frozen=True)
class SnapshotConfig:
    """What ``eigenservo snapshot`` (and a script's snapshot step) renders.

    Attributes
    ----------
    scene : str
        One of ``rig.SCENES``.
    robot : {"scara", "arm6"}
        The arm carrying the camera.
    dofs : tuple of str or None
        The DOFs ``q`` gives (``DOF_NAMES``; rx, ry, rz need ``robot="arm6"``);
        None: (x, y) or (x, y, theta).
    q : tuple of float
        The hand's displacement: over ``dofs`` (metres, radians), or (x, y) [m]
        or (x, y, theta) [m, m, rad].
    window_px : int or None
        Window side [px]; None = the scene's.
    seed : int
        Sensor-noise seed (and the object's texture).
    noise : bool
        Sensor noise on.
    turntable_angle_rad : float
        Turntable angle (scenes with a turntable) [rad].
    mesh_path, texture_path : str or None
        A user object instead of ``scene`` (its own appearance unless a texture is given).
    mesh_scale : float
        Factor from the mesh file's units to metres.
    """

    scene: str = option("pcb", "pcb, hole-slot or socket", metavar="SCENE")
    robot: Robot = option("scara", "the arm carrying the camera")
    dofs: tuple[str, ...] | None = option(
        None, "the DOFs --q gives, e.g. x,y,z,rx,ry,rz", read=_read_dofs, metavar="DOFS",
        default_text="x,y[,theta]", value_text="e.g. x,y,z,rx,ry,rz",
    )  # fmt: skip
    q: tuple[float, ...] = option(
        (0.0, 0.0), "the hand's displacement X,Y[,THETA], or one value per --dofs; bare "
        "numbers are metres, degrees",
        read=_read_q, metavar="X,Y[,THETA]", default_text="0,0",
        value_text="lengths and an angle, e.g. 2mm,-1mm,3deg",
    )  # fmt: skip
    window_px: int | None = option(
        None, "window side [px]", key="window", metavar="PX", default_text="the scene's"
    )
    seed: int = option(0, "sensor-noise seed")
    noise: bool = option(True, "sensor noise")
    turntable_angle_rad: float = option(
        0.0, "turntable angle (socket scene)", key="turntable", unit="angle"
    )
    mesh_path: str | None = option(
        None, "a user object: mesh file (OBJ/GLB/PLY/...)", key="mesh", metavar="FILE"
    )
    texture_path: str | None = option(
        None, "texture image for the mesh (default: the mesh's own)", key="texture",
        metavar="IMG",
    )  # fmt: skip
    mesh_scale: float = option(1.0, "mesh file units to metres (0.001 for mm)", metavar="S")

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", tuple(float(v) for v in self.q))
        _check(self.robot in ROBOT_DOF_NAMES, "robot", self.robot, "scara or arm6")
        if self.dofs is None:
            _check(len(self.q) in (2, 3), "q", self.q, "(x, y) or (x, y, theta)")
        else:
            object.__setattr__(self, "dofs", tuple(self.dofs))
            _check(len(self.q) == len(self.dofs), "q", self.q, "one value per dof")
            for d in self.dofs:
                _check(
                    d in ROBOT_DOF_NAMES[self.robot], "dofs", self.dofs,
                    f"the {self.robot} has no DOF {d!r}",
                )  # fmt: skip
        _check(
            self.window_px is None or 16 <= self.window_px <= 512,
            "window_px", self.window_px, "16..512 pixels",
        )  # fmt: skip
        _check(self.seed >= 0, "seed", self.seed, ">= 0")

    def displacement(self) -> list[float] | dict[str, float]:
        """``q`` as ``snapshot`` takes it: DOF name -> value over ``dofs``, else (x, y[, theta])."""
        if self.dofs is None:
            return list(self.q)
        return dict(zip(self.dofs, self.q, strict=True))


@dataclass(frozen=True)
class RecordedConfig:
    """Where ``eigenservo learn --images`` reads a learning set from disk.

    The eigenspace options (window, dims, prefilter, density, seed) and
    ``--window-at X,Y`` (the window's centre in images larger than the window,
    ``LearnConfig.window_centers_px``, one centre) are the :class:`LearnConfig`
    ones; this says where the images are.

    Attributes
    ----------
    images_dir : str or None
        A learning-set folder (``poses.csv`` and PNG images;
        :mod:`app.experiments.recorded`).
    """

    images_dir: str | None = option(
        None, "learn from a folder of PNG images and poses.csv instead of the simulator",
        key="images", metavar="DIR",
    )  # fmt: skip


def _read_one_centre(value: Any, context: Mapping[str, Any]) -> tuple[float, float]:
    centres = _read_window_at(value, context)
    if len(centres) != 1:
        raise ConfigError(f"window_at={value!r} is invalid: one centre X,Y")
    return centres[0]


@dataclass(frozen=True)
class CameraConfig:
    """A real or recorded camera and a robot: where the frames come from, what is commanded.

    ``eigenservo track --camera`` uses all of it; ``locate --camera`` the
    camera, its window and ``--frames``; ``learn`` and ``position`` with
    ``--robot-at`` the camera and the robot (``learn``'s own ``--window-at`` is
    then a centre in the camera's frames, recorded in the model).  The lost threshold and ``--robust``
    are the :class:`TrackConfig` ones; ``--duration`` bounds a live camera's
    track (a video file runs to its end).

    Attributes
    ----------
    camera : str or None
        A device index (``0``), a video file or a stream URL
        (:class:`app.devices.opencv_camera.OpenCVCamera`), or ``tcp://HOST:PORT``,
        the camera of a robot server (:class:`app.devices.tcp_camera.TcpCamera`);
        None: the simulator.
    robot_at : str or None
        ``tcp://HOST:PORT`` of a robot speaking the TCP robot protocol
        (:mod:`app.devices.tcp_robot`); None: the simulator (learn, position)
        or a dry run (track).  Named apart from ``--robot scara|arm6``, the
        simulated robot.
    window_at_px : (x, y) or None
        The window's centre in the camera frames [px]; None: the model's
        (learned with ``--robot-at --window-at``), else the frame's centre.
    max_frames : int or None
        Stop after this many frames (track; locate: how many to locate, default 1).
    gain : float
        Fraction of the estimate the robot corrects per frame, (0, 1] (track).
    """

    camera: str | None = option(
        None, "frames from this camera instead of the simulator: a device index, a video file, "
        "a stream URL, or tcp://HOST:PORT (a robot server's camera)",
        metavar="0|FILE|URL|tcp://HOST:PORT",
    )  # fmt: skip
    robot_at: str | None = option(
        None, "with --camera: move this robot (the TCP robot protocol); track without it is a "
        "dry run", metavar="tcp://HOST:PORT",
    )  # fmt: skip
    window_at_px: tuple[float, float] | None = option(
        None, "with --camera: the window's centre in the frames (default: the model's, else "
        "the frame's centre)", key="window_at", read=_read_one_centre, metavar="X,Y",
    )  # fmt: skip
    max_frames: int | None = option(
        None, "with --camera: stop after this many frames (locate: default 1)", key="frames"
    )
    gain: float = option(1.0, "track --robot-at: fraction of the estimate corrected per frame")

    def __post_init__(self) -> None:
        _check(
            self.max_frames is None or self.max_frames >= 1, "max_frames", self.max_frames, ">= 1"
        )
        _check(0 < self.gain <= 1, "gain", self.gain, "(0, 1]")
        _check(
            self.robot_at is None or self.camera is not None, "robot_at", self.robot_at,
            "only with --camera (the camera on the robot's hand)",
        )  # fmt: skip


_CONFIGS: dict[str, type] = {
    "LearnConfig": LearnConfig,
    "PositionConfig": PositionConfig,
    "TrackConfig": TrackConfig,
    "InsertConfig": InsertConfig,
    "SnapshotConfig": SnapshotConfig,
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
