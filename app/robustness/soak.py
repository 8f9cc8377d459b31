"""``python -m app.robustness.soak``: track for minutes of simulated time, watch the memory.

Learns the turntable scene (``socket``, the paper's grid), then runs :func:`app.experiments.tracking` headless for
``--duration`` simulated seconds (10 minutes by default) at ``--rate`` frames
per second of simulated time -- faster than real time when rendering allows,
slower on a loaded machine -- as consecutive runs of ``--segment`` seconds in
one world (the turntable turns one way only and the arm cannot follow it all
the way round).  The process's resident memory (``/proc/self/statm``)
is sampled every ``--every`` frames; the report gives the RSS after warm-up
and at the end, the growth, and the least-squares slope over the second half
[MB per simulated minute].  Memory is flat when the slope is ~0.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from app.experiments.runs import write_json_atomic


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def run_soak(
    *,
    duration_s: float = 600.0,
    frame_rate_hz: float = 10.0,
    grid: int | None = None,
    segment_s: float = 60.0,
    turn_deg: float = 60.0,
    every: int = 100,
    workers: int | None = None,
    log: Any = print,
) -> dict[str, Any]:
    """Learn, then track for ``duration_s`` simulated seconds; returns the report dict.

    The turntable only turns one way, and the arm cannot follow it round (its
    joint limits), so the time is split into tracking runs of ``segment_s``
    that each turn the table by ``turn_deg`` from rest -- all in one
    :class:`rig.World`, the way the GUI runs job after job.
    """
    import rig
    from app import experiments as ex
    from app.experiments.learning import learn, rig_config
    from app.experiments.tracking import track, turntable_radius_m

    lcfg = ex.learn_config_for_scene(
        "socket", grid=None if grid is None else (grid,) * 3, workers=workers
    )
    log(f"learning socket on a {'x'.join(map(str, lcfg.grid))} grid ...")
    res = learn(lcfg)
    loaded = ex.LoadedModel(res.model, res.config, None)
    samples: list[tuple[int, float, float]] = []
    n_seg = max(1, round(duration_s / segment_s))
    seg = duration_s / n_seg
    frames = 0
    t_base = 0.0
    lost = 0
    rms: list[float] = []

    def on_step(step: Any) -> None:
        nonlocal frames
        frames += 1
        if frames % every == 0:
            samples.append((frames, t_base + float(step.t_s), rss_mb()))
            if len(samples) % 10 == 0:
                log(f"  t = {samples[-1][1]:7.1f} s  rss = {samples[-1][2]:.1f} MB")

    t0 = time.perf_counter()
    with rig.World(rig_config(lcfg)) as world:
        radius = turntable_radius_m(world)
        speed = np.radians(turn_deg) / seg * radius
        cfg = ex.TrackConfig(speed_m_s=speed, duration_s=seg, frame_rate_hz=frame_rate_hz)
        for i in range(n_seg):
            tr = track(loaded, cfg, on_step=on_step, world=world)
            rep = tr.to_json()
            lost += int(rep.get("lost_frames") or 0)
            rms.append(float(rep.get("rms_distance_error_mm") or math.nan))
            t_base += seg
            log(
                f"segment {i + 1}/{n_seg}: rms error {rms[-1]:.3f} mm, lost {rep.get('lost_frames')}"
            )
            del tr, rep
    wall = time.perf_counter() - t0
    arr = np.array(samples)
    warm = arr[len(arr) // 10] if len(arr) > 10 else arr[0]
    second = arr[len(arr) // 2 :]
    slope = float(np.polyfit(second[:, 1] / 60.0, second[:, 2], 1)[0]) if len(second) > 2 else 0.0
    return {
        "duration_s": duration_s,
        "segments": n_seg,
        "segment_s": seg,
        "speed_m_s": speed,
        "frame_rate_hz": frame_rate_hz,
        "frames": frames,
        "wall_s": wall,
        "simulated_over_real": duration_s / wall,
        "rss_mb_after_warmup": float(warm[2]),
        "rss_mb_end": float(arr[-1, 2]),
        "rss_growth_mb": float(arr[-1, 2] - warm[2]),
        "rss_slope_mb_per_sim_min_second_half": slope,
        "lost_frames": lost,
        "rms_distance_error_mm_per_segment": rms,
        "samples": arr.tolist(),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``eigenservo bench soak``."""
    parser.add_argument("--duration", type=float, default=600.0, help="simulated seconds (600)")
    parser.add_argument("--rate", type=float, default=10.0, help="frames per simulated second")
    parser.add_argument(
        "--grid", type=int, default=None, help="learning samples per dof (the paper's 13)"
    )
    parser.add_argument("--segment", type=float, default=60.0, help="seconds per tracking run")
    parser.add_argument("--every", type=int, default=100, help="memory sample every N frames")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--json", metavar="OUT", help="write the report here")


def run(args: argparse.Namespace) -> int:
    """Run the soak; prints the summary; 2 on bad input."""
    grid_ok = args.grid is None or 3 <= args.grid <= 21
    if not (0 < args.duration <= 3600 and 1 <= args.rate <= 1000 and grid_ok):
        print(
            "soak: --duration must be in (0, 3600] s, --rate in 1..1000 Hz, --grid in 3..21",
            file=sys.stderr,
        )
        return 2
    if not 1.0 <= args.segment <= 600.0:
        print("soak: --segment must be in 1..600 s", file=sys.stderr)
        return 2
    if args.every < 1:
        print("soak: --every must be >= 1", file=sys.stderr)
        return 2
    from app.experiments.provenance import RunRecord, command_line

    record = RunRecord(command_line("bench soak", __file__))
    rep = run_soak(
        duration_s=args.duration,
        frame_rate_hz=args.rate,
        grid=args.grid,
        segment_s=args.segment,
        every=args.every,
        workers=args.workers,
        log=lambda m: print(m, file=sys.stderr, flush=True),
    )
    rep["provenance"] = record.finish(simulated_s=args.duration, frame_rate_hz=args.rate)
    print(
        f"soak: {rep['frames']} frames, {rep['duration_s']:.0f} s simulated in {rep['wall_s']:.0f} s "
        f"({rep['simulated_over_real']:.2f}x real time); RSS {rep['rss_mb_after_warmup']:.1f} MB "
        f"after warm-up -> {rep['rss_mb_end']:.1f} MB at the end "
        f"(growth {rep['rss_growth_mb']:+.1f} MB, slope {rep['rss_slope_mb_per_sim_min_second_half']:+.2f} "
        f"MB/simulated min over the second half); {rep['segments']} runs of {rep['segment_s']:.0f} s "
        f"at {rep['speed_m_s'] * 1e3:.1f} mm/s, lost frames {rep['lost_frames']}, rms error per run "
        f"{min(rep['rms_distance_error_mm_per_segment']):.3f}..{max(rep['rms_distance_error_mm_per_segment']):.3f} mm"
    )
    if args.json:
        write_json_atomic(args.json, rep)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m app.robustness.soak``."""
    parser = argparse.ArgumentParser(
        prog="python -m app.robustness.soak", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
