"""``eigenservo record``: write a simulated learning set to a folder (PNG images + poses.csv)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..config import LearnConfig, config_to_dict
from ..options import add_options, options_from_args, parse_learn
from ._common import TerminalProgress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_options(parser, LearnConfig)
    parser.add_argument(
        "--out", required=True, metavar="DIR",
        help="folder to write: the window images, poses.csv and desired_full.png",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import cv2

    import rig

    from ..learning import acquire_images, grid_points, rig_config, to_full_q
    from ..recorded import write_set

    config = parse_learn(options_from_args(args, LearnConfig), source="cli")
    images = acquire_images(config, progress=TerminalProgress(not args.quiet))
    out = Path(args.out)
    poses = write_set(out, images, grid_points(config), config.dofs)
    # the desired pose's full camera frame, as a user would photograph it
    with rig.World(rig_config(config)) as world:
        world.move_to(to_full_q(grid_points(config)[:1] * 0.0, config.dofs)[0], teleport=True)
        cap = world.capture()
    full = out / "desired_full.png"
    if not cv2.imwrite(str(full), cap.rgb[:, :, ::-1].copy()):
        raise OSError(f"could not write {str(full)!r}")
    u0, v0, w, h = cap.window_box
    (out / "recording.json").write_text(
        json.dumps(
            {"learn": config_to_dict(config),
             "window_box_px": {"u0": u0, "v0": v0, "width": w, "height": h}},
            indent=2,
        ) + "\n"
    )  # fmt: skip
    print(f"wrote {len(images)} images and {poses} ({'x'.join(map(str, config.grid))} over "
          f"{','.join(config.dofs)})")  # fmt: skip
    print(f"desired full frame: {full}")
    return 0
