"""``eigenservo track``: track the socket on the turntable with a learned model."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import TrackConfig, config_to_dict
from ..options import add_options, options_from_args, parse_track
from ._common import TerminalProgress, add_run_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    add_options(parser, TrackConfig)
    parser.add_argument("--scene", help="check that the model was learned on this scene")
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..figures import plot_tracking
    from ..learning import check_scene, load_model
    from ..runs import make_run_folder, write_json_atomic
    from ..tracking import track

    config = parse_track(options_from_args(args, TrackConfig), source="cli")
    loaded = load_model(args.model)
    check_scene(loaded, args.scene)
    folder = make_run_folder("track", args.run_dir)
    folder.copy_model(loaded.path or args.model)
    folder.write_config(
        {
            "command": "track",
            "model": str(args.model),
            "learn": config_to_dict(loaded.config),
            "track": config_to_dict(config),
        }
    )
    result = track(loaded, config, progress=TerminalProgress(not args.quiet))
    data = result.to_json()
    folder.write_results(data)
    plot_tracking(result, folder.figure("tracking"))
    if args.json:
        write_json_atomic(Path(args.json), data)
    print(
        f"tracked {data['frames']} frames at {data['speed_mm_s']:.1f} mm/s: RMS distance error "
        f"{data['rms_distance_error_mm']:.4f} mm, max {data['max_distance_error_mm']:.4f} mm, "
        f"lost frames {data['lost_frames']}"
    )
    print(
        f"cycle (render + locate + control): median {data['cycle_ms']['median']:.1f} ms "
        f"= {data['cycle_hz']:.0f} Hz"
    )
    if data.get("stop_reason"):
        print(f"the run ended early, {data['stop_reason']}")
    print(f"run folder: {folder.path}")
    return 0
