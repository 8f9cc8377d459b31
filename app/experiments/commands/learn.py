"""``eigenservo learn``: acquire the learning images (a grid or scattered poses), fit a model."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import Any

from ..config import CameraConfig, LearnConfig, RecordedConfig, config_to_dict
from ..device_models import DEVICES_KEY, refuse_other_options
from ..errors import ConfigError
from ..options import add_options, options_from_args, parse_learn, read_options
from ._common import TerminalProgress, add_run_dir

#: the CameraConfig options of learn (its window's centre is LearnConfig's --window-at)
_DEVICE_KEYS = ("camera", "robot_at")


def add_learn_options(parser: argparse.ArgumentParser) -> None:
    """The learning flags, one per option field of :class:`LearnConfig`."""
    add_options(parser, LearnConfig)


def learn_options(args: argparse.Namespace) -> dict[str, object]:
    """The learning options given on the command line (TOML key -> value)."""
    return options_from_args(args, LearnConfig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_learn_options(parser)
    add_options(parser, RecordedConfig)
    add_options(parser, CameraConfig, only=_DEVICE_KEYS)
    parser.add_argument("--out", metavar="MODEL.npz", help="where to save the model")
    parser.add_argument(
        "--json", metavar="LEARN.json", help="write the learn summary (and learnability) here"
    )
    add_run_dir(parser)


#: the LearnConfig options that apply to a recorded set (the rest describe the simulator)
_RECORDED_KEYS = ("window", "window_at", "follow", "dims", "prefilter", "density", "seed")


def _run_images(args: argparse.Namespace) -> int:
    """``learn --images DIR``: fit a model to a learning set on disk (no simulator)."""
    from ..recorded import fit_recorded, read_set
    from ..runs import make_run_folder

    rec = read_options(RecordedConfig, options_from_args(args, RecordedConfig), source="cli")
    given = learn_options(args)
    other = sorted(k for k in given if k not in _RECORDED_KEYS)
    if other:
        flags = ", ".join("--" + k.replace("_", "-") for k in other)
        raise ConfigError(
            f"{flags} describe(s) the simulator and cannot be used with --images "
            f"(use --window, --window-at, --follow, --dims, --prefilter, --density, --seed)"
        )
    # the scene defaults' 1 px Gaussian prefilter, as for a simulated set
    kw: dict[str, Any] = {"prefilter": "gaussian", "prefilter_sigma_px": 1.0, "dims": 15, "seed": 0}
    kw.update(read_options(LearnConfig, given, source="cli"))
    config = RecordedConfig(**rec)
    centres = kw.get("window_centers_px")
    if centres is not None and len(centres) != 1:
        raise ConfigError("--window-at with --images takes one centre X,Y (one window)")
    window_at = None if centres is None else (round(centres[0][0]), round(centres[0][1]))
    recorded = read_set(str(config.images_dir))
    prefilter = kw["prefilter"]
    pre = (
        None
        if prefilter in (None, "none")
        else {"kind": prefilter, "sigma_px": float(kw["prefilter_sigma_px"])}
    )
    folder = make_run_folder("learn", args.run_dir)
    folder.write_config({"command": "learn", "images": str(config.images_dir), "options": given})
    model = fit_recorded(
        recorded, window_px=kw.get("window_px"), window_at_px=window_at,
        dims=int(kw["dims"]), prefilter=pre, density=kw.get("density"), seed=int(kw["seed"]),
        follow_margin_px=int(kw.get("follow_margin_px", 0)),
    )  # fmt: skip
    model.save(folder.model_path)
    out = Path(args.out) if args.out else folder.model_path
    if args.out:
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(folder.model_path, out)
    ev = [float(v) for v in model.explained_variance]
    folder.write_results(
        {"model": str(out), "images": len(recorded.files), "dofs": list(recorded.dofs),
         "dims": int(model.dims), "threshold": float(model.threshold),
         "explained_variance": ev}
    )  # fmt: skip
    print(
        f"learned {len(recorded.files)} images from {config.images_dir} over "
        f"{','.join(recorded.dofs)} into a {model.dims}-D eigenspace "
        f"({100 * sum(ev):.1f}% of the variance)"
    )
    print(f"model: {out}")
    print(f"run folder: {folder.path}")
    return 0


#: the LearnConfig options that apply on a robot over TCP (the rest describe the simulator)
_ROBOT_KEYS = (
    "robot", "dofs", "range", "grid", "sampling", "samples", "window", "window_at", "dims",
    "seed", "prefilter", "density", "allow_weak", "threshold_images",
)  # fmt: skip


def _run_robot(args: argparse.Namespace, cam: CameraConfig) -> int:
    """``learn --robot-at tcp://HOST:PORT --camera ...``: acquire on a real robot, then fit."""
    import contextlib
    import dataclasses
    import sys

    from app.devices import DeviceError
    from app.devices.cameras import open_camera
    from app.devices.tcp_robot import TcpRobot

    from ..learning import learn
    from ..runs import make_run_folder

    if cam.robot_at is None:
        raise ConfigError(
            "learn --camera needs --robot-at tcp://HOST:PORT, the robot that moves the camera "
            "(images already on disk: --images DIR)"
        )
    if args.images is not None:
        raise ConfigError("--images learns from a folder: not with --camera/--robot-at")
    given = learn_options(args)
    refuse_other_options(given, _ROBOT_KEYS, "a robot over TCP (--robot-at)")
    # the centre is in the real camera's frames, not in the simulated sensor LearnConfig checks
    centre = None
    if "window_at" in given:
        read = read_options(CameraConfig, {"window_at": given.pop("window_at")}, source="cli")
        centre = (round(read["window_at_px"][0]), round(read["window_at_px"][1]))
    config = parse_learn(given, source="cli")
    with contextlib.ExitStack() as stack:
        camera = stack.enter_context(
            open_camera(str(cam.camera), window_px=config.window_px, window_at_px=centre)
        )
        robot = stack.enter_context(TcpRobot(cam.robot_at))
        folder = make_run_folder("learn", args.run_dir)
        folder.write_config(
            {"command": "learn", "learn": config_to_dict(config), "camera": cam.camera,
             "robot_at": cam.robot_at, "window_at_px": centre}
        )  # fmt: skip
        images_dir = folder.path / "images"
        try:
            result = learn(
                config, robot=robot, camera=camera, record_to=images_dir,
                progress=TerminalProgress(not args.quiet),
            )  # fmt: skip
        except DeviceError as exc:
            taken = len(list(images_dir.glob("*.png")))
            held = len(list((images_dir / "held_out").glob("*.png")))
            folder.write_results(
                {"stop_reason": str(exc), "images_taken": taken, "held_out_taken": held,
                 "images": str(images_dir)}
            )  # fmt: skip
            print(f"run folder: {folder.path}")
            print(
                f"eigenservo learn: the run ended early, {exc}; the {taken} of "
                f"{config.n_images} learning images taken are in {images_dir}",
                file=sys.stderr,
            )
            return 1
    # where the window was cut, for position / track / locate --camera to cut it there again
    meta = {**result.model.metadata, DEVICES_KEY: {
        "camera": cam.camera, "robot_at": cam.robot_at,
        "window_at_px": None if centre is None else list(centre)}}  # fmt: skip
    model = result.model.replace(metadata=meta)
    model.save(folder.model_path)
    result = dataclasses.replace(result, model=model, path=folder.model_path)
    summary = _publish(
        args, folder, result, {"camera": cam.camera, "robot_at": cam.robot_at,
                               "images_dir": str(images_dir)},
        f" from {cam.camera} on the robot at {cam.robot_at}",
    )  # fmt: skip
    print(f"images: {images_dir}")
    print(f"model: {summary['model']}")
    print(f"run folder: {folder.path}")
    return 0


