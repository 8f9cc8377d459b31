"""``eigenservo snapshot``: save the camera window and full image at a displacement."""

from __future__ import annotations

import argparse

from ..config import SnapshotConfig
from ..options import add_options, options_from_args, parse_snapshot


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_options(parser, SnapshotConfig)
    parser.add_argument("--out", required=True, metavar="FILE.png", help="window PNG to write")


def run(args: argparse.Namespace) -> int:
    from ..snapshots import snapshot

    cfg = parse_snapshot(options_from_args(args, SnapshotConfig), source="cli")
    written = snapshot(
        cfg.scene,
        cfg.displacement(),
        args.out,
        robot=cfg.robot,
        window_px=cfg.window_px,
        seed=cfg.seed,
        noise=cfg.noise,
        turntable_angle_rad=cfg.turntable_angle_rad,
        mesh_path=cfg.mesh_path,
        texture_path=cfg.texture_path,
        mesh_scale=cfg.mesh_scale,
    )
    if isinstance(written, list | tuple):
        for w in written:
            print(f"wrote {w}")
    else:
        print(f"wrote {written if written is not None else args.out}")
    return 0
