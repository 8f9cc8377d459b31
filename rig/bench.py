"""Benchmark of the rig: acquisition, per-frame render time, supersampling choice.

``python -m rig.bench`` (or ``eigenservo bench rig``) prints a table
(``--json OUT`` also writes the figures: ``frames``, ``acquire``, ``jitter``). The
supersampling section measures, per factor, how well the window's
appearance interpolates between displacements one pixel apart: images along
a fine x sweep (noise off) are located by least squares between the two
bracketing 1-pixel-grid images; without area integration the window is a
step function of q (nearest-neighbour texture sampling, hard geometry edges)
and the sub-pixel error grows.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from typing import cast

import numpy as np

from .acquire import acquire, default_workers
from .config import DEFAULT_SUPERSAMPLE, RigConfig, SceneName, scene_defaults
from .world import World

__all__ = ["add_arguments", "grid_qs", "run"]


def grid_qs(scene: str) -> np.ndarray:
    """The paper's learning grid for ``scene``: (grid**m, m) displacements [m, rad]."""
    d = scene_defaults(scene)
    axes = [np.linspace(-h, h, d.grid) for h in d.half_range]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def time_frames(config: RigConfig, n: int = 40) -> tuple[float, float]:
    """Median wall time and mean CPU time [s] of move_to + window() at random poses in range."""
    d = scene_defaults(config.scene)
    rng = np.random.default_rng(0)
    with World(config) as w:
        w.window()
        ts = []
        c0 = time.process_time()
        for _ in range(n):
            q = rng.uniform(-1, 1, len(d.dofs)) * np.array(d.half_range)
            t0 = time.perf_counter()
            w.move_to(q)
            w.window()
            ts.append(time.perf_counter() - t0)
        cpu = (time.process_time() - c0) / n
    return float(np.median(ts)), cpu


def render_jitter(scene: str, factor: int, *, steps: int = 26, step_m: float = 0.02e-3) -> float:
    """Position-equivalent roughness [m] of the window along a fine x sweep (noise off).

    Each pixel's radiance over a 0.5 mm sweep is fitted by a cubic in x; the RMS
    residual divided by the RMS slope dI/dx is the displacement that the
    rendering's staircase (nearest-neighbour texels, pixel-centre rasterising)
    is worth. Area integration (supersampling) shrinks it.
    """
    cfg = RigConfig(
        scene=cast(SceneName, scene),
        supersample=factor,
        noise=False,
        window_px=scene_defaults(scene).window_px,
    )
    rows = []
    with World(cfg) as w:
        for k in range(steps):
            w.move_to([k * step_m + 0.0013, 0.0, 0.0, 0.0])
            rows.append(w._window_radiance().ravel() * 255.0)
    img = np.array(rows)
    x = np.arange(steps) * step_m
    V = np.vander(x - x.mean(), 4)
    coef = np.linalg.lstsq(V, img, rcond=None)[0]
    resid = img - V @ coef
    return float(np.sqrt(np.mean(resid**2)) / np.sqrt(np.mean(coef[2] ** 2)))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--workers", type=int, default=None, help="processes for acquisition (default: all cores)"
    )
    parser.add_argument("--quick", action="store_true", help="skip the full-size acquisitions")
    parser.add_argument("--factors", default="1,2,3,4", help="supersampling factors to measure")
    parser.add_argument("--json", metavar="OUT", help="also write the figures as JSON here")


def _cpu_all() -> float:
    """CPU seconds of this process plus its finished children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def run(args: argparse.Namespace) -> int:
    workers = args.workers or default_workers()

    def row(what: str, value: str, note: str = "") -> None:
        print(f"{what:<48} {value:>12}  {note}", flush=True)

    print(
        f"rig benchmark: {workers} worker processes, default supersample {DEFAULT_SUPERSAMPLE}, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times grow with load)"
    )
    row("measurement", "value", "notes")
    out: dict[str, object] = {
        "workers": workers,
        "supersample_default": DEFAULT_SUPERSAMPLE,
        "loadavg_start": list(os.getloadavg()),
    }
    frames: list[dict[str, object]] = []
    acquired: list[dict[str, object]] = []
    jitters: list[dict[str, object]] = []
    for scene, win in (("socket", 96), ("pcb", 128), ("hole-slot", 128)):
        t, cpu = time_frames(RigConfig(scene=cast(SceneName, scene), window_px=win))
        frames.append({"scene": scene, "window_px": win, "wall_ms": t * 1e3, "cpu_ms": cpu * 1e3})
        note = f"cpu {cpu * 1e3:.1f} ms" + (
            "; tracking budget 33 ms incl. locate" if win == 96 else ""
        )
        row(f"frame: move_to + window() {win}x{win} ({scene})", f"{t * 1e3:.1f} ms", note)
    if not args.quick:
        for scene, target in (("pcb", 15.0), ("hole-slot", None), ("socket", 60.0)):
            qs = grid_qs(scene)
            d = scene_defaults(scene)
            t0, c0 = time.perf_counter(), _cpu_all()
            imgs = acquire(
                RigConfig(scene=cast(SceneName, scene), window_px=d.window_px), qs, workers=workers
            )
            dt, cpu = time.perf_counter() - t0, _cpu_all() - c0
            note = f"cpu {cpu:.1f} s all processes" + (
                f"; target <= {target:.0f} s" if target else ""
            )
            row(f"acquire {len(qs)} x {d.window_px}x{d.window_px} ({scene})", f"{dt:.1f} s", note)
            assert imgs.shape[0] == len(qs)
            acquired.append(
                {"scene": scene, "images": len(qs), "window_px": d.window_px, "wall_s": dt,
                 "cpu_s": cpu, "target_s": target}
            )  # fmt: skip
    for f in (int(s) for s in args.factors.split(",")):
        for scene in ("pcb", "hole-slot"):
            jit = render_jitter(scene, f)
            t, cpu = time_frames(
                RigConfig(scene=cast(SceneName, scene), supersample=f, window_px=128), n=15
            )
            note = f"frame {t * 1e3:.1f} ms (cpu {cpu * 1e3:.1f} ms)"
            row(f"supersample {f}: render jitter ({scene})", f"{jit * 1e6:.1f} um", note)
            jitters.append(
                {"scene": scene, "supersample": f, "jitter_um": jit * 1e6, "frame_ms": t * 1e3,
                 "cpu_ms": cpu * 1e3}
            )  # fmt: skip
    if args.json:
        out.update(frames=frames, acquire=acquired, jitter=jitters, quick=bool(args.quick))
        out["loadavg_end"] = list(os.getloadavg())
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
            fh.write("\n")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m rig.bench", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
