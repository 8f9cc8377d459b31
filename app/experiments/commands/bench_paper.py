"""``eigenservo bench paper``: the paper's experiments side by side with its figures."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from ._common import TerminalProgress, add_run_dir

NAMES = (
    "pcb-16", "pcb-21", "hole-slot-5d", "hole-slot-10d", "hole-slot-5d-w128",
    "hole-slot-10d-w128", "tracking",
)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="OUT.json", help="also write the bench JSON here")
    parser.add_argument(
        "--quick", action="store_true", help="small version: 100 trials per mode, 3 s tracking"
    )
    parser.add_argument("--trials", type=int, help="trials per mode (1000; 100 with --quick)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials")
    parser.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    parser.add_argument(
        "--only",
        help=f"comma-separated subset of {','.join(NAMES)} (default: all)",
    )
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..bench import BenchOptions, bench_paper, format_table
    from ..runs import write_json_atomic

    opts = BenchOptions()
    if args.quick:
        opts = replace(opts, trials=100, track_duration_s=3.0)
    if args.trials is not None:
        if args.trials < 1:
            raise ValueError(f"--trials must be >= 1, got {args.trials}")
        opts = replace(opts, trials=args.trials)
    if args.only:
        only = tuple(s.strip() for s in args.only.split(",") if s.strip())
        bad = [s for s in only if s not in NAMES]
        if bad:
            raise ValueError(
                f"--only: unknown experiment(s) {', '.join(bad)} (use {', '.join(NAMES)})"
            )
        opts = replace(opts, experiments=only)
    opts = replace(opts, seed=args.seed, workers=args.workers)
    data = bench_paper(
        quick=args.quick, options=opts, run_dir=args.run_dir,
        progress=TerminalProgress(not args.quiet),
    )  # fmt: skip
    print(format_table(data))
    if args.json:
        write_json_atomic(Path(args.json), data)
    print(f"run folder: {data['run_folder']}")
    return 0
