"""``bench dof-timing``: issue 18's speed targets on the six-axis arm.

* Learning 8192 Sobol poses through a 256 px window on this 2-core machine in
  <= 5 minutes: the ``eigenservo learn`` command below, run end to end as its
  own process (imports, renders, fit, held-out calibration, model file), its
  stages taken from the summary it writes (``LearnResult.stage_s``).
* Locate <= 2 ms: the median of one locate right after a render, on one
  thread (BLAS limited, as a servo loop pinned to a core sees it), with its
  breakdown (projection, start, refinement) measured the same way.

The learn command is the one of issue 18 with the coarse stage of ``bench dof``'s
``arm6`` case (K = 40, a 4 px Gaussian prefilter) and the learning renders at 1x
supersampling (``--learn-supersample 1``; the camera, the held-out renders and the
test renders keep the rig's 2x)::

    eigenservo learn --robot arm6 --scene pcb --dofs x,y,z,rx,ry,rz
      --range 5mm,5mm,5mm,3deg,3deg,5deg --samples 8192 --sampling sobol --window 256
      --dims 40 --prefilter gaussian:4 --learn-supersample 1 --out M.npz

The test renders are seeded poses uniform in the box, rendered by the camera
(sensor noise on, seeded apart from the learning images'); the same poses give
the same renders, so the held-out errors reported beside the timings compare
models (``--model``, ``--learn-supersample``) on the same images.

Where the learning time goes: a learning render (256 x 256 px at 1x) costs about
13 ms of CPU, 10.5 of it in TinyRenderer's ``getCameraImage`` shading the window's
65536 pixels (already the floor it allows: the projection is cropped to the window,
no segmentation mask, no shadow pass, the robot and table left out of the window
renders) and 1.2 ms in the sensor noise; 8192 of them on two workers are about a
minute.  The fit of 8192 images is about 30 s of CPU on one BLAS thread (normalise 8,
PCA 11, the networks 8); the held-out renders go through the learning pool.  Measure
on a quiet machine: on an oversubscribed one OpenBLAS's waiting threads inflate the
fit's and the calibration's matrix products by up to hundreds of times (a 30 x 65536
by 65536 x 41 product: 5 ms on one thread, seconds on two at load 8), far beyond the
share of the cores the process gets.

JSON (``--json``): ``{"learn": {...}, "locate": {...}, "held_out": {...},
"targets": [...], "provenance": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LEARN_ARGS", "TARGETS", "bench_dof_timing", "learn_command", "time_locate"]

#: The learn command's fixed part (issue 18's command; K and the prefilter of ``bench
#: dof``'s arm6 coarse stage).
LEARN_ARGS = (
    "--robot", "arm6", "--scene", "pcb", "--dofs", "x,y,z,rx,ry,rz",
    "--range", "5mm,5mm,5mm,3deg,3deg,5deg", "--sampling", "sobol", "--window", "256",
    "--dims", "40", "--prefilter", "gaussian:4",
)  # fmt: skip
#: Issue 18's targets: (figure key, at most, unit).
TARGETS = (("learn_s", 300.0, "s"), ("locate_ms", 2.0, "ms"))
_ANGLES = ("theta", "rx", "ry", "rz")


def learn_command(samples: int, learn_supersample: int | None) -> list[str]:
    """The ``eigenservo learn`` arguments (without ``--out``) for ``samples`` poses."""
    args = ["learn", *LEARN_ARGS, "--samples", str(samples)]
    if learn_supersample is not None:
        args += ["--learn-supersample", str(learn_supersample)]
    return args


def _run_learn(args: list[str], out: Path, work: Path) -> dict[str, Any]:
    """Run ``eigenservo learn`` as its own process; wall and CPU time, its summary."""
    summary = work / "learn.json"
    cmd = [sys.executable, "-m", "app.cli", *args, "--out", str(out), "--json", str(summary),
           "--run-dir", str(work / "run"), "--quiet"]  # fmt: skip
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH")) if p)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    status = subprocess.run(cmd, env=env, check=False).returncode
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if status != 0:
        raise RuntimeError(f"the learn command failed (exit status {status}): {' '.join(cmd)}")
    data = json.loads(summary.read_text(encoding="utf-8"))
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "command": "eigenservo " + " ".join(args) + f" --out {out.name}",
        "wall_s": wall,
        "cpu_s": cpu,
        "peak_rss_mb": after.ru_maxrss / 1024.0,
        "stage_s": data.get("stage_s", {}),
        "samples": data.get("images"),
        "explained_variance": float(np.sum(data.get("explained_variance", []))),
    }


def held_out_poses(config: Any, count: int, seed: int) -> np.ndarray:
    """``count`` poses uniform in the learned box {B u}, seeded (m, rad), shape (count, m)."""
    from .learning import box_matrix

    rng = np.random.default_rng([seed, 0x71E])
    return rng.uniform(-1.0, 1.0, (count, len(config.dofs))) @ box_matrix(config).T


def time_locate(
    model: Any, config: Any, poses: np.ndarray, *, precision: str = "float32"
) -> dict[str, Any]:
    """Locate after each render, one thread: medians of the whole and of its parts.

    Each pose is rendered three times (the camera's images are a function of the pose,
    so the renders are the same image): after the first it is located in float64 too
    (the reference), after the second the parts are timed in turn (projection,
    start, refinement), after the third the whole locate.

    Returns
    -------
    dict
        ``locate_ms`` (median), ``locate_p90_ms``, ``parts_ms`` (medians),
        ``iterations_mean``, ``at_iteration_cap``, ``estimates`` (count, m),
        ``in_range`` (count,) and ``precision``.
    """
    import rig
    from eigenspace.scattered_locate import locate_parts
    from eigenspace.threads import blas_threads

    from .learning import rig_config, to_full_q

    rc = rig_config(config, noise_seed=config.seed + 0x71E)
    n = len(poses)
    whole = np.empty(n)
    pieces: dict[str, list[float]] = {"project": [], "start": [], "refine": []}
    est = np.empty((n, len(config.dofs)))
    est64 = np.empty_like(est)
    ok = np.zeros(n, dtype=bool)
    ok64 = np.zeros(n, dtype=bool)
    its = np.zeros(n, dtype=int)
    capped = 0
    with rig.World(rc) as world, blas_threads(1) as threads:
        for i, q in enumerate(to_full_q(poses, config.dofs)):
            world.move_to(q)
            image = world.window()
            model.locate(image, precision=precision)  # warm-up: builds any cache once
            exact = model.locate(image, precision="float64")  # the reference arithmetic
            est64[i], ok64[i] = exact.q, exact.in_range
            world.move_to(q)
            image = world.window()
            for name, ms in locate_parts(model, image, precision=precision).items():
                pieces[name].append(ms)
            world.move_to(q)
            image = world.window()
            t0 = time.perf_counter()
            loc = model.locate(image, precision=precision)
            whole[i] = (time.perf_counter() - t0) * 1e3
            est[i], ok[i], its[i] = loc.q, loc.in_range, loc.iterations
            capped += int(loc.iterations >= 20)
    return {
        "precision": precision,
        "blas_threads": threads,
        "renders": n,
        "locate_ms": float(np.median(whole)),
        "locate_p90_ms": float(np.percentile(whole, 90)),
        "parts_ms": {k: float(np.median(v)) for k, v in pieces.items() if v},
        "iterations_mean": float(its.mean()),
        "at_iteration_cap": capped,
        "estimates": est,
        "in_range": ok,
        "estimates_float64": est64,
        "in_range_float64": ok64,
    }


def held_out_summary(dofs: tuple[str, ...], errors: np.ndarray, ok: np.ndarray) -> dict[str, Any]:
    """Per-DOF mean |error| and RMS over every test render [mm, deg], and the in-range share."""
    conv = np.array([math.degrees(1.0) if d in _ANGLES else 1e3 for d in dofs])
    e = errors * conv
    return {
        "renders": len(e),
        "in_range": float(np.mean(ok)),
        "mean_abs": dict(zip(dofs, np.mean(np.abs(e), axis=0).tolist(), strict=True)),
        "rms": dict(zip(dofs, np.sqrt(np.mean(e**2, axis=0)).tolist(), strict=True)),
        "units": {d: "deg" if d in _ANGLES else "mm" for d in dofs},
    }


def bench_dof_timing(
    *,
    samples: int = 8192,
    learn_supersample: int | None = 1,
    model_path: Path | None = None,
    renders: int = 100,
    seed: int = 0,
    precision: str = "float32",
    work_dir: Path | None = None,
) -> dict[str, Any]:
    """Run the learn command (unless ``model_path``), then time locate; the JSON document."""
    from .learning import load_model

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="dof-timing-", dir=work_dir) as tmp:
        work = Path(tmp)
        if model_path is None:
            path = work / "M.npz"
            out["learn"] = _run_learn(learn_command(samples, learn_supersample), path, work)
        else:
            path = Path(model_path)
            out["learn"] = None
        loaded = load_model(path)
        config = loaded.config
        poses = held_out_poses(config, renders, seed)
        loc = time_locate(loaded.model, config, poses, precision=precision)
    est, ok = loc.pop("estimates"), loc.pop("in_range")
    est64, ok64 = loc.pop("estimates_float64"), loc.pop("in_range_float64")
    out["model"] = {
        "path": None if model_path is None else str(model_path),
        "samples": config.samples, "dims": config.dims, "window_px": config.window_px,
        "learn_supersample": config.learn_supersample, "supersample": config.supersample,
        "prefilter_sigma_px": config.prefilter_sigma_px if config.prefilter else None,
        "follow_margin_px": config.follow_margin_px,
    }  # fmt: skip
    out["locate"] = loc
    out["held_out"] = held_out_summary(tuple(config.dofs), est - poses, ok)
    # the same renders located in float64 (the exact projection): what the fast path costs
    out["held_out_float64"] = held_out_summary(tuple(config.dofs), est64 - poses, ok64)
    out["targets"] = targets(out)
    return out


def targets(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The target rows: figure, measured, at_most, unit, met (None: not measured)."""
    learn = data.get("learn")
    # the learning target is for 8192 poses; a development run's time is not judged
    values = {
        "learn_s": learn["wall_s"] if learn is not None and learn["samples"] == 8192 else None,
        "locate_ms": data["locate"]["locate_ms"],
    }
    return [
        {"figure": key, "measured": values[key], "at_most": bound, "unit": unit,
         "met": None if values[key] is None else values[key] <= bound}
        for key, bound, unit in TARGETS
    ]  # fmt: skip


