"""``eigenservo position``: positioning trials with a learned model."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from ..config import CameraConfig, PositionConfig, config_to_dict
from ..device_models import refuse_other_options, refuse_simulating, window_centre
from ..errors import ConfigError
from ..options import add_options, options_from_args, parse_position, read_options
from ..stats import axis_means
from ._common import TerminalProgress, add_run_dir, with_assist_model, with_fine_model

#: the CameraConfig options of position
_DEVICE_KEYS = ("camera", "robot_at", "window_at")
#: the PositionConfig options that apply on a robot over TCP (the rest describe the simulator)
_ROBOT_KEYS = (
    "trials", "seed", "mode", "closed_loop", "max_iterations", "tolerance", "tolerance_angle",
    "range_fraction", "robust", "fine_model", "assist_model", "assist_dofs",
)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    add_options(parser, PositionConfig)
    add_options(parser, CameraConfig, only=_DEVICE_KEYS)
    parser.add_argument("--scene", help="check that the model was learned on this scene")
    parser.add_argument("--json", metavar="OUT.json", help="also write the results JSON here")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..figures import plot_position_histogram
    from ..learning import check_scene, load_model
    from ..positioning import position
    from ..runs import make_run_folder, write_json_atomic

    cam = CameraConfig(
        **read_options(CameraConfig, options_from_args(args, CameraConfig, only=_DEVICE_KEYS),
                       source="cli")
    )  # fmt: skip
    given = options_from_args(args, PositionConfig)
    if cam.camera is not None:
        if cam.robot_at is None:
            raise ConfigError(
                "position --camera needs --robot-at tcp://HOST:PORT, the robot that moves it"
            )
        refuse_other_options(given, _ROBOT_KEYS, "a robot over TCP (--robot-at)")
        if args.scene:
            raise ConfigError("--scene checks a simulated model's scene: not with --robot-at")
    config = parse_position(given, source="cli")
    if cam.camera is not None:
        import eigenspace

        from ..learning import LoadedModel, config_for_recorded, config_of

        if not Path(args.model).is_file():
            raise FileNotFoundError(f"model file {args.model!r} does not exist")
        model = eigenspace.load(args.model)
        # a model learned from a folder (learn --images) has no simulator config: its box
        meta = getattr(model, "metadata", {}) or {}
        recorded = "eigenservo_learn_config" not in meta
        conf = config_for_recorded(model) if recorded else config_of(model)
        loaded = LoadedModel(model, conf, Path(args.model))
    else:
        loaded = load_model(args.model)
        refuse_simulating(loaded.model, args.model, "position")
    check_scene(loaded, args.scene)
    loaded = with_fine_model(loaded, config.fine_model)
    loaded = with_assist_model(loaded, config.assist_model, config.assist_dofs)
    with contextlib.ExitStack() as stack:
        robot = camera = None
        if cam.camera is not None:
            from app.devices.cameras import open_camera
            from app.devices.tcp_robot import TcpRobot

            h, w = (int(v) for v in loaded.model.input_shape)
            centre = window_centre(loaded.model, cam.window_at_px)
            camera = stack.enter_context(
                open_camera(str(cam.camera), window_px=(h, w), window_at_px=centre)
            )
            robot = stack.enter_context(TcpRobot(str(cam.robot_at)))
        folder = make_run_folder("position", args.run_dir)
        folder.copy_model(loaded.path or args.model)
        record: dict[str, object] = {
            "command": "position",
            "model": str(args.model),
            "learn": config_to_dict(loaded.config),
            "position": config_to_dict(config),
        }
        if robot is not None:
            record.update(camera=cam.camera, robot_at=cam.robot_at)
        folder.write_config(record)
        result = position(
            loaded, config, progress=TerminalProgress(not args.quiet), robot=robot, camera=camera
        )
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
    if len(data["dofs"]) > 1 and t["mean"] is not None:
        # the norms above hide which DOF is off (in 6 DOF, the x - ry and y - rx diagonals)
        print("per DOF, mean |error|: " + axis_means(data["axis_error"], 4))
    print(
        f"out of range: {data['out_of_range']}; locate median {data['locate_ms']['median']:.2f} ms"
    )
    if result.warning:
        print(result.warning)
    print(f"run folder: {folder.path}")
    if result.stop_reason:
        print(
            f"eigenservo position: the run ended early, {result.stop_reason} (the "
            f"{data['trials']} trials before it are in {folder.path})",
            file=sys.stderr,
        )
        return 1
    return 0
