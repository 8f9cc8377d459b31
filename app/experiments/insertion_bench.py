"""``eigenservo bench insertion``: insertion success against clearance, for each method.

For each scene (the hole-slot's peg, the pcb's chip) the paper's model
(``bench paper``'s ``hole-slot-10d`` and ``pcb-21``, learned here or read from
``--models DIR``, with their unfiltered twins for coarse-to-fine closed loop)
positions the hand from the same seeded starts with every method; from each
positioned hand the part is inserted at every clearance (so the clearances
are compared on identical positioning errors).  The file also holds the
effective clearance of the physics at each nominal one (bisection, see
:func:`rig.insertion.effective_clearance`), the wall time of one insertion,
the targets of issue 16 and a PNG of the curves in the run folder.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TARGETS", "InsertionBenchConfig", "bench_insertion", "check_targets", "format_table"]

SCENE_MODELS = {"hole-slot": "hole-slot-10d", "pcb": "pcb-21"}  # bench paper's experiments
METHODS = ("eigenspace", "closed_loop", "ecc", "none")
CLEARANCES_M = (5e-5, 1e-4, 2e-4, 5e-4, 1e-3)


@dataclass(frozen=True)
class Target:
    """Success rate of ``method`` on ``scene`` at ``clearance_m``: at least / below ``rate``."""

    scene: str
    method: str
    clearance_m: float
    rate: float
    below: bool = False

    @property
    def text(self) -> str:
        op = "<" if self.below else ">="
        return (
            f"{self.scene} {self.method.replace('_', '-')} at {self.clearance_m * 1e3:g} mm: "
            f"{op} {self.rate:.0%}"
        )


TARGETS: tuple[Target, ...] = (
    Target("hole-slot", "closed_loop", 1e-4, 0.99),
    Target("hole-slot", "closed_loop", 5e-5, 0.95),
    Target("hole-slot", "none", 1e-4, 0.20, below=True),
    Target("pcb", "closed_loop", 1e-4, 0.99),
)
INSERT_WALL_TARGET_S = 2.0  # one insertion, positioning excluded


@dataclass(frozen=True)
class InsertionBenchConfig:
    """What ``bench_insertion`` runs."""

    trials: int = 200
    seed: int = 0
    scenes: tuple[str, ...] = ("hole-slot", "pcb")
    methods: tuple[str, ...] = METHODS
    clearances_m: tuple[float, ...] = CLEARANCES_M
    models_dir: str | None = None
    max_iterations: int = 5
    workers: int = 1

    def __post_init__(self) -> None:
        if not 1 <= self.workers <= 64:
            raise ValueError(f"workers must be in 1..64, got {self.workers}")
        if not 1 <= self.trials <= 100_000:
            raise ValueError(f"trials must be in 1..100000, got {self.trials}")
        for s in self.scenes:
            if s not in SCENE_MODELS:
                raise ValueError(f"unknown scene {s!r}; choose from {', '.join(SCENE_MODELS)}")
        for m in self.methods:
            if m not in METHODS:
                raise ValueError(f"unknown method {m!r}; choose from {', '.join(METHODS)}")
        for c in self.clearances_m:
            if not (math.isfinite(c) and 0 < c <= 2e-3):
                raise ValueError(f"clearances must be in (0, 2] mm, got {c * 1e3:g} mm")


def _model(scene: str, cfg: InsertionBenchConfig, models: Path, progress: Any) -> Any:
    """The scene's paper model (and its fine twin): read from ``models_dir`` or learned."""
    from .bench import PAPER_EXPERIMENTS
    from .learning import LoadedModel, acquire_images, fit_images, load_model

    name = SCENE_MODELS[scene]
    if cfg.models_dir is not None:
        path = Path(cfg.models_dir) / f"{name}.npz"
        loaded = load_model(path)
        if loaded.config.scene != scene:
            raise ValueError(f"{path} was learned on {loaded.config.scene}, not {scene}")
        fine = Path(cfg.models_dir) / f"{name}-fine.npz"
        if fine.is_file():
            loaded = loaded.with_stages([load_model(fine)])
        return loaded
    exp = next(e for e in PAPER_EXPERIMENTS if e.name == name)
    t0 = time.perf_counter()
    images = acquire_images(exp.learn, progress=progress)
    res = fit_images(exp.learn, images, out=models / f"{name}.npz",
                     acquire_s=time.perf_counter() - t0, progress=progress)  # fmt: skip
    sharp = fit_images(replace(exp.learn, prefilter=None), images,
                       out=models / f"{name}-fine.npz")  # fmt: skip
    return LoadedModel(res.model, res.config, res.path, sharp.model, sharp.path)