def _publish(
    args: argparse.Namespace, folder: Any, result: Any, extra: dict[str, Any], source: str = ""
) -> dict[str, Any]:
    """Copy the model to ``--out``, write the summary (with ``extra``) to the run folder and
    ``--json``, print the learned line; the summary."""
    from ..runs import write_json_atomic

    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(folder.model_path, args.out)
    summary = {**result.summary(), **extra}
    summary["model"] = str(Path(args.out) if args.out else folder.model_path)
    folder.write_results(summary)
    if args.json:
        write_json_atomic(Path(args.json), summary)
    config, ev = result.config, summary["explained_variance"]
    follows = (f", the {config.window_px} px window following within {config.follow_margin_px} px"
               if config.follow_margin_px else "")  # fmt: skip
    print(
        f"learned {config.n_images} images ({config.describe_sampling()} over "
        f"{','.join(config.dofs)}){source} into a {config.dims}-D eigenspace "
        f"({100 * sum(ev):.1f}% of the variance){follows} in {result.learn_s:.1f} s"
    )
    return summary


def run(args: argparse.Namespace) -> int:
    cam = CameraConfig(
        **read_options(CameraConfig, options_from_args(args, CameraConfig, only=_DEVICE_KEYS),
                       source="cli")
    )  # fmt: skip
    if cam.camera is not None or cam.robot_at is not None:
        return _run_robot(args, cam)
    if getattr(args, "images", None) is not None:
        return _run_images(args)
    from ..learning import learn, user_object_appearance, weak_warning
    from ..runs import make_run_folder

    config = parse_learn(learn_options(args), source="cli")
    if args.mesh and not Path(args.mesh).is_file():
        raise FileNotFoundError(f"mesh file {args.mesh!r} does not exist")
    if args.texture and not Path(args.texture).is_file():
        raise FileNotFoundError(f"texture file {args.texture!r} does not exist")
    appearance = user_object_appearance(config)  # a bad mesh fails here, before any file
    if appearance is not None:
        print(f"appearance: {appearance}", flush=True)
    folder = make_run_folder("learn", args.run_dir)
    folder.write_config({"command": "learn", "learn": config_to_dict(config)})
    result = learn(config, out=folder.model_path, progress=TerminalProgress(not args.quiet))
    summary = _publish(
        args, folder, result, {} if appearance is None else {"appearance": appearance}
    )
    if result.config.window_centers_px is not None:
        centres = ";".join(f"{u:g},{v:g}" for u, v in result.config.window_centers_px)
        print(f"windows: {result.config.windows} x {config.window_px} px at {centres}")
    if result.learnability is not None:
        print(f"learnability: {result.learnability.describe()}")
        warning = weak_warning(result.model)
        if warning:
            print(warning)
    print(f"model: {summary['model']}")
    print(f"run folder: {folder.path}")
    return 0
