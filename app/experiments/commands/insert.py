"""``eigenservo insert``: position with a method, then insert the peg or the chip (issue 16)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import InsertConfig, config_to_dict
from ..device_models import refuse_simulating
from ..options import add_options, options_from_args, parse_insert
from ._common import TerminalProgress, add_run_dir, with_fine_model


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", required=True, metavar="MODEL.npz",
        help="a model learned on hole-slot (peg into the hole) or pcb (chip into its holder)",
    )  # fmt: skip
    parser.add_argument(
        "--fine-model", metavar="FINE.npz",
        help="closed-loop: a second model of the same scene used after the first move "
        "(coarse to fine, as bench paper does)",
    )  # fmt: skip
    add_options(parser, InsertConfig)
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from rig.insertion import insertion_task

    from ..insertion import insert_trials
    from ..learning import load_model
    from ..runs import make_run_folder, write_json_atomic

    config = parse_insert(options_from_args(args, InsertConfig), source="cli")
    loaded = load_model(args.model)
    refuse_simulating(loaded.model, args.model, "insert")
    insertion_task(loaded.config.scene, loaded.config.seed, config.clearance_m)  # a hole?
    loaded = with_fine_model(loaded, args.fine_model)
    folder = make_run_folder("insert", args.run_dir)
    folder.copy_model(loaded.path or args.model)
    folder.write_config(
        {
            "command": "insert",
            "model": str(args.model),
            "learn": config_to_dict(loaded.config),
            "insert": config_to_dict(config),
        }
    )
    result = insert_trials(loaded, config, progress=TerminalProgress(not args.quiet))
    data = result.to_json()
    folder.write_results(data)
    if args.json:
        write_json_atomic(Path(args.json), data)
    lo, hi = data["success_ci95"]
    print(
        f"{data['trials']} {data['part']} insertions at {data['clearance_mm']:g} mm clearance "
        f"after {data['method']} positioning: success {data['success_rate']:.1%} "
        f"(95% CI {lo:.1%}..{hi:.1%})"
    )
    failures = ", ".join(f"{k} {v}" for k, v in data["failures"].items() if v) or "none"
    print(f"failures: {failures}")
    pe, po, w = data["positioning_error_mm"], data["part_offset_mm"], data["insert_wall_s"]
    if pe["mean"] is not None:
        print(
            f"positioning error mean {pe['mean']:.4f} mm, p95 {pe['p95']:.4f}, max "
            f"{pe['max']:.4f}; part offset from the axis mean {po['mean']:.4f} mm, "
            f"max {po['max']:.4f}; one insertion {w['median']:.2f} s (median wall time)"
        )
    print(f"run folder: {folder.path}")
    return 0
