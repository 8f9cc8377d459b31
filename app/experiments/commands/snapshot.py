"""``eigenservo snapshot``: save the camera window and full image at a displacement."""

from __future__ import annotations

import argparse

from ..units import parse_angle_rad, parse_dof_values, parse_length_m


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", default="pcb", help="pcb, hole-slot or socket (default pcb)")
    parser.add_argument(
        "--robot", default="scara", choices=("scara", "arm6"), help="the arm (default scara)"
    )
    parser.add_argument(
        "--q",
        default="0,0",
        help="displacement X,Y[,THETA], e.g. 2mm,-1mm,3deg (bare numbers: metres, degrees), "
        "or one value per --dofs",
    )
    parser.add_argument(
        "--dofs", help="the DOFs --q gives, e.g. x,y,z,rx,ry,rz (default: x,y[,theta])"
    )
    parser.add_argument("--out", required=True, metavar="FILE.png", help="window PNG to write")
    parser.add_argument("--window", type=int, help="window side in pixels (default: the scene's)")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    parser.add_argument("--no-noise", dest="noise", action="store_false", help="sensor noise off")
    parser.add_argument("--turntable", default="0deg", help="turntable angle (socket scene)")


def parse_q(text: str, dofs: str | None = None) -> list[float] | dict[str, float]:
    if dofs:
        names = tuple(d.strip() for d in dofs.split(",") if d.strip())
        return dict(zip(names, parse_dof_values(text, names), strict=True))
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if len(parts) not in (2, 3):
        raise ValueError(f"--q needs X,Y or X,Y,THETA, got {text!r}")
    q = [parse_length_m(parts[0]), parse_length_m(parts[1])]
    if len(parts) == 3:
        q.append(parse_angle_rad(parts[2]))
    return q


def run(args: argparse.Namespace) -> int:
    from ..snapshots import snapshot

    written = snapshot(
        args.scene,
        parse_q(args.q, args.dofs),
        args.out,
        robot=args.robot,
        window_px=args.window,
        seed=args.seed,
        noise=args.noise,
        turntable_angle_rad=parse_angle_rad(args.turntable),
    )
    if isinstance(written, list | tuple):
        for w in written:
            print(f"wrote {w}")
    else:
        print(f"wrote {written if written is not None else args.out}")
    return 0