def _method_row(trials: list[Any], clearances: tuple[float, ...]) -> dict[str, Any]:
    from .insertion import FAILURE_KINDS, success_ci95
    from .stats import summary

    n = len(trials)
    inserted = [t for t in trials if not t.refused]
    row: dict[str, Any] = {"success_rate": [], "success_ci95": [], "failures": []}
    for c in clearances:
        outcomes = [t.outcome(c) for t in trials]
        k = outcomes.count("success")
        row["success_rate"].append(k / n)
        row["success_ci95"].append(list(success_ci95(k, n)))
        row["failures"].append({kind: outcomes.count(kind) for kind in FAILURE_KINDS})
    c0 = clearances[0]
    row["positioning_error_mm"] = summary([t.positioning_error_m * 1e3 for t in inserted])
    row["part_offset_mm"] = summary(
        [math.hypot(*t.results[c0].lateral_offset_m) * 1e3 for t in inserted]
    )
    row["refused"] = n - len(inserted)
    row["position_s_median"] = float(np.median([t.position_s for t in trials]))
    return row


def bench_insertion(
    cfg: InsertionBenchConfig, *, run_dir: str | Path | None = None, progress: Any = None,
    log: Any = print, command: str | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Run the sweep and return the bench JSON (see the module docstring)."""
    from rig.insertion import InsertionConfig, effective_clearance, insertion_task

    from .provenance import RunRecord, command_line
    from .runs import make_run_folder

    folder = make_run_folder("bench-insertion", run_dir)
    models = folder.path / "models"
    models.mkdir(exist_ok=True)
    record = RunRecord(command or command_line("bench insertion"))
    physics = InsertionConfig()
    out: dict[str, Any] = {
        "trials": cfg.trials, "seed": cfg.seed, "clearances_mm": [c * 1e3 for c in cfg.clearances_m],
        "physics": {f: getattr(physics, f) for f in physics.__dataclass_fields__}, "scenes": {},
    }  # fmt: skip
    walls: list[float] = []
    jobs: list[tuple[str, str, str, str | None]] = []
    for scene in cfg.scenes:
        loaded = _model(scene, cfg, models, progress)
        task = insertion_task(scene, loaded.config.seed, cfg.clearances_m[0])
        log(f"[{scene}] effective clearance by bisection")
        eff = [
            list(effective_clearance(insertion_task(scene, loaded.config.seed, c),
                                     directions_rad=(0.0, math.pi / physics.segments)).effective_m)
            for c in cfg.clearances_m
        ]  # fmt: skip
        srow: dict[str, Any] = {
            "model": SCENE_MODELS[scene], "model_file": str(loaded.path), "part": task.name,
            "learn": {"grid": list(loaded.config.grid), "dims": loaded.config.dims,
                      "window_px": loaded.config.window_px, "dofs": list(loaded.config.dofs)},
            "coarse_to_fine": loaded.fine is not None,
            "effective_clearance_mm": [[e * 1e3 for e in row] for row in eff],
            "effective_clearance_directions_deg": [0.0, 180.0 / physics.segments],
            "methods": {},
        }  # fmt: skip
        out["scenes"][scene] = srow
        for method in cfg.methods:
            jobs.append(
                (scene, method, str(loaded.path), loaded.fine_path and str(loaded.fine_path))
            )
    log(f"{len(jobs)} jobs of {cfg.trials} trials x {len(cfg.clearances_m)} clearances, "
        f"{cfg.workers} worker process(es)")  # fmt: skip
    for (scene, method), (row, job_walls) in _run_jobs(jobs, cfg, physics, progress, log):
        out["scenes"][scene]["methods"][method] = row
        walls += job_walls
        folder.write_results(out)
    for srow in out["scenes"].values():  # the declared order, not the order jobs finished in
        srow["methods"] = {m: srow["methods"][m] for m in cfg.methods if m in srow["methods"]}
    w = np.array(walls)
    out["insert_wall_s"] = {
        "median": float(np.median(w)) if w.size else None,
        "p95": float(np.percentile(w, 95)) if w.size else None,
        "max": float(w.max()) if w.size else None, "insertions": int(w.size),
    }  # fmt: skip
    out["provenance"] = record.finish(trials=cfg.trials, seed=cfg.seed)
    out["targets"] = [
        {"target": t, "value": v, "met": m}
        for t, v, m in ((c.text, v, ok) for c, v, ok in check_targets(out))
    ]  # fmt: skip
    out["run_folder"] = str(folder.path)
    folder.write_results(out)
    plot_insertion(out, folder.figure("insertion"))
    return out


def _job(
    job: tuple[str, str, str, str | None], cfg: InsertionBenchConfig, physics: Any
) -> tuple[dict[str, Any], list[float]]:
    """One (scene, method): its trials from the model files (runs in a worker process)."""
    from eigenspace.threads import limit_process_blas_threads

    from .insertion import run_insert_trials
    from .learning import load_model

    limit_process_blas_threads(1)
    _, method, path, fine_path = job
    loaded = load_model(path)
    if fine_path is not None:
        loaded = loaded.with_stages([load_model(fine_path)])
    t0 = time.perf_counter()
    trials = run_insert_trials(
        loaded, method=method, trials=cfg.trials, seed=cfg.seed, clearances_m=cfg.clearances_m,
        max_iterations=cfg.max_iterations, physics=physics,
    )  # fmt: skip
    row = _method_row(trials, cfg.clearances_m)
    row["elapsed_s"] = time.perf_counter() - t0
    return row, [r.wall_s for t in trials for r in t.results.values()]


def _run_jobs(jobs, cfg, physics, progress, log):  # type: ignore[no-untyped-def]
    """Yield ((scene, method), job result) as the jobs finish (a spawn pool past 1 worker)."""
    from .events import emit

    emit(progress, "bench", 0, len(jobs))
    if cfg.workers <= 1:
        for i, j in enumerate(jobs):
            yield (j[0], j[1]), _job(j, cfg, physics)
            log(f"[{j[0]}] {j[1]} done")
            emit(progress, "bench", i + 1, len(jobs))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(_job, j, cfg, physics): j for j in jobs}
        for i, fut in enumerate(as_completed(futures)):
            j = futures[fut]
            yield (j[0], j[1]), fut.result()
            log(f"[{j[0]}] {j[1]} done")
            emit(progress, "bench", i + 1, len(jobs))


def check_targets(data: dict[str, Any]) -> list[tuple[Target, float | None, bool | None]]:
    """Each declared target against the bench JSON's figure (None: not measured)."""
    out: list[tuple[Target, float | None, bool | None]] = []
    cl = [round(c, 6) for c in data.get("clearances_mm", [])]
    for t in TARGETS:
        m = data.get("scenes", {}).get(t.scene, {}).get("methods", {}).get(t.method)
        c = round(t.clearance_m * 1e3, 6)
        if m is None or c not in cl:
            out.append((t, None, None))
            continue
        v = float(m["success_rate"][cl.index(c)])
        out.append((t, v, v < t.rate if t.below else v >= t.rate))
    return out


def plot_insertion(data: dict[str, Any], path: Path) -> Path:
    """Success rate (with its 95 % interval) against clearance, a panel per scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(data["scenes"].items())
    fig, axes = plt.subplots(1, max(1, len(scenes)), figsize=(5.5 * max(1, len(scenes)), 4),
                             squeeze=False)  # fmt: skip
    x = np.array(data["clearances_mm"])
    for ax, (scene, srow) in zip(axes[0], scenes, strict=False):
        for method, row in srow["methods"].items():
            y = np.array(row["success_rate"]) * 100
            ci = np.array(row["success_ci95"]) * 100
            ax.errorbar(x, y, yerr=[y - ci[:, 0], ci[:, 1] - y], marker="o", capsize=3,
                        label=method.replace("_", "-"))  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlabel("radial clearance [mm]")
        ax.set_ylabel("insertion success [%]")
        ax.set_ylim(-3, 103)
        ax.set_title(f"{scene}: {srow['part']} ({data['trials']} trials per method)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_table(data: dict[str, Any]) -> str:
    """The success table as text (what the command prints)."""
    cl = data["clearances_mm"]
    lines = []
    for scene, srow in data["scenes"].items():
        lines.append(f"{scene} ({srow['part']}), success rate at clearance [mm]:")
        lines.append(f"  {'method':<12}" + "".join(f"{c:>9g}" for c in cl) + "   pos. err mean")
        for method, row in srow["methods"].items():
            pe = row["positioning_error_mm"]["mean"]
            lines.append(
                f"  {method:<12}" + "".join(f"{100 * v:>8.1f}%" for v in row["success_rate"])
                + (f"   {pe:.4f} mm" if pe is not None else "   -")
            )  # fmt: skip
        eff = ", ".join(f"{c:g}: {min(e):.4f}" for c, e in zip(cl, srow["effective_clearance_mm"],
                                                              strict=True))  # fmt: skip
        lines.append(f"  effective clearance (min over directions) [mm]: {eff}")
    w = data.get("insert_wall_s", {})
    if w.get("median") is not None:
        lines.append(f"one insertion: median {w['median']:.2f} s, max {w['max']:.2f} s wall")
    for t in data.get("targets", []):
        v = "not measured" if t["value"] is None else f"{100 * t['value']:.1f}%"
        lines.append(f"target {t['target']}: {v} -> {'met' if t['met'] else 'MISSED'}")
    return "\n".join(lines)


def _lengths(text: str) -> tuple[float, ...]:
    from .units import parse_length_m

    return tuple(parse_length_m(p) for p in text.split(",") if p.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=200, help="starts per method (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the starts")
    parser.add_argument("--scenes", default="hole-slot,pcb", help="hole-slot and/or pcb")
    parser.add_argument("--methods", default=",".join(m.replace("_", "-") for m in METHODS),
                        help="eigenspace, closed-loop, ecc, none")  # fmt: skip
    parser.add_argument("--clearances", default="0.05mm,0.1mm,0.2mm,0.5mm,1mm",
                        help="radial clearances (per side)")  # fmt: skip
    parser.add_argument("--models", metavar="DIR", help="read hole-slot-10d.npz / pcb-21.npz "
                        "(and their -fine twins) from DIR, e.g. a bench paper run's models/, "
                        "instead of learning them")  # fmt: skip
    parser.add_argument("--workers", type=int, default=1,
                        help="processes running (scene, method) jobs at once (default 1)")  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="10 trials, for a look")
    parser.add_argument("--json", metavar="OUT.json", help="write the results JSON here")
    parser.add_argument("--run-dir", metavar="DIR", help="run folder (default runs/<ts>-...)")


def run(args: argparse.Namespace) -> int:
    from .commands._common import TerminalProgress
    from .runs import write_json_atomic

    cfg = InsertionBenchConfig(
        trials=10 if args.quick else args.trials, seed=args.seed,
        scenes=tuple(s.strip() for s in args.scenes.split(",") if s.strip()),
        methods=tuple(m.strip().replace("-", "_") for m in args.methods.split(",") if m.strip()),
        clearances_m=_lengths(args.clearances), models_dir=args.models, workers=args.workers,
    )  # fmt: skip
    data = bench_insertion(cfg, run_dir=args.run_dir, progress=TerminalProgress())
    print(format_table(data))
    if args.json:
        write_json_atomic(Path(args.json), data)
    print(f"run folder: {data['run_folder']}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from app.cli import main as cli_main

    return cli_main(["bench", "insertion", *(argv or [])])