def format_table(data: dict[str, Any]) -> str:
    """The bench as terminal lines."""
    lines = []
    learn = data.get("learn")
    if learn is not None:
        lines.append(f"learn: {learn['command']}")
        lines.append(f"  {learn['samples']} images in {learn['wall_s']:.1f} s wall, "
                     f"{learn['cpu_s']:.1f} s CPU (all processes), peak "
                     f"{learn['peak_rss_mb']:.0f} MB")  # fmt: skip
        lines += [f"  {k:>10}: {v:7.2f} s" for k, v in learn["stage_s"].items()]
    loc = data["locate"]
    lines.append(f"locate after a render ({loc['precision']}, BLAS {loc['blas_threads']}): "
                 f"median {loc['locate_ms']:.2f} ms, p90 {loc['locate_p90_ms']:.2f} ms over "
                 f"{loc['renders']} renders; {loc['iterations_mean']:.1f} iterations mean, "
                 f"{loc['at_iteration_cap']} at the cap")  # fmt: skip
    lines += [f"  {k:>10}: {v:7.3f} ms" for k, v in loc["parts_ms"].items()]
    for key, what in (("held_out", loc["precision"]), ("held_out_float64", "float64")):
        h = data[key]
        lines.append(
            f"held-out, {what} ({h['renders']} renders, {h['in_range']:.0%} in range): mean "
            "|error| " + ", ".join(f"{d} {v:.3g} {h['units'][d]}" for d, v in h["mean_abs"].items())
        )
    for t in data["targets"]:
        verdict = "not measured" if t["met"] is None else ("met" if t["met"] else "MISSED")
        val = "n/a" if t["measured"] is None else f"{t['measured']:.3g}"
        lines.append(f"  {t['figure']}: {val} {t['unit']} (<= {t['at_most']:g}: {verdict})")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="OUT.json", help="also write the bench JSON here")
    parser.add_argument(
        "--samples", type=int, default=8192,
        help="learning poses (8192, the target's; fewer for development runs, not judged)",
    )  # fmt: skip
    parser.add_argument(
        "--learn-supersample", type=int, default=1,
        help="supersampling of the learning renders (1; 0: the camera's, the rig's 2)",
    )  # fmt: skip
    parser.add_argument(
        "--model", metavar="M.npz",
        help="time and test this model instead of learning one (no learn figures)",
    )  # fmt: skip
    parser.add_argument("--renders", type=int, default=100, help="test renders for locate (100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the test poses")
    parser.add_argument(
        "--precision", choices=("float32", "float64"), default="float32",
        help="locate's arithmetic (float32)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from .provenance import RunRecord, command_line
    from .runs import write_json_atomic

    if not 64 <= args.samples <= 70_000:
        raise ValueError(f"--samples must be in 64..70000, got {args.samples}")
    if not 0 <= args.learn_supersample <= 8:
        raise ValueError(f"--learn-supersample must be in 0..8, got {args.learn_supersample}")
    if args.renders < 5:
        raise ValueError(f"--renders must be >= 5, got {args.renders}")
    if args.model is not None and not Path(args.model).is_file():
        raise FileNotFoundError(f"model file {args.model!r} does not exist")
    record = RunRecord(command_line("bench dof-timing", __file__))
    data = bench_dof_timing(
        samples=args.samples, learn_supersample=args.learn_supersample or None,
        model_path=None if args.model is None else Path(args.model), renders=args.renders,
        seed=args.seed, precision=args.precision,
    )  # fmt: skip
    data["provenance"] = record.finish(samples=args.samples, renders=args.renders)
    print(format_table(data))
    if args.json:
        write_json_atomic(Path(args.json), data)
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="eigenservo bench dof-timing")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
