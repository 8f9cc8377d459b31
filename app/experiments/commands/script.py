"""``eigenservo run EXPERIMENT.toml``: a scripted sequence of learn / position / track / bench steps."""

from __future__ import annotations

import argparse

from ._common import TerminalProgress, add_run_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("experiment", metavar="EXPERIMENT.toml", help="the script (see examples/)")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..script import run_script

    def _report(summary: dict[str, object]) -> None:
        keys = [
            k
            for k in ("learn_s", "trials", "translation_error_mm", "rotation_error_deg",
                      "out_of_range", "rms_distance_error_mm", "lost_frames", "cycle_hz")
            if k in summary
        ]  # fmt: skip
        detail = ", ".join(f"{k}={summary[k]}" for k in keys)
        print(f"step {summary['step']} {summary['kind']} ({summary['name']}): {detail}")
        if "table" in summary:
            print(summary["table"])

    result = run_script(
        args.experiment,
        run_dir=args.run_dir,
        progress=TerminalProgress(not args.quiet),
        on_result=_report,
    )
    print(f"run folder: {result.folder.path}")
    return 0
