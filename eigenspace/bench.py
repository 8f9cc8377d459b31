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

Run ``python -m eigenspace.bench`` (or ``eigenservo bench eigenspace``);
``--json`` prints the figures as JSON, ``--json out.json`` writes them to a file.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from . import synthetic as syn
from .model import EigenspaceModel, fit
from .threads import blas_threads


def median_time(fn: Callable[[int], Any], calls: int) -> float:
    """Median wall time of ``fn(i)`` over ``calls`` single calls, in ms."""
    for i in range(min(20, calls)):  # warm up caches
        fn(i)
    times = np.empty(calls)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(calls):
            t0 = time.perf_counter()
            fn(i)
            times[i] = time.perf_counter() - t0
    finally:
        if gc_was:
            gc.enable()
    return float(np.median(times) * 1e3)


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
        "pca": "randomized float32" if model._eigenvectors.dtype == np.float32 else "gram float64",
        "fit_s": fit_s,
        "mean_err_px": float(err.mean()),
        "max_err_px": float(err.max()),
        "trials": trials,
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
        f"eigenspace bench  (BLAS threads: {results['blas_threads']}, seed {results['seed']})",
        "",
    ]
    lines.append(f"{'case':5} {'figure':24} {'measured':>12} {'target':>10}  status")
    lines.append("-" * 62)
    for case, key, op, target, unit in TARGETS:
        if case not in results:
            continue
        v = results[case][key]
        ok = v <= target
        lines.append(
            f"{case:5} {key:24} {v:10.4f} {unit:<3} {op}{target:<7g}  {'ok' if ok else 'MISSED'}"
        )
    lines.append("")
    lines.append("context (no target)")
    extra = [
        "dense_mean_err_px", "dense_max_err_px", "dense_mean_err_deg", "mean_iterations",
        "in_range_fraction", "locate_no_refine_ms", "locate_exhaustive_ms", "project_ms",
        "nearest_index_ms", "nearest_exhaustive_ms", "max_err_deg", "fit_s", "manifold_points", "images", "trials",
    ]  # fmt: skip
    for case in ("2dof", "3dof"):
        if case not in results:
            continue
        for key in extra:
            if key in results[case]:
                lines.append(f"{case:5} {key:24} {results[case][key]:12.4f}")
    if "large" in results:
        r = results["large"]
        lines.append(f"large {'pca':24} {r['pca']:>12}")
        for key in ("images", "fit_s", "mean_err_px", "max_err_px", "trials"):
            lines.append(f"large {key:24} {r[key]:12.4f}")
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
        choices=("all", "2dof", "3dof", "large"),
        default="all",
        help="which case to run (default all; 'large' fits 10^4 images with the randomised PCA)",
    )
    parser.add_argument(
        "--json", nargs="?", const="-", default=None, metavar="PATH",
        help="print the figures as JSON (or write them to PATH)",
    )  # fmt: skip


def _run_cases(args: argparse.Namespace, blas: str) -> dict[str, Any]:
    results: dict[str, Any] = {"blas_threads": blas, "seed": args.seed, "targets": []}
    if args.case in ("all", "2dof"):
        results["2dof"] = bench_2dof(args.trials, args.calls, args.seed)
    if args.case in ("all", "3dof"):
        results["3dof"] = bench_3dof(max(1, args.trials // 2), max(1, args.calls // 2), args.seed)
    if args.case in ("all", "large"):
        results["large"] = bench_large(max(1, args.trials // 4), args.seed)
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
    if args.trials < 1 or args.calls < 1:
        print("eigenspace bench: --trials and --calls must be >= 1", file=sys.stderr)
        return 2
    with blas_threads(1) as what:
        results = _run_cases(args, what)
    if args.json is None:
        print(format_table(results))
    else:
        text = json.dumps(results, indent=2)
        if args.json == "-":
            print(text)
        else:
            with open(args.json, "w", encoding="utf-8") as fh:
                fh.write(text + "\n")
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
