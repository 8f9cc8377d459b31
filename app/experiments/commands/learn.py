"""``eigenservo learn``: acquire the learning images over a grid and fit a model."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from ..config import config_to_dict
from ..options import parse_learn
from ._common import TerminalProgress, add_run_dir


def add_learn_options(parser: argparse.ArgumentParser) -> None:
    """The learning flags (shared with ``bench`` variants)."""
    parser.add_argument("--scene", default="pcb", help="pcb, hole-slot or socket (default pcb)")
    parser.add_argument(
        "--dofs", help="learned DOFs, comma-separated subset of x,y,z,theta (default: the scene's)"
    )
    parser.add_argument(
        "--range",
        help="half-width of the learned box per DOF, e.g. 10mm,10mm (the paper's 2 cm x 2 cm) "
        "or 1cm,1cm,10deg; bare numbers are metres / degrees",
    )
    parser.add_argument("--grid", help="samples per DOF, e.g. 21,21 (or one number for all)")
    parser.add_argument("--window", type=int, help="window side in pixels (default: the scene's)")
    parser.add_argument("--dims", type=int, help="eigenspace dimension K (default: the scene's)")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    parser.add_argument("--no-noise", dest="noise", action="store_false", help="sensor noise off")
    parser.add_argument("--supersample", type=int, help="render supersampling factor")
    parser.add_argument(
        "--prefilter",
        help="image prefilter: gaussian[:SIGMA_PX], highpass[:SIGMA_PX] or none "
        "(default gaussian:1, a 1 px Gaussian blur)",
    )
    parser.add_argument("--density", type=int, help="dense manifold samples per DOF")
    parser.add_argument("--mesh", help="learn a user object: mesh file (OBJ/STL/...)")
    parser.add_argument("--texture", help="texture image for --mesh")
    parser.add_argument("--workers", type=int, help="acquisition processes (default: all cores)")
    parser.add_argument(
        "--threshold-images",
        type=int,
        metavar="N",
        help="held-out renders at random displacements in the box that set the out-of-range "
        "threshold on d (1.5 x their largest d; default 30); 0 = half a learning step",
    )
    parser.add_argument(
        "--auto-exposure",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="meter the camera's exposure every frame, so that a brighter or dimmer light "
        "does not clip the 8-bit sensor (default off: the fixed exposure)",
    )


def learn_options(args: argparse.Namespace) -> dict[str, object]:
    return {
        "scene": args.scene,
        "dofs": args.dofs,
        "range": args.range,
        "grid": args.grid,
        "window": args.window,
        "dims": args.dims,
        "seed": args.seed,
        "noise": args.noise,
        "supersample": args.supersample,
        "prefilter": args.prefilter,
        "density": args.density,
        "mesh": args.mesh,
        "texture": args.texture,
        "workers": args.workers,
        "threshold_images": args.threshold_images,
        "auto_exposure": args.auto_exposure,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_learn_options(parser)
    parser.add_argument("--out", metavar="MODEL.npz", help="where to save the model")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..learn import learn
    from ..runs import make_run_folder

    config = parse_learn(learn_options(args))
    if args.mesh and not Path(args.mesh).is_file():
        raise FileNotFoundError(f"mesh file {args.mesh!r} does not exist")
    if args.texture and not Path(args.texture).is_file():
        raise FileNotFoundError(f"texture file {args.texture!r} does not exist")
    folder = make_run_folder("learn", args.run_dir)
    folder.write_config({"command": "learn", "learn": config_to_dict(config)})
    result = learn(config, out=folder.model_path, progress=TerminalProgress(not args.quiet))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(folder.model_path, args.out)
    summary = result.summary()
    summary["model"] = str(Path(args.out) if args.out else folder.model_path)
    folder.write_results(summary)
    ev = summary["explained_variance"]
    print(
        f"learned {config.n_images} images ({'x'.join(map(str, config.grid))} over "
        f"{','.join(config.dofs)}) into a {config.dims}-D eigenspace "
        f"({100 * sum(ev):.1f}% of the variance) in {result.learn_s:.1f} s"
    )
    print(f"model: {summary['model']}")
    print(f"run folder: {folder.path}")
    return 0
