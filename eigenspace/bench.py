"""Benchmark of the eigenspace core against the targets of issue 2.

Synthetic ground truth (no simulator): translation windows by an exact
Fourier shift of a band-limited periodic texture, rotation by a 4x
supersampled, area-averaged warp; 8-bit quantisation and Gaussian noise
(sigma = 2 grey levels) on learning and test images alike.

Accuracy
  2 DOF: 128 x 128 window, x, y over +-8 px on a 21 x 21 grid (0.8 px step),
  K = 15, 251 x 251 dense manifold.  Target mean <= 0.025 px, max <= 0.15 px.
  3 DOF: 96 x 96 window, x, y over +-8 px, theta over +-10 deg, 11^3 grid,
  K = 10, 65^3 dense manifold.  Target mean <= 0.25 px and <= 0.05 deg.
Speed (median of many single calls, ``time.perf_counter``, BLAS pinned to one thread)
  2 DOF locate (index + refinement) <= 0.3 ms; 3 DOF <= 1 ms.  The exhaustive
  search of the dense manifold is timed beside it.

Robust locate (``--case robust``, not in ``all``)
  A hole-slot-sized model (128 x 128 window, x, y over +-8 px and theta over
  +-10 deg on an 11^3 grid, K = 10), learned from warped windows of a
  band-limited texture with sigma = 2 grey-level noise; test windows at random
  in-range poses, clean and with a foreign texture patch over 10% of the
  window: median and 90th-percentile time per window (wall clock and thread
  CPU time) of the ordinary and the robust locate, and the mean error.
  ``--quick``: a 7^3 grid and 64 px.
Memory
  Every case runs in its own Python process, which reports its peak resident
  set size (Linux: ``VmHWM`` of ``/proc/self/status``; else ``ru_maxrss``) as
  ``peak_rss_mb``, beside ``baseline_rss_mb``, the same figure after the imports
  and before the case (the interpreter, numpy and scipy).

Run ``python -m eigenspace.bench`` (or ``eigenservo bench eigenspace``);
``--json`` prints the figures as JSON, ``--json out.json`` writes them to a file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import synthetic as syn
from .atomic import write_text_atomic
from .bench_6dof import bench_conditioning, bench_scattered
from .learning import fit
from .model import EigenspaceModel
from .threads import blas_threads
from .timing import median_time

#: The cases ``--case all`` runs (each in its own process).
ALL_CASES = ("2dof", "3dof", "large")
CASES = (*ALL_CASES, "robust", "scattered", "conditioning")


def _errors(
    model: EigenspaceModel, images: np.ndarray, q_true: np.ndarray
) -> dict[str, np.ndarray]:
    res = [model.locate(img) for img in images]
    q = np.array([r.q for r in res])
    q0 = np.array([r.q_nearest for r in res])
    return {
        "refined": q - q_true,
        "dense": q0 - q_true,
        "in_range": np.array([r.in_range for r in res]),
        "iterations": np.array([r.iterations for r in res]),
    }


def bench_2dof(trials: int, calls: int, seed: int) -> dict[str, Any]:
    """The 2-DOF accuracy and speed case (see the module docstring)."""
    spec = syn.texture_spectrum(256, seed=seed, blur_px=1.5)
    ax = np.linspace(-8.0, 8.0, 21)
    learn = syn.to_sensor(
        syn.shifted_windows(spec, syn.grid(ax, ax), 128), noise_sigma=2.0, seed=seed + 1
    )
    t0 = time.perf_counter()
    model = fit(learn, [ax, ax], dims=15, density=251)
    fit_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed + 2)
    q_true = rng.uniform(-8.0, 8.0, (trials, 2))
    test = syn.to_sensor(syn.shifted_windows(spec, q_true, 128), noise_sigma=2.0, seed=seed + 3)
    e = _errors(model, test, q_true)
    err = np.linalg.norm(e["refined"], axis=1)
    err0 = np.linalg.norm(e["dense"], axis=1)
    n = len(test)
    points = model.project_many(test)
    return {
        "case": "2dof",
        "window_px": 128,
        "grid": [21, 21],
        "dims": 15,
        "manifold_points": int(model.manifold_points.shape[0]),
        "trials": trials,
        "fit_s": fit_s,
        "mean_err_px": float(err.mean()),
        "max_err_px": float(err.max()),
        "dense_mean_err_px": float(err0.mean()),
        "dense_max_err_px": float(err0.max()),
        "in_range_fraction": float(e["in_range"].mean()),
        "mean_iterations": float(e["iterations"].mean()),
        "locate_ms": median_time(lambda i: model.locate(test[i % n]), calls),
        "locate_no_refine_ms": median_time(
            lambda i: model.locate(test[i % n], refine=False), calls
        ),
        "locate_exhaustive_ms": median_time(
            lambda i: model.locate(test[i % n], search="exhaustive"), calls
        ),
        "project_ms": median_time(lambda i: model.project(test[i % n]), calls),
        "nearest_index_ms": median_time(
            lambda i: model.locate_point(points[i % n], refine=False), calls
        ),
        "nearest_exhaustive_ms": median_time(
            lambda i: model.locate_point(points[i % n], refine=False, search="exhaustive"), calls
        ),
    }


def bench_3dof(trials: int, calls: int, seed: int) -> dict[str, Any]:
    """The 3-DOF accuracy and speed case (see the module docstring)."""
    tex = syn.texture(256, seed=seed + 10, blur_px=1.5)
    axy = np.linspace(-8.0, 8.0, 11)
    ath = np.linspace(-10.0, 10.0, 11)
    learn = syn.to_sensor(
        syn.warped_windows(tex, syn.grid(axy, axy, ath), 96), noise_sigma=2.0, seed=seed + 11
    )
    t0 = time.perf_counter()
    model = fit(learn, [axy, axy, ath], dims=10, density=65)
    fit_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed + 12)
    q_true = np.column_stack(
        [rng.uniform(-8.0, 8.0, (trials, 2)), rng.uniform(-10.0, 10.0, trials)]
    )
    test = syn.to_sensor(syn.warped_windows(tex, q_true, 96), noise_sigma=2.0, seed=seed + 13)
    e = _errors(model, test, q_true)
    exy = np.linalg.norm(e["refined"][:, :2], axis=1)
    eth = np.abs(e["refined"][:, 2])
    n = len(test)
    return {
        "case": "3dof",
        "window_px": 96,
        "grid": [11, 11, 11],
        "dims": 10,
        "manifold_points": int(model.manifold_points.shape[0]),
        "trials": trials,
        "fit_s": fit_s,
        "mean_err_px": float(exy.mean()),
        "max_err_px": float(exy.max()),
        "mean_err_deg": float(eth.mean()),
        "max_err_deg": float(eth.max()),
        "dense_mean_err_px": float(np.linalg.norm(e["dense"][:, :2], axis=1).mean()),
        "dense_mean_err_deg": float(np.abs(e["dense"][:, 2]).mean()),
        "in_range_fraction": float(e["in_range"].mean()),
        "mean_iterations": float(e["iterations"].mean()),
        "locate_ms": median_time(lambda i: model.locate(test[i % n]), calls),
        "locate_no_refine_ms": median_time(
            lambda i: model.locate(test[i % n], refine=False), calls
        ),
        "locate_exhaustive_ms": median_time(
            lambda i: model.locate(test[i % n], search="exhaustive"), max(50, calls // 10)
        ),
    }


def bench_large(trials: int, seed: int) -> dict[str, Any]:
    """M = 10^4 learning images (100 x 100 grid, 64 x 64 window): the float32 randomised PCA."""
    spec = syn.texture_spectrum(128, seed=seed + 20, blur_px=1.5)
    ax = np.linspace(-8.0, 8.0, 100)
    learn = syn.to_sensor(
        syn.shifted_windows(spec, syn.grid(ax, ax), 64), noise_sigma=2.0, seed=seed + 21
    )
    t0 = time.perf_counter()
    model = fit(learn, [ax, ax], dims=15, density=251)
    fit_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed + 22)
    q_true = rng.uniform(-8.0, 8.0, (trials, 2))
    test = syn.to_sensor(syn.shifted_windows(spec, q_true, 64), noise_sigma=2.0, seed=seed + 23)
    err = np.linalg.norm(_errors(model, test, q_true)["refined"], axis=1)
    return {
        "case": "large",
        "images": len(learn),
        "pca": "randomized float32"
        if model.eigenvectors_flat.dtype == np.float32
        else "gram float64",
        "fit_s": fit_s,
        "mean_err_px": float(err.mean()),
        "max_err_px": float(err.max()),
        "trials": trials,
    }


def bench_robust(images: int, passes: int, quick: bool, seed: int) -> dict[str, Any]:
    """The robust-locate timing case (see the module docstring)."""
    window, n = (64, 7) if quick else (128, 11)
    rng = np.random.default_rng(seed)
    tex = syn.texture(2 * window + 64, seed=seed + 5)
    axes = [np.linspace(-8.0, 8.0, n), np.linspace(-8.0, 8.0, n), np.linspace(-10.0, 10.0, n)]
    t0 = time.perf_counter()
    learn = syn.to_sensor(
        syn.warped_windows(tex, syn.grid(*axes), window, supersample=1), seed=seed + 1
    )
    model = fit(learn, axes, dims=10)
    fit_s = time.perf_counter() - t0
    q = rng.uniform(-1.0, 1.0, (images, 3)) * np.array([8.0, 8.0, 10.0])
    clean = syn.to_sensor(syn.warped_windows(tex, q, window, supersample=1), seed=seed + 2)
    other = syn.to_sensor(
        syn.warped_windows(syn.texture(2 * window + 64, seed=seed + 77), q, window, supersample=1),
        seed=seed + 3,
    )
    side = round(math.sqrt(0.1 * window * window))
    occluded = clean.copy()
    for i in range(len(q)):
        y, x = rng.integers(0, window - side + 1, 2)
        occluded[i, y : y + side, x : x + side] = other[i, y : y + side, x : x + side]
    rows = []
    for cond, stack in (("clean", clean), ("occluded 10%", occluded)):
        for name, fn in (("locate", model.locate), ("locate_robust", model.locate_robust)):
            fn(stack[0])  # caches (block spline, basis) built outside the timing
            best_w, best_c, p90, err = math.inf, math.inf, math.inf, math.nan
            for _ in range(passes):
                wall, cpu, est = [], [], []
                for im in stack:
                    w0, c0 = time.perf_counter(), time.thread_time()
                    res = fn(im)
                    cpu.append(time.thread_time() - c0)
                    wall.append(time.perf_counter() - w0)
                    est.append(res.q)
                if np.median(wall) < best_w:
                    best_w, p90 = float(np.median(wall)), float(np.quantile(wall, 0.9))
                best_c = min(best_c, float(np.median(cpu)))
                e = np.array(est) - q
                err = float(np.mean(np.linalg.norm(e[:, :2], axis=1)))
            rows.append(
                {
                    "condition": cond,
                    "method": name,
                    "median_ms": best_w * 1e3,
                    "p90_ms": p90 * 1e3,
                    "median_cpu_ms": best_c * 1e3,
                    "mean_err_px": err,
                }
            )
    return {
        "case": "robust",
        "window_px": window,
        "grid": [n, n, n],
        "dims": 10,
        "images": images,
        "passes": passes,
        "fit_s": fit_s,
        "rows": rows,
    }


#: (case, key, comparison, target, unit)
TARGETS = [
    ("2dof", "mean_err_px", "<=", 0.025, "px"),
    ("2dof", "max_err_px", "<=", 0.15, "px"),
    ("2dof", "locate_ms", "<=", 0.3, "ms"),
    ("3dof", "mean_err_px", "<=", 0.25, "px"),
    ("3dof", "mean_err_deg", "<=", 0.05, "deg"),
    ("3dof", "locate_ms", "<=", 1.0, "ms"),
]


def format_table(results: dict[str, Any]) -> str:
    """The human-readable report."""
    lines = [
        f"eigenspace bench  (BLAS threads: {results['blas_threads']}, seed {results['seed']}, "
        f"load average {results['load_average']})",
        "",
    ]
    lines.append(f"{'case':6} {'figure':24} {'measured':>12} {'target':>10}  status")
    lines.append("-" * 63)
    for t in results["targets"]:
        lines.append(
            f"{t['case']:6} {t['figure']:24} {t['value']:10.4f} {t['unit']:<3} "
            f"{t['op']}{t['target']:<7g}  {'ok' if t['met'] else 'MISSED'}"
        )
    lines.append("")
    lines.append("context (no target)")
    extra = [
        "dense_mean_err_px", "dense_max_err_px", "dense_mean_err_deg", "mean_iterations",
        "in_range_fraction", "locate_no_refine_ms", "locate_exhaustive_ms", "project_ms",
        "nearest_index_ms", "nearest_exhaustive_ms", "max_err_deg", "fit_s", "manifold_points",
        "images", "trials", "mean_err_px", "max_err_px", "peak_rss_mb", "baseline_rss_mb",
    ]  # fmt: skip
    targeted = {(t["case"], t["figure"]) for t in results["targets"]}
    for case in CASES:
        r = results.get(case)
        if r is None:
            continue
        if "pca" in r:
            lines.append(f"{case:6} {'pca':24} {r['pca']:>12}")
        for key in extra:
            if key in r and (case, key) not in targeted:
                lines.append(f"{case:6} {key:24} {r[key]:12.4f}")
    if "robust" in results:
        r = results["robust"]
        lines += [
            "",
            f"robust locate timing: {r['window_px']} x {r['window_px']} px, {r['grid'][0]}^3 grid, "
            f"K = {r['dims']}, {r['images']} windows per condition, best of {r['passes']} passes",
            "",
            "| condition | method | median ms | p90 ms | median CPU ms | mean error px |",
            "|---|---|---|---|---|---|",
        ]
        for row in r["rows"]:
            lines.append(
                f"| {row['condition']} | {row['method']} | {row['median_ms']:.2f} | "
                f"{row['p90_ms']:.2f} | {row['median_cpu_ms']:.2f} | {row['mean_err_px']:.3f} |"
            )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``eigenservo bench eigenspace`` / ``python -m eigenspace.bench``."""
    parser.add_argument(
        "--trials", type=int, default=400, help="test images per accuracy case (default 400)"
    )
    parser.add_argument(
        "--calls", type=int, default=2000, help="timed locate calls per figure (default 2000)"
    )
    parser.add_argument("--seed", type=int, default=0, help="texture and noise seed")
    parser.add_argument(
        "--case",
        choices=("all", *CASES),
        default="all",
        help="which case to run (default all = 2dof, 3dof, large; 'large' fits 10^4 images "
        "with the randomised PCA; 'robust' times the robust locate)",
    )
    parser.add_argument(
        "--images", type=int, default=40, help="robust case: test windows per condition"
    )
    parser.add_argument(
        "--passes", type=int, default=3, help="robust case: timing passes (best is reported)"
    )
    parser.add_argument("--quick", action="store_true", help="robust case: 7^3 grid, 64 px window")
    parser.add_argument(
        "--samples", type=int, default=8192, help="scattered case: Sobol learning poses"
    )
    parser.add_argument("--window", type=int, default=256, help="scattered case: window side px")
    parser.add_argument(
        "--json", nargs="?", const="-", default=None, metavar="PATH",
        help="print the figures as JSON (or write them to PATH)",
    )  # fmt: skip
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)


