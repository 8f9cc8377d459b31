"""``eigenservo bench basin``: the convergence basin of the eigenspace closed loop and of photometric servoing.

For each start offset ``s`` (0.25x to 2x the learned box) and each of
``trials`` directions, the hand starts at ``q = s * half_range * u`` with
``u`` on the surface of the unit box (uniform in [-1, 1]^m, scaled so that
its largest component is +-1: at least one DOF starts exactly ``s`` half
ranges out; the same directions at every offset).  Every method then servoes
from there in the same rig world, sensor noise on, and a start succeeds when
the true final error is under ``tolerance_mm`` and ``tolerance_deg`` (the
norms over the translation and over the rotation DOF) after at most
``max_moves`` moves:

- ``eigenspace`` -- the engine's closed loop (:func:`app.experiments.positioning.run_trial`:
  locate, move by minus the estimate, until the estimate is below the
  positioning tolerance; an image judged out of range is never acted on),
  with the model's fine model after the first move when one is given;
- ``photometric`` -- :class:`app.peers.photometric6.LuminanceServo`, the in-house
  luminance interaction matrix with the adapted Levenberg-Marquardt law;
- ``visp`` -- ViSP's ``vpFeatureLuminance`` and its fixed-``mu`` law through
  the compiled helper (:mod:`app.peers.visp`), skipped with the reason when
  ``libvisp-dev`` is not installed.

Both photometric peers are given what the method needs and the eigenspace
does not: the interaction matrix at the desired image with the simulator's
true depth (``World.window_depth``), the window's intrinsics and the camera
Jacobian of the robot's DOF (from its true kinematics).  They stop when a
commanded step is below the positioning tolerance.

JSON: ``{"offsets": [...], "methods": {NAME: {"success": [...],
"final_error_mm": [...], "final_error_deg": [...], "moves": [...],
"ms_per_move": ...}}, "config": {...}, "skipped": {NAME: reason},
"provenance": {...}}`` (the last three only beside the issue's shape), per
offset: the success fraction, the median final errors and, over the starts
that succeeded, the median number of moves after which the true error was
first within the tolerance (None when none succeeded); ``ms_per_move`` is
the median computation per move (renders excluded).  A
PNG of the success curves goes to the run folder.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

import rig
from eigenspace.threads import blas_threads

from .config import ANGLE_DOFS, LearnConfig, PositionConfig
from .learning import LoadedModel, config_of, load_model, rig_config, to_full_q
from .positioning import cascade_stages, run_trial

__all__ = [
    "BASIN_METHODS",
    "REACH_LEVEL",
    "REACH_RATIO_TARGET",
    "BasinConfig",
    "basin",
    "basin_starts",
    "plot_basin",
    "reach",
    "reach_ratio",
]

Method = Literal["eigenspace", "photometric", "visp"]
BASIN_METHODS: tuple[Method, ...] = ("eigenspace", "photometric", "visp")
DEFAULT_OFFSETS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
#: The issue's basin target: at this success rate the eigenspace reaches at
#: least this many times farther than photometric servoing.
REACH_LEVEL = 0.95
REACH_RATIO_TARGET = 2.0


@dataclass(frozen=True)
class BasinConfig:
    """What ``bench basin`` runs.

    Attributes
    ----------
    offsets : tuple of float
        Start offsets in units of the learned half range (0.25 .. 2 by default).
    trials : int
        Start directions per offset.
    max_moves : int
        Moves allowed to each method.
    tolerance_mm, tolerance_deg : float
        Success: final translation error norm and rotation error norm below these.
    stop_mm, stop_deg : float
        Every method stops once its own estimate (the eigenspace's located q, a
        photometric peer's commanded step) is below these (norms over the
        translation and the rotation DOF for the eigenspace, per DOF for the
        peers); below the noise floor a loop would only spend its moves.
    methods : tuple of str
        Among ``BASIN_METHODS``.
    seed : int
        Seed of the start directions.
    noise : bool
        Sensor noise on.
    gain : float
        Photometric peers: lambda of the control law.
    mu : float
        Photometric peers: Levenberg-Marquardt damping (of the first move for
        the in-house peer, which adapts it; fixed for ViSP's law).
    border_px : int
        Photometric peers: window pixels left out at each edge.
    """

    offsets: tuple[float, ...] = DEFAULT_OFFSETS
    trials: int = 50
    max_moves: int = 10
    tolerance_mm: float = 0.05
    tolerance_deg: float = 0.05
    stop_mm: float = 0.01
    stop_deg: float = 0.01
    methods: tuple[str, ...] = BASIN_METHODS
    seed: int = 0
    noise: bool = True
    gain: float = 1.0
    mu: float = 0.01
    border_px: int = 10
    log: Callable[[str], None] = field(default=lambda msg: None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.offsets or any(not (math.isfinite(s) and 0 < s <= 10) for s in self.offsets):
            raise ValueError(f"offsets must be in (0, 10] box half ranges, got {self.offsets}")
        if not 1 <= self.trials <= 100_000:
            raise ValueError(f"trials must be in 1..100000, got {self.trials}")
        if not 1 <= self.max_moves <= 1000:
            raise ValueError(f"max_moves must be in 1..1000, got {self.max_moves}")
        if not (min(self.tolerance_mm, self.tolerance_deg, self.stop_mm, self.stop_deg) > 0):
            raise ValueError("tolerances must be positive")
        bad = [m for m in self.methods if m not in BASIN_METHODS]
        if bad or not self.methods or len(set(self.methods)) != len(self.methods):
            raise ValueError(
                f"methods must be distinct, among {', '.join(BASIN_METHODS)}; got {self.methods}"
            )
        if not 0 < self.gain <= 2:
            raise ValueError(f"gain must be in (0, 2], got {self.gain}")
        if self.mu < 0:
            raise ValueError(f"mu must be >= 0, got {self.mu}")

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("log")
        return d


def basin_starts(
    half_range: np.ndarray, offsets: Sequence[float], trials: int, seed: int
) -> np.ndarray:
    """Start displacements (len(offsets), trials, m) over the learned DOF [m, rad].

    Direction j is ``u_j`` uniform in [-1, 1]^m scaled to unit max-norm (the same
    at every offset); start (i, j) is ``offsets[i] * half_range * u_j``.
    """
    half = np.asarray(half_range, dtype=np.float64)
    rng = np.random.default_rng([seed, 0xBA5])
    u = rng.uniform(-1.0, 1.0, (trials, len(half)))
    u /= np.max(np.abs(u), axis=1, keepdims=True)
    return np.asarray(offsets, dtype=np.float64)[:, None, None] * u[None] * half


@dataclass
class _Outcome:
    error_mm: float
    error_deg: float
    moves_to_tolerance: int | None  # moves after which the true error was first within tolerance
    ms_per_move: float


def _q_errors(q: np.ndarray) -> tuple[float, float]:
    """(translation norm [mm], rotation norm [deg]) of a full q (x, y, z, angles...)."""
    q = np.asarray(q, float)
    return float(np.linalg.norm(q[:3]) * 1e3), float(np.degrees(np.linalg.norm(q[3:])))


def _errors(world: Any, dofs: tuple[str, ...]) -> tuple[float, float]:
    return _q_errors(world.hand_q(dofs))


def _T_world_camera(world: Any) -> np.ndarray:
    c = world.camera()
    w, x, y, z = c.wxyz
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = c.position
    return T


def _photometric_inputs(world: Any, learn: LearnConfig) -> dict[str, Any]:
    """Desired image, true depth, intrinsics and camera Jacobian at q = 0 (the peers' inputs)."""
    from app.peers.photometric6 import WindowIntrinsics, camera_jacobian

    dofs = learn.dofs
    K = world.window_intrinsics()
    if len(K) != 1:
        raise ValueError("photometric servoing takes one window; the model has several (--windows)")

    def pose(q: np.ndarray) -> np.ndarray:
        world.move_to(to_full_q(q, dofs), teleport=True)
        return _T_world_camera(world)

    # rad, m: large against the IK error (~1 um), small against the box (central differences)
    steps = [1e-3 if d in ANGLE_DOFS else 1e-4 for d in dofs]
    J = camera_jacobian(pose, len(dofs), steps)
    world.move_to(to_full_q(np.zeros(len(dofs)), dofs), teleport=True)
    return {
        "desired": world.window(),
        "depth": world.window_depth(),
        "intrinsics": WindowIntrinsics(K[0].fx, K[0].fy, K[0].cx, K[0].cy),
        "jacobian": J,
    }


def _make_peer(
    method: str,
    inputs: dict[str, Any],
    learn: LearnConfig,
    config: BasinConfig,
    pos: PositionConfig,
) -> Any:
    from app.peers.photometric6 import LuminanceServo

    # the same stop as the eigenspace's: a commanded step below the stop tolerance
    tol = np.array([pos.tolerance_rad if d in ANGLE_DOFS else pos.tolerance_m for d in learn.dofs])
    kw = dict(
        dofs=learn.dofs, gain=config.gain, mu=config.mu, border=config.border_px,
        max_moves=config.max_moves, step_tol=tol,
    )  # fmt: skip
    args = (inputs["desired"], inputs["depth"], inputs["intrinsics"], inputs["jacobian"])
    if method == "photometric":
        return LuminanceServo(*args, **kw)  # type: ignore[arg-type]
    from app.peers.visp import ViSPLuminanceServo

    return ViSPLuminanceServo(*args, **kw)  # type: ignore[arg-type]


class _Unreachable(Exception):
    pass


def _servo_trial(
    world: Any, peer: Any, learn: LearnConfig, q0: np.ndarray, config: BasinConfig
) -> _Outcome:
    dofs = learn.dofs
    commanded = to_full_q(q0, dofs)
    world.move_to(commanded, teleport=True)
    moves = 0
    first: int | None = None

    def move(dq: np.ndarray) -> np.ndarray:
        nonlocal commanded, moves, first
        target = commanded + to_full_q(dq, dofs)
        try:
            world.move_to(target, teleport=True)
        except rig.Unreachable as exc:
            raise _Unreachable from exc
        commanded = target
        moves += 1
        if first is None and _within(config, *_errors(world, dofs)):
            first = moves
        return np.asarray(world.window())

    ms = float("nan")
    try:
        est = peer.servo(world.window(), move)
        ms = float(est.info["ms_per_move"])
    except _Unreachable:
        pass  # diverged out of the workspace: judged where it stopped
    e_mm, e_deg = _errors(world, dofs)
    return _Outcome(e_mm, e_deg, first, ms)


def _within(config: BasinConfig, error_mm: float, error_deg: float) -> bool:
    return error_mm < config.tolerance_mm and error_deg < config.tolerance_deg


def _eigen_trial(
    world: Any,
    loaded: LoadedModel,
    pos: PositionConfig,
    index: int,
    q0: np.ndarray,
    config: BasinConfig,
) -> _Outcome:
    learn = loaded.config
    try:
        rec = run_trial(
            world, loaded.model, learn, pos, index, q_start=to_full_q(q0, learn.dofs),
            fine_model=loaded.fine,
        )  # fmt: skip
    except rig.Unreachable:
        e_mm, e_deg = _errors(world, learn.dofs)
        return _Outcome(e_mm, e_deg, None, float("nan"))
    e_mm, e_deg = _errors(world, learn.dofs)
    ms = 1e3 * float(np.median(rec.locate_s)) if rec.locate_s else float("nan")
    # step k's image was taken after k moves; the end pose follows the last move
    poses = [s.q_true for s in rec.steps]
    if rec.iterations == len(poses):
        poses.append(rec.q_end)
    first = next((k for k, q in enumerate(poses) if _within(config, *_q_errors(q))), None)
    return _Outcome(e_mm, e_deg, first, ms)


def learned_text(learn: LearnConfig) -> str:
    """How a model was learned, in one phrase (for the report): poses, box, window, dims."""
    box = ", ".join(
        f"{d} +-{math.degrees(h):g} deg" if d in ANGLE_DOFS else f"{d} +-{h * 1e3:g} mm"
        for d, h in zip(learn.dofs, learn.half_range, strict=True)
    )
    poses = (
        f"{learn.samples} sobol poses"
        if learn.sampling == "sobol"
        else "x".join(str(g) for g in learn.grid) + " grid"
    )
    pre = f", prefilter {learn.prefilter}" if learn.prefilter else ""
    return f"{poses} over {box}, {learn.window_px} px, {learn.dims}-D{pre}"


def _median(values: list[float]) -> float | None:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def basin(model: LoadedModel | str | Path, config: BasinConfig) -> dict[str, Any]:
    """Run the basin benchmark (see the module docstring); returns the JSON dict."""
    loaded = model if isinstance(model, LoadedModel) else load_model(model)
    learn = loaded.config
    half = np.asarray(learn.half_range, dtype=np.float64)
    starts = basin_starts(half, config.offsets, config.trials, config.seed)
    pos = PositionConfig(
        trials=1, mode="closed_loop", max_iterations=config.max_moves, noise=config.noise,
        workers=1, tolerance_m=config.stop_mm * 1e-3, tolerance_rad=math.radians(config.stop_deg),
    )  # fmt: skip
    skipped: dict[str, str] = {}
    methods: dict[str, Any] = {}
    # one BLAS thread, as the positioning workers: a multithreaded OpenBLAS on a
    # busy machine turns a sub-millisecond locate into tens of milliseconds
    with rig.World(rig_config(learn, noise=config.noise)) as world, blas_threads(1):
        peers: dict[str, Any] = {}
        if any(m != "eigenspace" for m in config.methods):
            inputs = _photometric_inputs(world, learn)
            for m in config.methods:
                if m == "eigenspace":
                    continue
                try:
                    peers[m] = _make_peer(m, inputs, learn, config, pos)
                except Exception as exc:
                    from app.peers.visp import ViSPUnavailable

                    if m == "visp" and isinstance(exc, ViSPUnavailable):
                        skipped[m] = str(exc)
                        config.log(f"visp: skipped: {exc}")
                        continue
                    raise
        try:
            for m in config.methods:
                if m in skipped:
                    continue
                t0 = time.perf_counter()
                per: dict[str, list[Any]] = {
                    k: [] for k in ("success", "final_error_mm", "final_error_deg", "moves")
                }
                ms_all: list[float] = []
                for i, s in enumerate(config.offsets):
                    outs = []
                    for j in range(config.trials):
                        q0 = starts[i, j]
                        if m == "eigenspace":
                            outs.append(_eigen_trial(world, loaded, pos, j, q0, config))
                        else:
                            outs.append(_servo_trial(world, peers[m], learn, q0, config))
                    ok = [_within(config, o.error_mm, o.error_deg) for o in outs]
                    per["success"].append(float(np.mean(ok)))
                    per["final_error_mm"].append(_median([o.error_mm for o in outs]))
                    per["final_error_deg"].append(_median([o.error_deg for o in outs]))
                    per["moves"].append(
                        _median(
                            [
                                float(o.moves_to_tolerance or 0)
                                for o, y in zip(outs, ok, strict=True)
                                if y
                            ]
                        )
                    )
                    ms_all += [o.ms_per_move for o in outs]
                    config.log(
                        f"{m:>12} offset {s:g}x: success {per['success'][-1]:.2f}, "
                        f"median error {per['final_error_mm'][-1]:.4f} mm "
                        f"{per['final_error_deg'][-1]:.4f} deg, moves {per['moves'][-1]}"
                    )
                methods[m] = {**per, "ms_per_move": _median(ms_all)}
                config.log(f"{m}: {time.perf_counter() - t0:.0f} s")
        finally:
            for p in peers.values():
                close = getattr(p, "close", None)
                if close is not None:
                    close()
    return {
        "offsets": [float(s) for s in config.offsets],
        "methods": methods,
        "config": {
            **config.to_json(),
            "scene": learn.scene,
            "robot": learn.robot,
            "dofs": list(learn.dofs),
            "half_range": [
                math.degrees(h) if d in ANGLE_DOFS else h * 1e3
                for d, h in zip(learn.dofs, half, strict=True)
            ],
            "half_range_units": ["deg" if d in ANGLE_DOFS else "mm" for d in learn.dofs],
            "window_px": learn.window_px,
            "fine_model": loaded.fine is not None,
            "learned": learned_text(learn),
            "fine_learned": None
            if loaded.fine is None
            else "; ".join(learned_text(config_of(f)) for f in cascade_stages(loaded.fine)),
        },
        "skipped": skipped,
    }


def reach(
    offsets: Sequence[float], success: Sequence[float], level: float = REACH_LEVEL
) -> float | None:
    """The largest offset up to which every measured offset succeeds at ``level`` or better.

    None when even the smallest offset falls short (the reach is below it).
    """
    out = None
    for s, r in sorted(zip(offsets, success, strict=True)):
        if r < level:
            break
        out = float(s)
    return out


def reach_ratio(data: dict[str, Any], peer: str) -> tuple[float | None, bool]:
    """Eigenspace reach over ``peer``'s reach, and whether it is only a lower bound.

    When the peer falls short at the smallest offset its reach is below it, so the
    ratio is at least eigenspace reach / smallest offset (``True``: a bound).
    None when the eigenspace itself reaches no offset.
    """
    offs = data["offsets"]
    eig = reach(offs, data["methods"]["eigenspace"]["success"])
    other = reach(offs, data["methods"][peer]["success"])
    if eig is None:
        return None, False
    if other is None:
        return eig / min(offs), True
    return eig / other, False


def plot_basin(data: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Success rate against start offset, one curve per method (PNG)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for name, r in data["methods"].items():
        ax.plot(data["offsets"], np.asarray(r["success"]) * 100, marker="o", label=name)
    ax.axhline(95, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("start offset [x learned half range]")
    ax.set_ylabel("success [%]")
    ax.set_ylim(-3, 103)
    c = data["config"]
    ax.set_title(
        f"{c['scene']} ({c['robot']}, {','.join(c['dofs'])}): error < {c['tolerance_mm']:g} mm, "
        f"{c['tolerance_deg']:g} deg in {c['max_moves']} moves",
        fontsize=9,
    )
    ax.legend(fontsize=8, loc="upper right")  # success falls with the offset: that corner is clear
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_table(data: dict[str, Any]) -> str:
    """The success table: one row per offset, one column per method."""
    names = list(data["methods"])
    head = "offset " + "".join(f"{n:>14}" for n in names)
    rows = [head]
    for i, s in enumerate(data["offsets"]):
        rows.append(
            f"{s:>5g}x "
            + "".join(f"{data['methods'][n]['success'][i] * 100:>13.0f}%" for n in names)
        )
    ms = " ".join(
        f"{n} {data['methods'][n]['ms_per_move']:.2f}"
        for n in names
        if data["methods"][n]["ms_per_move"] is not None
    )
    rows.append(f"ms per move: {ms}")
    for n, why in data.get("skipped", {}).items():
        rows.append(f"{n}: skipped: {why}")
    return "\n".join(rows)


# ------------------------------------------------------------------ command line


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise ValueError(f"--offsets takes comma-separated numbers, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = BasinConfig()
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    parser.add_argument(
        "--fine-model", metavar="FINE.npz[,...]",
        help="eigenspace: models of the same scene over smaller boxes, coarse to fine, used after "
        "the first move (a cascade; see position --fine-model)",
    )  # fmt: skip
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    parser.add_argument(
        "--offsets", default=",".join(f"{s:g}" for s in d.offsets),
        help="start offsets in learned half ranges (default %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--trials", type=int, default=d.trials, help="starts per offset (default %(default)s)"
    )
    parser.add_argument(
        "--max-moves", type=int, default=d.max_moves, help="moves allowed (default %(default)s)"
    )
    parser.add_argument(
        "--methods", default=",".join(d.methods),
        help=f"comma-separated subset of {','.join(BASIN_METHODS)} (default all)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=d.seed, help="seed of the start directions")
    parser.add_argument(
        "--stop", type=float, nargs=2, metavar=("MM", "DEG"), default=(d.stop_mm, d.stop_deg),
        help="each method stops once its estimate / step is below these (default %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--mu", type=float, default=d.mu, help="photometric LM damping (default %(default)s)"
    )
    parser.add_argument(
        "--gain", type=float, default=d.gain, help="photometric gain (default %(default)s)"
    )
    parser.add_argument("--no-noise", action="store_true", help="sensor noise off")
    parser.add_argument(
        "--run-dir", metavar="DIR",
        help="folder for the run record (results JSON, figure); default runs/<UTC timestamp>-bench-basin/",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args: argparse.Namespace) -> int:
    import sys

    from .commands._common import with_fine_model
    from .provenance import RunRecord, command_line
    from .runs import make_run_folder, write_json_atomic

    config = BasinConfig(
        offsets=_floats(args.offsets), trials=args.trials, max_moves=args.max_moves,
        methods=tuple(m.strip() for m in args.methods.split(",") if m.strip()), seed=args.seed,
        mu=args.mu, gain=args.gain, noise=not args.no_noise,
        stop_mm=args.stop[0], stop_deg=args.stop[1],
        log=(lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True)),
    )  # fmt: skip
    loaded = with_fine_model(load_model(args.model), args.fine_model)
    folder = make_run_folder("bench-basin", args.run_dir)
    record = RunRecord(command_line("bench basin", __file__))
    data = basin(loaded, config)
    data["provenance"] = record.finish(trials=config.trials)
    data["config"]["model"] = str(args.model)
    if args.fine_model:
        data["config"]["fine_model_file"] = str(args.fine_model)
    folder.write_results(data)
    plot_basin(data, folder.figure("basin"))
    if args.json:
        write_json_atomic(Path(args.json), data)
    print(format_table(data))
    print(f"run folder: {folder.path}")
    return 0
