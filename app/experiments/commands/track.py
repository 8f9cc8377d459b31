"""``eigenservo track``: track the socket on the turntable with a learned model.

With ``--camera 0|FILE|URL|tcp://HOST:PORT`` the frames come from a real or
recorded camera instead (:func:`app.experiments.live.track_camera`): a dry
run, or with ``--robot-at tcp://HOST:PORT`` a robot commanded over the TCP
robot protocol.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import CameraConfig, TrackConfig, config_to_dict
from ..device_models import refuse_simulating
from ..options import add_options, options_from_args, parse_track, read_options
from ._common import TerminalProgress, add_run_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    add_options(parser, TrackConfig)
    add_options(parser, CameraConfig)
    parser.add_argument("--scene", help="check that the model was learned on this scene")
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    add_run_dir(parser)


#: the TrackConfig options that apply to a camera (the rest describe the simulated turntable)
_CAMERA_KEYS = ("lost_distance", "robust", "duration")


def _run_camera(args: argparse.Namespace, cam: CameraConfig) -> int:
    """``track --camera``: locate every frame of a camera; command a robot if given."""
    import sys

    import eigenspace
    from app.devices.cameras import open_camera

    from ..live import model_dofs, track_camera
    from ..runs import make_run_folder, write_json_atomic

    given = options_from_args(args, TrackConfig)
    other = sorted(k for k in given if k not in _CAMERA_KEYS)
    if other:
        flags = ", ".join("--" + k.replace("_", "-") for k in other)
        raise ValueError(
            f"{flags} describe(s) the simulated turntable and cannot be used with --camera "
            "(use --lost-distance, --robust, --duration)"
        )
    config = parse_track(given, source="cli")
    if args.scene:
        raise ValueError("--scene checks a simulated model's scene: not with --camera")
    model = eigenspace.load(args.model)
    model_dofs(model)  # a model that does not name its DOFs fails before anything is opened
    centre = None
    if cam.window_at_px is not None:
        centre = (round(cam.window_at_px[0]), round(cam.window_at_px[1]))
    robot = None
    h, w = (int(v) for v in model.input_shape)
    with open_camera(str(cam.camera), window_px=(h, w), window_at_px=centre) as camera:
        if cam.robot_at is not None:
            from app.devices.tcp_robot import TcpRobot

            robot = TcpRobot(cam.robot_at)
        folder = make_run_folder("track", args.run_dir)
        folder.copy_model(args.model)
        folder.write_config(
            {"command": "track", "model": str(args.model), "camera": config_to_dict(cam),
             "track": config_to_dict(config)}
        )  # fmt: skip
        try:
            result = track_camera(
                model, camera, robot=robot, gain=cam.gain, max_frames=cam.max_frames,
                duration_s=None if getattr(camera, "is_file", False) else config.duration_s,
                lost_distance=config.lost_distance, robust=config.robust,
                source=str(cam.camera), robot_name=cam.robot_at,
            )  # fmt: skip
        finally:
            if robot is not None:
                robot.close()
    data = result.to_json()
    folder.write_results(data)
    if args.json:
        write_json_atomic(Path(args.json), data)
    c = data["cycle_ms"]["median"]
    print(
        f"located {data['frames']} frames from {cam.camera}"
        f"{f', commanding {cam.robot_at}' if cam.robot_at else ' (dry run)'}: lost frames "
        f"{data['lost_frames']}, cycle median {c if c is None else f'{c:.2f}'} ms"
        + (f" (the source gives {data['source_fps']:g} fps)" if data["source_fps"] else "")
    )
    print(f"run folder: {folder.path}")
    if data["stop_reason"]:
        print(f"eigenservo track: the run ended early, {data['stop_reason']}", file=sys.stderr)
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    cam = CameraConfig(**read_options(CameraConfig, options_from_args(args, CameraConfig)))
    if cam.camera is not None:
        return _run_camera(args, cam)
    from ..figures import plot_tracking
    from ..learning import check_scene, load_model
    from ..runs import make_run_folder, write_json_atomic
    from ..tracking import track

    config = parse_track(options_from_args(args, TrackConfig), source="cli")
    loaded = load_model(args.model)
    refuse_simulating(loaded.model, args.model, "track")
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