def _rss_mb() -> float:
    """Peak resident set size of this process so far [MB].

    Linux: ``VmHWM`` of ``/proc/self/status``, the high-water mark of this
    process's own address space.  ``ru_maxrss`` is not used there: it survives
    ``exec``, so a case started from a large parent (a test session of 400 MB)
    would report the parent's size.  Elsewhere ``ru_maxrss`` (KiB on Linux and
    BSD, bytes on macOS).
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def _run_case(case: str, args: argparse.Namespace) -> dict[str, Any]:
    """One case in this process, with BLAS on one thread."""
    baseline = _rss_mb()
    with blas_threads(1):
        if case == "2dof":
            out = bench_2dof(args.trials, args.calls, args.seed)
        elif case == "3dof":
            out = bench_3dof(max(1, args.trials // 2), max(1, args.calls // 2), args.seed)
        elif case == "large":
            out = bench_large(max(1, args.trials // 4), args.seed)
        elif case == "robust":
            out = bench_robust(args.images, args.passes, args.quick, args.seed)
        elif case == "scattered":
            out = bench_scattered(args.samples, args.window, max(1, args.trials // 10), args.seed)
        elif case == "conditioning":
            out = bench_conditioning(args.seed)
        else:  # pragma: no cover - argparse restricts the choices
            raise ValueError(f"unknown case {case!r}")
    out["baseline_rss_mb"] = baseline
    out["peak_rss_mb"] = _rss_mb()
    return out


def _case_in_subprocess(case: str, args: argparse.Namespace) -> dict[str, Any]:
    """Run one case in a fresh interpreter so that its peak memory is its own."""
    argv = [
        sys.executable, "-m", "eigenspace.bench", "--child", case,
        "--trials", str(args.trials), "--calls", str(args.calls), "--seed", str(args.seed),
        "--images", str(args.images), "--passes", str(args.passes),
        "--samples", str(args.samples), "--window", str(args.window),
    ]  # fmt: skip
    if args.quick:
        argv.append("--quick")
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)  # this copy of the package
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"bench case {case} failed (exit {proc.returncode}):\n{proc.stderr}")
    return dict(json.loads(proc.stdout))


def _run_cases(args: argparse.Namespace) -> dict[str, Any]:
    with blas_threads(1) as blas:
        pass
    results: dict[str, Any] = {
        "blas_threads": blas,
        "seed": args.seed,
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "targets": [],
    }
    cases = ALL_CASES if args.case == "all" else (args.case,)
    for case in cases:
        results[case] = _case_in_subprocess(case, args)
    for case, key, op, target, unit in TARGETS:
        if case in results:
            v = results[case][key]
            results["targets"].append(
                {
                    "case": case,
                    "figure": key,
                    "value": v,
                    "op": op,
                    "target": target,
                    "unit": unit,
                    "met": v <= target,
                }
            )
    return results


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print the table (or JSON).  Returns 0 (figures, not a test)."""
    if (
        min(args.trials, args.calls, args.images, args.passes) < 1
        or args.samples < 64
        or args.window < 8
    ):
        print(
            "eigenspace bench: --trials, --calls, --images and --passes must be >= 1, "
            "--samples >= 64, --window >= 8",
            file=sys.stderr,
        )
        return 2
    if args.child is not None:  # one case for the parent process: JSON on stdout
        print(json.dumps(_run_case(args.child, args)))
        return 0
    results = _run_cases(args)
    if args.json is None:
        print(format_table(results))
    else:
        text = json.dumps(results, indent=2)
        if args.json == "-":
            print(text)
        else:
            write_text_atomic(args.json, text + "\n")
            print(format_table(results))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m eigenspace.bench``."""
    parser = argparse.ArgumentParser(
        prog="python -m eigenspace.bench", description=__doc__.split("\n")[0]
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
