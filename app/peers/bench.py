"""``eigenservo bench peers``: the eigenspace against the baselines, same images, one run.

For each scene (pcb, hole-slot and a user-mesh scene written here with
trimesh), learn the scene once through the experiments layer
(``acquire_images`` + ``fit_images``: ``rig.acquire`` then ``eigenspace.fit``),
then run every method on the same random trials rendered by the rig:

- ``eigenspace`` -- ``model.locate`` (no calibration);
- ``template`` -- nearest learning image by normalised correlation (no calibration);
- ``phase_correlation`` -- ``cv2.phaseCorrelate`` + Hanning window, translation only;
- ``ecc`` -- ``cv2.findTransformECC``, Euclidean, started from phase correlation;
- ``photometric`` -- closed-loop photometric servoing (renders after every move).

Beside the eigenspace, untimed and last in every trial, its reference locate
(:class:`app.peers.eigen.ReferenceEigenspace`: float64, exhaustive search,
``search.refine``) on the same image: the eigenspace entry's ``reference`` and
``vs_reference`` (relative difference of the mean errors), so that "no loss of
accuracy" is a figure of the run.

The registration baselines get the TRUE pixel scale (``world.metres_per_pixel``)
and the true image/robot axis mapping and rotation centre computed from the
rig's camera poses, an advantage the eigenspace does not need.

Trials: ``1 - out_of_range_fraction`` of them uniform in the learned box, the
rest with one dof 1.3-1.6 half ranges out.  Errors (mm, deg) are over the
in-range trials with an estimate (and again, as ``*_when_ok``, over those
the method accepted), with the median beside the documented mean / p95 /
max; a trial "converges or is correctly flagged" when it is in range, flagged ok and within ``tolerance_mm`` /
``tolerance_deg``, or out of range and flagged not ok.  Estimate times are
per image, the one-shot methods in a rotating order (each first after the render
in as many trials); for photometric servoing they are the computation of a whole
servo run excluding the renders, and ``iterations`` counts its moves.

Also the scaling table: locate time against manifold size (1e3 .. 1e6 dense
points) for exhaustive search, a KD-tree alone and what the eigenspace ships
(KD-tree + refinement on the spline).

Run ``python -m app.peers.bench --quick --json out.json`` (or ``eigenservo bench peers``).

Why one module of ~750 lines: one benchmark, whose trial loop, per-method
records, table and JSON share the same trial records; the methods themselves
live in ``app.peers.*``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.experiments.runs import write_json_atomic
from app.peers.base import Estimate, Estimator
from app.peers.calibration import Calibration
from app.peers.eigen import EigenspaceEstimator, ReferenceEigenspace
from app.peers.photometric import PhotometricServo
from app.peers.registration import ECCAlignment, PhaseCorrelation
from app.peers.template import TemplateMatcher
from app.peers.timing import single_threaded

METHODS = ("eigenspace", "template", "phase_correlation", "ecc", "photometric")
BENCH_SCENES = ("pcb", "hole-slot", "mesh")
SCALING_METHODS = ("exhaustive", "kdtree", "eigenspace")


@dataclass(frozen=True)
class PeersBenchConfig:
    """What ``bench peers`` runs.

    Attributes
    ----------
    scenes : tuple of str
        Among "pcb", "hole-slot", "socket", "mesh" (the user-mesh scene).
    trials : int
        Trials per scene (shared by every method).
    out_of_range_fraction : float
        Fraction of trials displaced beyond the learned range.
    seed : int
        Seed of the trial displacements.
    grid : int or None
        Learning samples per dof (None: the scene's default, as the paper).
    grid_3dof : int or None
        The same for scenes with three dofs only (used by ``--quick``);
        ``grid`` wins when both are given.
    workers : int or None
        Acquisition processes (None: the rig's default).
    log : callable
        Receives progress lines.
    window_px : int or None
        Window side (None: the scene's default).
    prefilter, prefilter_sigma_px :
        The eigenspace's image prefilter (``LearnConfig.prefilter``); None
        (the experiments' default) unless asked for.
    tolerance_mm, tolerance_deg : float
        A trial converges when its errors are within these.
    photometric_max_iterations : int
        Moves before photometric servoing gives up.
    scaling_points : tuple of int
        Dense manifold sizes of the scaling table (empty: no table).
    scaling_queries : int
        Images timed per size.
    """

    scenes: tuple[str, ...] = BENCH_SCENES
    trials: int = 200
    out_of_range_fraction: float = 0.2
    seed: int = 0
    grid: int | None = None
    grid_3dof: int | None = None
    window_px: int | None = None
    prefilter: Literal["gaussian", "highpass"] | None = None
    prefilter_sigma_px: float = 1.0
    tolerance_mm: float = 1.0
    tolerance_deg: float = 1.0
    photometric_max_iterations: int = 50
    scaling_points: tuple[int, ...] = (10**3, 10**4, 10**5, 10**6)
    scaling_queries: int = 100
    workers: int | None = None
    mesh_path: str | None = None
    texture_path: str | None = None
    log: Callable[[str], None] = field(default=lambda msg: None, compare=False, repr=False)

    def __post_init__(self) -> None:
        bad = [s for s in self.scenes if s not in ("pcb", "hole-slot", "socket", "mesh")]
        if bad or not self.scenes:
            raise ValueError(
                f"scenes must be among pcb, hole-slot, socket, mesh; got {self.scenes}"
            )
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if not 0.0 <= self.out_of_range_fraction < 1.0:
            raise ValueError(
                f"out_of_range_fraction must be in [0, 1), got {self.out_of_range_fraction}"
            )
        for name in ("grid", "grid_3dof"):
            g = getattr(self, name)
            if g is not None and not 3 <= g <= 129:
                raise ValueError(f"{name} must be in 3..129, got {g}")
        if self.window_px is not None and not 16 <= self.window_px <= 384:
            raise ValueError(f"window_px must be in 16..384, got {self.window_px}")
        if not (self.tolerance_mm > 0 and self.tolerance_deg > 0):
            raise ValueError("tolerance_mm and tolerance_deg must be > 0")
        if any(p < 8 for p in self.scaling_points):
            raise ValueError(f"scaling_points must be >= 8 each, got {self.scaling_points}")


def quick_config(**overrides: Any) -> PeersBenchConfig:
    """The ``--quick`` preset (about 2-4 minutes): 12 trials per scene, 9 learning
    samples per dof for the 3-dof scenes (pcb keeps its 21 x 21), photometric
    servoing capped at 30 moves, 30 timed images per manifold size."""
    base: dict[str, Any] = {
        "trials": 12,
        "scaling_queries": 30,
        "grid_3dof": 9,
        "photometric_max_iterations": 30,
    }
    base.update(overrides)
    return PeersBenchConfig(**base)


# --------------------------------------------------------------------- scenes
def write_demo_mesh(directory: str | Path, seed: int = 0) -> tuple[Path, Path]:
    """Write a small textured user mesh (OBJ + PNG texture) for the "mesh" scene.

    A 7 x 7 x 1 cm block carrying a raised cross and a round boss (3-D relief
    for the hand light), with a random texture of blobs and strokes mapped
    by the rig's planar UVs.

    Returns
    -------
    (mesh_path, texture_path)
    """
    import cv2
    import trimesh

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    base = trimesh.creation.box(extents=(0.07, 0.07, 0.01))
    base.apply_translation((0, 0, 0.005))
    bar1 = trimesh.creation.box(extents=(0.05, 0.008, 0.004))
    bar1.apply_translation((0.004, -0.003, 0.012))
    bar2 = trimesh.creation.box(extents=(0.008, 0.04, 0.004))
    bar2.apply_translation((-0.006, 0.002, 0.012))
    boss = trimesh.creation.cylinder(radius=0.006, height=0.006, sections=48)
    boss.apply_translation((0.012, 0.011, 0.013))
    mesh = trimesh.util.concatenate([base, bar1, bar2, boss])
    mesh_path = d / "demo_part.obj"
    mesh.export(mesh_path)
    rng = np.random.default_rng(seed)
    tex = np.full((512, 512, 3), 150, np.uint8)
    for _ in range(160):
        c = tuple(int(v) for v in rng.integers(20, 235, 3))
        x, y = (int(v) for v in rng.integers(0, 512, 2))
        if rng.random() < 0.5:
            cv2.circle(tex, (x, y), int(rng.integers(3, 22)), c, -1)
        else:
            x2, y2 = (int(v) for v in rng.integers(0, 512, 2))
            cv2.line(tex, (x, y), (x2, y2), c, int(rng.integers(1, 5)))
    blurred = cv2.GaussianBlur(tex, (3, 3), 0.8)
    texture_path = d / "demo_part.png"
    cv2.imwrite(str(texture_path), blurred)
    return mesh_path, texture_path


def _learn_config(scene: str, cfg: PeersBenchConfig, mesh: tuple[Path, Path | None] | None) -> Any:
    import rig
    from app import experiments as ex

    overrides: dict[str, Any] = {
        "window_px": cfg.window_px,
        "workers": cfg.workers,
        "prefilter": cfg.prefilter,
        "prefilter_sigma_px": cfg.prefilter_sigma_px,
    }

    def grid_for(d: Any) -> int | None:
        if cfg.grid is not None:
            return cfg.grid
        return cfg.grid_3dof if len(d.dofs) == 3 else None

    if scene == "mesh":
        if mesh is None:
            raise ValueError("the mesh scene needs a mesh")
        d = rig.scene_defaults("mesh")
        kw: dict[str, Any] = {
            "scene": "mesh",
            "dofs": tuple(d.dofs),
            "half_range": tuple(d.half_range),
            "grid": (grid_for(d) or d.grid,) * len(d.dofs),
            "window_px": cfg.window_px or d.window_px,
            "dims": min(d.dims, (grid_for(d) or d.grid) ** len(d.dofs) - 1),
            "mesh_path": str(mesh[0]),
            "texture_path": None if mesh[1] is None else str(mesh[1]),
            "workers": cfg.workers,
            "prefilter": cfg.prefilter,
            "prefilter_sigma_px": cfg.prefilter_sigma_px,
        }
        return ex.LearnConfig(**kw)
    d = rig.scene_defaults(scene)
    g = grid_for(d)
    if g is not None:
        overrides["grid"] = (g,) * len(d.dofs)
        overrides["dims"] = min(d.dims, g ** len(d.dofs) - 1)
    return ex.learn_config_for_scene(scene, **overrides)


def calibration_from_world(world: Any, window_px: int, *, probe_rad: float = 0.03) -> Calibration:
    """The TRUE calibration of the window at q = 0, from the rig's camera poses.

    ``P`` comes from the camera orientation (OpenCV frame: image u along
    camera x, v along camera y), the scale from ``world.metres_per_pixel()``
    and the rotation centre from the axis theta turns about: the fixed point
    of the camera's planar motion between q = 0 and q = (0, 0, 0, probe_rad),
    projected into the window.  Leaves the hand at q = 0.
    """
    from scipy.spatial.transform import Rotation

    from rig.frames import wxyz_to_xyzw

    world.move_to(np.zeros(4))
    cam = world.camera()
    s = float(world.metres_per_pixel())
    R = Rotation.from_quat(wxyz_to_xyzw(cam.wxyz)).as_matrix()  # columns: camera axes in world
    U, _, Vt = np.linalg.svd(R[:2, :2].T)  # world (x, y) -> camera (x, y), horizontal vectors
    P = U @ Vt
    look = np.asarray(cam.position) + R[:, 2] * s * cam.fx  # window centre on the object plane
    c0 = np.asarray(cam.position)[:2]
    world.move_to(np.array([0.0, 0.0, 0.0, probe_rad]))
    c1 = np.asarray(world.camera().position)[:2]
    world.move_to(np.zeros(4))
    Rz = np.array([[np.cos(probe_rad), -np.sin(probe_rad)], [np.sin(probe_rad), np.cos(probe_rad)]])
    axis_xy = np.linalg.solve(np.eye(2) - Rz, c1 - Rz @ c0)  # c1 = a + Rz (c0 - a)
    # window pixel indices: the window is cropped around the principal point
    pp = np.array(
        [
            cam.cx - round(cam.cx - window_px / 2) - 0.5,
            cam.cy - round(cam.cy - window_px / 2) - 0.5,
        ]
    )
    centre = pp + P @ (axis_xy - look[:2]) / s
    return Calibration(metres_per_pixel=s, P_image_world=P, centre_px=centre)


# --------------------------------------------------------------------- trials
def sample_trials(
    half_range: Sequence[float], n: int, out_of_range_fraction: float, rng: np.random.Generator
) -> list[tuple[np.ndarray, bool]]:
    """Trial displacements (m,) and whether each lies inside the learned box."""
    half = np.asarray(half_range, dtype=float)
    n_out = round(n * out_of_range_fraction)
    out: list[tuple[np.ndarray, bool]] = []
    for i in range(n):
        q = rng.uniform(-1.0, 1.0, half.size) * half
        inside = i >= n_out
        if not inside:
            k = int(rng.integers(half.size))
            q[k] = rng.choice([-1.0, 1.0]) * rng.uniform(1.3, 1.6) * half[k]
        out.append((q, inside))
    order = rng.permutation(n)
    return [out[i] for i in order]


@dataclass
class _Record:
    in_range: bool
    ok: bool
    err_mm: float = math.nan
    err_deg: float = math.nan
    ms: float = math.nan
    iterations: int | None = None


def _errors(est: Estimate, q_true: np.ndarray, dofs: Sequence[str]) -> tuple[float, float]:
    d = np.asarray(est.q, dtype=float) - q_true
    idx = {n: i for i, n in enumerate(dofs)}
    trans = [d[idx[k]] for k in ("x", "y", "z") if k in idx]
    err_mm = float(np.hypot.reduce(trans)) * 1e3 if trans else math.nan
    err_deg = float(abs(np.degrees(d[idx["theta"]]))) if "theta" in idx else math.nan
    return err_mm, err_deg


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    """mean / p95 / max (the documented keys) plus the median, over the finite values."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": None, "p95": None, "max": None, "median": None}
    return {
        "mean": float(v.mean()),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "median": float(np.median(v)),
    }


def _summarise(records: list[_Record], cfg: PeersBenchConfig) -> dict[str, Any]:
    inside = [r for r in records if r.in_range]
    good = 0
    for r in records:
        if r.in_range:
            rot_ok = not np.isfinite(r.err_deg) or r.err_deg <= cfg.tolerance_deg
            good += bool(r.ok and np.isfinite(r.err_mm) and r.err_mm <= cfg.tolerance_mm and rot_ok)
        else:
            good += not r.ok
    ms = np.asarray([r.ms for r in records if np.isfinite(r.ms)])
    out: dict[str, Any] = {
        "translation_error_mm": _stats([r.err_mm for r in inside]),
        "rotation_error_deg": _stats([r.err_deg for r in inside]),
        "estimate_ms": {
            "median": float(np.median(ms)) if ms.size else None,
            "p95": float(np.percentile(ms, 95)) if ms.size else None,
        },
        "converged_fraction": good / len(records),
        # the same errors over the in-range trials the method itself accepted (ok)
        "translation_error_mm_when_ok": _stats([r.err_mm for r in inside if r.ok]),
        "rotation_error_deg_when_ok": _stats([r.err_deg for r in inside if r.ok]),
        "trials": len(records),
        "in_range_trials": len(inside),
        "no_estimate": sum(1 for r in inside if not np.isfinite(r.err_mm)),
        "out_of_range_flagged": sum(1 for r in records if not r.in_range and not r.ok),
        "out_of_range_trials": sum(1 for r in records if not r.in_range),
    }
    its = [r.iterations for r in records if r.iterations is not None]
    if its:
        out["iterations"] = {
            "median": float(np.median(its)),
            "p95": float(np.percentile(its, 95)),
            "max": int(max(its)),
        }
    return out


@dataclass
class SceneRun:
    """One scene's results plus what the scaling table reuses."""

    methods: dict[str, dict[str, Any]]
    learn_config: Any
    images: np.ndarray
    query_images: list[np.ndarray]
    calibration: Calibration
    learn_s: float


def bench_scene(
    scene: str, cfg: PeersBenchConfig, mesh: tuple[Path, Path | None] | None = None
) -> SceneRun:
    """Learn ``scene`` and run every method on the same trials; see the module docstring."""
    import rig
    from app import experiments as ex
    from app.experiments.learning import rig_config, to_full_q

    lc = _learn_config(scene, cfg, mesh)
    dofs = tuple(lc.dofs)
    cfg.log(f"[{scene}] acquiring {lc.n_images} learning images ({lc.window_px} px)...")
    t0 = time.perf_counter()
    images = ex.acquire_images(lc)
    acquire_s = time.perf_counter() - t0
    learned = ex.fit_images(lc, images, acquire_s=acquire_s)
    model = learned.model
    qs = ex.grid_points(lc)
    half = np.asarray(lc.half_range)
    rng = np.random.default_rng([cfg.seed, len(scene)])
    trials = sample_trials(lc.half_range, cfg.trials, cfg.out_of_range_fraction, rng)
    records: dict[str, list[_Record]] = {m: [] for m in METHODS}
    queries: list[np.ndarray] = []
    with rig.World(rig_config(lc)) as world, single_threaded():
        world.move_to(to_full_q(np.zeros(len(dofs)), dofs))
        desired = world.window()
        cal = calibration_from_world(world, lc.window_px)
        hr = tuple(float(h) for h in half)
        one_shot: dict[str, Estimator] = {
            "eigenspace": EigenspaceEstimator(model, dofs=dofs),
            "template": TemplateMatcher(images, qs, dofs=dofs),
            "phase_correlation": PhaseCorrelation(
                desired, dofs=dofs, calibration=cal, half_range=hr
            ),
            "ecc": ECCAlignment(desired, dofs=dofs, calibration=cal, half_range=hr),
        }
        servo = PhotometricServo(
            images,
            qs,
            desired,
            dofs=dofs,
            half_range=tuple(half),
            max_iterations=cfg.photometric_max_iterations,
        )
        reference = ReferenceEigenspace(model, dofs=dofs)
        reference_records: list[_Record] = []
        cfg.log(f"[{scene}] {cfg.trials} trials x {len(METHODS)} methods...")
        names = list(one_shot)
        for i, (q_true, inside) in enumerate(trials):
            q4 = to_full_q(q_true, dofs)
            try:
                world.move_to(q4)
            except rig.Unreachable:
                continue
            image = world.window()
            if inside and len(queries) < cfg.scaling_queries:
                queries.append(image)
            # a rotating order: whoever runs first after the render finds the caches coldest
            # (pcb, interleaved: ECC 0.91 ms first against 0.83 ms after the others, which share
            # OpenCV's code; the eigenspace 0.126 against 0.120), so each method is first as often
            start = i % len(one_shot)
            for name in names[start:] + names[:start]:
                est = one_shot[name]
                t1 = time.perf_counter()
                e = est.estimate(image)
                ms = (time.perf_counter() - t1) * 1e3
                err_mm, err_deg = _errors(e, q_true, dofs)
                records[name].append(_Record(inside, e.ok, err_mm, err_deg, ms))
            e = _servo(servo, world, q4, image, dofs, to_full_q)
            err_mm, err_deg = _errors(e, q_true, dofs)
            ms = float(e.info.get("compute_s", math.nan)) * 1e3
            its = int(e.info.get("iterations", 0))
            records["photometric"].append(_Record(inside, e.ok, err_mm, err_deg, ms, its))
            # last, untimed: the eigenspace's reference locate on the same image (it runs
            # after every timed method, so it changes none of their caches)
            e = reference.estimate(image)
            reference_records.append(_Record(inside, e.ok, *_errors(e, q_true, dofs)))
            if (i + 1) % max(1, cfg.trials // 5) == 0:
                cfg.log(f"[{scene}]   {i + 1}/{cfg.trials} trials")
    methods = {m: _summarise(records[m], cfg) for m in METHODS}
    methods["phase_correlation"]["note"] = "translation only (theta not estimated)"
    for m in ("phase_correlation", "ecc", "photometric"):
        methods[m]["given_true_calibration"] = m != "photometric"
    methods["photometric"]["note"] = (
        "closed loop: error is the residual after servoing; estimate_ms excludes renders"
    )
    methods["eigenspace"].update(_reference_summary(methods["eigenspace"], reference_records, cfg))
    return SceneRun(methods, lc, images, queries, cal, learned.learn_s)


def _reference_summary(
    fast: dict[str, Any], records: list[_Record], cfg: PeersBenchConfig
) -> dict[str, Any]:
    """The eigenspace entry's ``reference`` (the float64 reference locate on the same trials,
    :class:`app.peers.eigen.ReferenceEigenspace`, untimed) and ``vs_reference``: the
    relative difference of the mean errors, (eigenspace - reference) / reference."""
    ref = _summarise(records, cfg)
    del ref["estimate_ms"]  # not timed: it runs after the timed methods
    ref["method"] = "float64 projection, exhaustive nearest dense sample, search.refine"

    def rel(key: str) -> float | None:
        a, b = fast[key]["mean"], ref[key]["mean"]
        return None if a is None or not b else (a - b) / b

    return {
        "reference": ref,
        "vs_reference": {
            "translation_error_mean": rel("translation_error_mm"),
            "rotation_error_mean": rel("rotation_error_deg"),
        },
    }


def _servo(
    servo: PhotometricServo, world: Any, q4: np.ndarray, image: np.ndarray, dofs, to_full_q
) -> Estimate:
    import rig

    state = {"cmd": q4.copy()}

    def move(dq: np.ndarray) -> np.ndarray:
        state["cmd"] = state["cmd"] + to_full_q(dq, dofs)
        world.move_to(state["cmd"])
        return world.window()

    try:
        return servo.servo(image, move)
    except rig.Unreachable as exc:
        return Estimate(
            q=np.full(len(dofs), np.nan), ok=False, info={"reason": f"unreachable: {exc}"}
        )


# --------------------------------------------------------------------- scaling
def scaling_table(run: SceneRun, cfg: PeersBenchConfig) -> list[dict[str, Any]]:
    """Locate time vs manifold size for exhaustive search, KD-tree and the shipped method."""
    import eigenspace
    from app.experiments.learning import grid_axes

    lc = run.learn_config
    m = len(lc.dofs)
    rows: list[dict[str, Any]] = []
    queries = run.query_images or [run.images[len(run.images) // 2]]
    prefilter = (
        None if lc.prefilter is None else {"kind": lc.prefilter, "sigma_px": lc.prefilter_sigma_px}
    )
    for target in cfg.scaling_points:
        per_axis = max(2, round(target ** (1.0 / m)))
        cfg.log(f"[scaling] fitting a manifold of {per_axis**m} points...")
        model = eigenspace.fit(
            run.images, grid_axes(lc), dims=lc.dims, density=per_axis, prefilter=prefilter
        )
        points = int(model.manifold_points.shape[0])
        calls = {
            "exhaustive": lambda im, mo=model: mo.locate(im, search="exhaustive", refine=False),
            "kdtree": lambda im, mo=model: mo.locate(im, search="index", refine=False),
            "eigenspace": lambda im, mo=model: mo.locate(im),
        }
        with single_threaded():
            for name, call in calls.items():
                call(queries[0])  # warm-up
                times = []
                for im in queries:
                    t0 = time.perf_counter()
                    call(im)
                    times.append((time.perf_counter() - t0) * 1e3)
                rows.append(
                    {"points": points, "method": name, "locate_ms": float(np.median(times))}
                )
        del model
    return rows


# --------------------------------------------------------------------- targets
def targets(result: dict[str, Any]) -> list[tuple[str, bool | None, str]]:
    """The issue's targets, each as (description, met or None if not measured, detail)."""
    out: list[tuple[str, bool | None, str]] = []
    scenes = result["scenes"]

    def mean(scene: str, m: str) -> float | None:
        return scenes[scene][m]["translation_error_mm"]["mean"]

    def med_ms(scene: str, m: str) -> float | None:
        return scenes[scene][m]["estimate_ms"]["median"]

    if "hole-slot" in scenes:
        e = mean("hole-slot", "eigenspace")
        for m in ("ecc", "phase_correlation"):
            b = mean("hole-slot", m)
            ok = None if e is None else (b is None or e < b)
            out.append(
                (f"hole-slot: eigenspace more accurate than {m}", ok, f"{_f(e)} vs {_f(b)} mm")
            )
        re, rb = (
            scenes["hole-slot"][m]["rotation_error_deg"]["mean"] for m in ("eigenspace", "ecc")
        )
        out.append(
            (
                "hole-slot: eigenspace rotation more accurate than ecc",
                None if re is None else (rb is None or re < rb),
                f"{_f(re)} vs {_f(rb)} deg",
            )
        )
        te, tb = med_ms("hole-slot", "eigenspace"), med_ms("hole-slot", "ecc")
        ratio = None if not te or tb is None else tb / te
        out.append(
            (
                "hole-slot: eigenspace >= 10x faster than ecc",
                None if ratio is None else ratio >= 10,
                f"{_f(ratio)}x",
            )
        )
    if "pcb" in scenes:
        e = mean("pcb", "eigenspace")
        base: dict[str, float] = {}
        for m in METHODS[1:]:
            v = mean("pcb", m)
            if v is not None:
                base[m] = v
        if base and e is not None:
            best = min(base, key=base.__getitem__)
            out.append(
                (
                    f"pcb: eigenspace within 2x of the best baseline ({best})",
                    e <= 2 * base[best],
                    f"{_f(e)} vs {_f(base[best])} mm",
                )
            )
            te, tb = med_ms("pcb", "eigenspace"), med_ms("pcb", best)
            ratio = None if not te or tb is None else tb / te
            out.append(
                (
                    f"pcb: eigenspace >= 10x faster than {best}",
                    None if ratio is None else ratio >= 10,
                    f"{_f(ratio)}x",
                )
            )
    # issue 14: the median estimate right after a render (cold caches), one thread
    for scene, limit_ms in (("pcb", 0.15), ("hole-slot", 0.3)):
        if scene not in scenes:
            continue
        te, tb = med_ms(scene, "eigenspace"), med_ms(scene, "ecc")
        out.append(
            (
                f"{scene}: eigenspace median estimate time after a render <= {limit_ms} ms",
                None if te is None else te <= limit_ms,
                f"{_f(te)} ms",
            )
        )
        ratio = None if not te or tb is None else tb / te
        out.append(
            (
                f"{scene}: eigenspace >= 8x faster than ecc",
                None if ratio is None else ratio >= 8,
                f"{_f(ratio)}x",
            )
        )
    # issue 14: no loss of accuracy, computed against the reference locate on the same images
    for scene in ("pcb", "hole-slot"):
        if scene not in scenes:
            continue
        ev = scenes[scene]["eigenspace"]
        ref, vs = ev.get("reference"), ev.get("vs_reference") or {}
        rel = vs.get("translation_error_mean")
        detail = (
            "no reference in this results file"
            if ref is None
            else f"{_f(mean(scene, 'eigenspace'))} vs {_f(ref['translation_error_mm']['mean'])} mm"
            + ("" if rel is None else f" ({100 * rel:+.2f} %)")
        )
        out.append(
            (
                f"{scene}: eigenspace mean error within 5% of the float64 reference locate's "
                "(same images)",
                None if rel is None else rel <= 0.05,
                detail,
            )
        )
    rows = [r for r in result["scaling"] if r["method"] == "eigenspace"]
    if rows:
        by = {r["points"]: r["locate_ms"] for r in rows}
        lo = min(by, key=lambda p: abs(math.log10(p) - 4))
        hi = max(by)
        if hi > lo:
            ratio = by[hi] / by[lo]
            out.append(
                (
                    f"locate time x{ratio:.2f} from {lo} to {hi} points (target <= 3x, 1e4 -> 1e6)",
                    ratio <= 3 if hi >= 10**6 and abs(math.log10(lo) - 4) < 0.1 else None,
                    f"{by[lo]:.3f} -> {by[hi]:.3f} ms",
                )
            )
    return out


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3g}"


def format_table(result: dict[str, Any]) -> str:
    """The human-readable tables (per scene, scaling, targets)."""
    lines = [
        "Baselines phase_correlation / ecc are GIVEN the true pixel scale and image/robot axis",
        "mapping (the eigenspace needs neither). photometric: closed loop, ms excludes renders.",
        "Every method timed single-threaded (OpenBLAS and OpenCV limited to one thread).",
    ]
    for scene, methods in result["scenes"].items():
        lines.append("")
        lines.append(f"scene {scene}")
        lines.append(
            f"  {'method':<18} {'mm mean':>8} {'med':>7} {'p95':>7} {'max':>7}  {'deg mean':>8} {'p95':>6} {'max':>6}"
            f"  {'ok frac':>7}  {'ms med':>7} {'p95':>7}  {'iters':>5}"
        )
        for m, s in methods.items():
            t, r, ms = s["translation_error_mm"], s["rotation_error_deg"], s["estimate_ms"]
            its = s.get("iterations", {}).get("median")
            lines.append(
                f"  {m:<18} {_f(t['mean']):>8} {_f(t.get('median')):>7} {_f(t['p95']):>7} {_f(t['max']):>7}  {_f(r['mean']):>8} {_f(r['p95']):>6} {_f(r['max']):>6}"
                f"  {s['converged_fraction']:>7.2f}  {_f(ms['median']):>7} {_f(ms['p95']):>7}  {_f(its):>5}"
            )
            ref = s.get("reference")
            if ref is not None:  # the float64 reference locate on the same images, untimed
                t, r = ref["translation_error_mm"], ref["rotation_error_deg"]
                lines.append(
                    f"  {'  float64 ref':<18} {_f(t['mean']):>8} {_f(t.get('median')):>7} {_f(t['p95']):>7} {_f(t['max']):>7}  {_f(r['mean']):>8} {_f(r['p95']):>6} {_f(r['max']):>6}"
                    f"  {ref['converged_fraction']:>7.2f}  {'-':>7} {'-':>7}  {'-':>5}"
                )
    if result["scaling"]:
        lines.append("")
        lines.append("locate time [ms, median] vs manifold size")
        sizes = sorted({r["points"] for r in result["scaling"]})
        lines.append("  " + f"{'method':<12}" + "".join(f"{p:>11}" for p in sizes))
        for m in SCALING_METHODS:
            by = {r["points"]: r["locate_ms"] for r in result["scaling"] if r["method"] == m}
            lines.append("  " + f"{m:<12}" + "".join(f"{_f(by.get(p)):>11}" for p in sizes))
    tg = targets(result)
    if tg:
        lines.append("")
        lines.append("targets")
        for desc, ok, detail in tg:
            verdict = "n/a" if ok is None else ("MET" if ok else "MISSED")
            lines.append(f"  [{verdict:>6}] {desc}: {detail}")
    return "\n".join(lines)


def run_bench(cfg: PeersBenchConfig) -> dict[str, Any]:
    """Run the whole benchmark; returns the documented JSON layout."""
    scenes: dict[str, Any] = {}
    first: SceneRun | None = None
    with tempfile.TemporaryDirectory(prefix="eigenservo-peers-") as tmp:
        mesh: tuple[Path, Path | None] | None = None
        if "mesh" in cfg.scenes:
            # the user's own mesh (its own appearance unless a texture is given), else a demo
            mesh = (
                (Path(cfg.mesh_path), None if cfg.texture_path is None else Path(cfg.texture_path))
                if cfg.mesh_path is not None
                else write_demo_mesh(tmp, seed=cfg.seed)
            )
        for scene in cfg.scenes:
            run = bench_scene(scene, cfg, mesh)
            scenes[scene] = run.methods
            if first is None or scene == "pcb":  # the scaling table uses pcb (or the first scene)
                first = run
        scaling = scaling_table(first, cfg) if cfg.scaling_points and first is not None else []
    return {"scenes": scenes, "scaling": scaling}


# --------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``eigenservo bench peers``."""
    parser.add_argument("--quick", action="store_true", help="a small version (a few minutes)")
    parser.add_argument("--json", metavar="OUT", help="write the results JSON here")
    parser.add_argument(
        "--scenes",
        default=",".join(BENCH_SCENES),
        help="comma-separated scenes among pcb, hole-slot, socket, mesh (default: %(default)s)",
    )
    parser.add_argument(
        "--mesh", metavar="FILE", help="the mesh scene's object (default: a generated demo part)"
    )
    parser.add_argument("--texture", metavar="IMG", help="texture for --mesh (default: its own)")
    parser.add_argument(
        "--trials", type=int, default=None, help="trials per scene (default 200; quick 12)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the trial displacements")
    parser.add_argument(
        "--grid", type=int, default=None, help="learning samples per dof (default: the scene's)"
    )
    parser.add_argument(
        "--window-px", type=int, default=None, help="window side (default: the scene's)"
    )
    parser.add_argument(
        "--out-of-range-fraction", type=float, default=0.2, help="share of trials beyond the range"
    )
    parser.add_argument(
        "--scaling-points",
        default=None,
        help="comma-separated manifold sizes (default 1000,10000,100000,1000000; 'none' to skip)",
    )
    parser.add_argument(
        "--prefilter",
        choices=("gaussian", "highpass"),
        default=None,
        help="the eigenspace's image prefilter (default: none, as the experiments)",
    )
    parser.add_argument(
        "--prefilter-sigma-px", type=float, default=1.0, help="its Gaussian sigma [px]"
    )
    parser.add_argument("--workers", type=int, default=None, help="acquisition processes")


def _config_from_args(args: argparse.Namespace) -> PeersBenchConfig:
    scenes = tuple(s.strip() for s in str(args.scenes).split(",") if s.strip())
    kw: dict[str, Any] = {
        "scenes": scenes,
        "seed": args.seed,
        "grid": args.grid,
        "window_px": args.window_px,
        "out_of_range_fraction": args.out_of_range_fraction,
        "workers": args.workers,
        "prefilter": args.prefilter,
        "prefilter_sigma_px": args.prefilter_sigma_px,
        "mesh_path": args.mesh,
        "texture_path": args.texture,
        "log": lambda msg: print(msg, file=sys.stderr, flush=True),
    }
    if args.trials is not None:
        kw["trials"] = args.trials
    if args.scaling_points is not None:
        sp = str(args.scaling_points).strip().lower()
        kw["scaling_points"] = (
            () if sp in ("", "none") else tuple(int(float(v)) for v in sp.split(","))
        )
    return quick_config(**kw) if args.quick else PeersBenchConfig(**kw)


def run(args: argparse.Namespace) -> int:
    """Run ``bench peers``; prints the table, writes ``--json``; 2 on bad input."""
    try:
        cfg = _config_from_args(args)
    except ValueError as exc:
        print(f"eigenservo bench peers: {exc}", file=sys.stderr)
        return 2
    from app.experiments import ConfigError
    from app.experiments.provenance import RunRecord, command_line

    record = RunRecord(command_line("bench peers", __file__))
    try:
        result = run_bench(cfg)
    except ConfigError as exc:
        print(f"eigenservo bench peers: {exc}", file=sys.stderr)
        return 2
    result["config"] = {k: v for k, v in asdict(cfg).items() if k != "log"}
    result["provenance"] = record.finish(trials=cfg.trials, quick=bool(args.quick))
    print(format_table(result))
    if args.json:
        print(f"wrote {write_json_atomic(args.json, result)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m app.peers.bench``."""
    parser = argparse.ArgumentParser(
        prog="python -m app.peers.bench", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
