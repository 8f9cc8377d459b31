"""``eigenservo position``: positioning trials with a learned model."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from ..config import config_to_dict
from ..errors import ModelMismatch
from ..options import parse_position
from ._common import TerminalProgress, add_run_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    parser.add_argument("--trials", type=int, default=1000, help="random displacements (1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the displacements (0)")
    parser.add_argument(
        "--closed-loop",
        action="store_true",
        help="repeat estimate-and-move until below --tolerance or --max-iterations moves "
        "(default: single shot, the paper's protocol)",
    )
    parser.add_argument(
        "--fine-model",
        metavar="FINE.npz",
        help="closed loop: a second model of the same scene (e.g. learned without prefilter) "
        "used after the first move (coarse to fine)",
    )
    parser.add_argument("--max-iterations", type=int, help="moves allowed in closed loop (5)")
    parser.add_argument("--tolerance", help="closed-loop stop tolerance, e.g. 0.002mm")
    parser.add_argument("--tolerance-angle", help="closed-loop theta tolerance, e.g. 0.002deg")
    parser.add_argument(
        "--range-fraction", type=float, help="draw displacements from this fraction of the box (1)"
    )
    parser.add_argument("--repeatability", help="robot repeatability (std), e.g. 0.01mm")
    parser.add_argument("--no-noise", dest="noise", action="store_false", help="sensor noise off")
    parser.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    parser.add_argument(
        "--robust",
        action="store_true",
        help="occlusion-tolerant locate (model.locate_robust): rejects outlier pixels "
        "(occluders, highlights) before projecting; an untrusted image counts as out of range and "
        "is never acted on; slower than the plain locate",
    )
    parser.add_argument("--scene", help="check that the model was learned on this scene")
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..figures import plot_position_histogram
    from ..learn import check_scene, load_model
    from ..position import position
    from ..runs import make_run_folder, write_json_atomic

    config = parse_position(
        {
            "trials": args.trials,
            "seed": args.seed,
            "closed_loop": args.closed_loop,
            "max_iterations": args.max_iterations,
            "tolerance": args.tolerance,
            "tolerance_angle": args.tolerance_angle,
            "range_fraction": args.range_fraction,
            "repeatability": args.repeatability,
            "noise": args.noise,
            "workers": args.workers,
            "robust": args.robust,
        }
    )
    loaded = load_model(args.model)
    check_scene(loaded, args.scene)
    if args.fine_model:
        fine = load_model(args.fine_model)
        if (fine.config.scene, fine.config.dofs) != (loaded.config.scene, loaded.config.dofs):
            raise ModelMismatch(
                f"--fine-model was learned on {fine.config.scene} over {','.join(fine.config.dofs)}, "
                f"the model on {loaded.config.scene} over {','.join(loaded.config.dofs)}"
            )
        loaded = dataclasses.replace(loaded, fine=fine.model, fine_path=fine.path)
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
    print(f"run folder: {folder.path}")
    return 0
