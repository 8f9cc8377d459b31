"""``eigenservo position``: positioning trials with a learned model."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import PositionConfig, config_to_dict
from ..options import add_options, options_from_args, parse_position
from ._common import TerminalProgress, add_run_dir, with_fine_model


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    parser.add_argument(
        "--fine-model",
        metavar="FINE.npz",
        help="closed loop: a second model of the same scene (e.g. learned without prefilter) "
        "used after the first move (coarse to fine)",
    )
    add_options(parser, PositionConfig)
    parser.add_argument("--scene", help="check that the model was learned on this scene")
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..figures import plot_position_histogram
    from ..learning import check_scene, load_model
    from ..positioning import position
    from ..runs import make_run_folder, write_json_atomic

    config = parse_position(options_from_args(args, PositionConfig), source="cli")
    loaded = load_model(args.model)
    check_scene(loaded, args.scene)
    loaded = with_fine_model(loaded, args.fine_model)
    folder = make_run_folder("position", args.run_dir)
    folder.copy_model(loaded.path or args.model)
    folder.write_config(
        {
            "command": "position",
            "model": str(args.model),
            "learn": config_to_dict(loaded.config),
            "position": config_to_dict(config),
        }
    )
    result = position(loaded, config, progress=TerminalProgress(not args.quiet))
    data = result.to_json()
    folder.write_results(data)
    plot_position_histogram(result, folder.figure("errors"))
    if args.json:
        write_json_atomic(Path(args.json), data)
    t = data["translation_error_mm"]
    line = (
        f"{data['trials']} {config.mode.replace('_', '-')} trials: translation error "
        f"mean {t['mean']:.4f} mm, std {t['std']:.4f}, median {t['median']:.4f}, "
        f"p95 {t['p95']:.4f}, max {t['max']:.4f}"
        if t["mean"] is not None
        else f"{data['trials']} trials: none acted on"
    )
    print(line)
    if "rotation_error_deg" in data and data["rotation_error_deg"]["mean"] is not None:
        r = data["rotation_error_deg"]
        print(f"rotation error mean {r['mean']:.4f} deg, std {r['std']:.4f}, max {r['max']:.4f}")
    print(
        f"out of range: {data['out_of_range']}; locate median {data['locate_ms']['median']:.2f} ms"
    )
    if result.warning:
        print(result.warning)
    print(f"run folder: {folder.path}")
    return 0
