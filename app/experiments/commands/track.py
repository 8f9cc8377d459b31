"""``eigenservo track``: track the socket on the turntable with a learned model."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import config_to_dict
from ..options import parse_track
from ._common import TerminalProgress, add_run_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    parser.add_argument("--speed", default="5cm/s", help="object speed on its circle (5cm/s)")
    parser.add_argument("--duration", default="10s", help="simulated duration (10s)")
    parser.add_argument("--rate", default="30Hz", help="simulated camera frame rate (30Hz)")
    parser.add_argument("--delay", type=int, default=1, help="processing delay in frames (>= 1)")
    parser.add_argument(
        "--controller",
        default="kalman",
        choices=["pid", "alpha_beta", "alpha-beta", "kalman"],
        help="control law: kalman (constant-velocity, default), alpha_beta, pid",
    )
    parser.add_argument("--kp", type=float, help="PID proportional gain (1)")
    parser.add_argument("--ki", type=float, help="PID integral gain per frame (0)")
    parser.add_argument("--kd", type=float, help="PID derivative gain (0)")
    parser.add_argument("--alpha", type=float, help="alpha-beta alpha (0.7)")
    parser.add_argument("--beta", type=float, help="alpha-beta beta (0.3)")
    parser.add_argument("--lead", help="extra prediction horizon for joint lag, e.g. 20ms")
    parser.add_argument(
        "--process-noise", type=float, help="Kalman white-acceleration density (1e-3)"
    )
    parser.add_argument("--measurement-noise", help="Kalman measurement std, e.g. 0.1mm")
    parser.add_argument(
        "--lost-distance", type=float, help="d above which a frame is lost (model's threshold)"
    )
    parser.add_argument("--settle", help="start-up time left out of the statistics (1s)")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    parser.add_argument("--no-noise", dest="noise", action="store_false", help="sensor noise off")
    parser.add_argument(
        "--robust",
        action="store_true",
        help="occlusion-tolerant locate (model.locate_robust): rejects outlier pixels "
        "(occluders, highlights) before projecting; an untrusted frame is lost (the robot holds); "
        "slower than the plain locate",
    )
    parser.add_argument("--scene", help="check that the model was learned on this scene")
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..figures import plot_tracking
    from ..learn import check_scene, load_model
    from ..runs import make_run_folder, write_json_atomic
    from ..track import track

    config = parse_track(
        {
            "speed": args.speed,
            "duration": args.duration,
            "rate": args.rate,
            "delay": args.delay,
            "controller": args.controller,
            "kp": args.kp,
            "ki": args.ki,
            "kd": args.kd,
            "alpha": args.alpha,
            "beta": args.beta,
            "lead": args.lead,
            "process_noise": args.process_noise,
            "measurement_noise": args.measurement_noise,
            "lost_distance": args.lost_distance,
            "settle": args.settle,
            "seed": args.seed,
            "noise": args.noise,
            "robust": args.robust,
        }
    )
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
