"""``eigenservo learn``: acquire the learning images over a grid and fit a model."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from ..config import LearnConfig, config_to_dict
from ..options import add_options, options_from_args, parse_learn
from ._common import TerminalProgress, add_run_dir


def add_learn_options(parser: argparse.ArgumentParser) -> None:
    """The learning flags, one per option field of :class:`LearnConfig`."""
    add_options(parser, LearnConfig)


def learn_options(args: argparse.Namespace) -> dict[str, object]:
    """The learning options given on the command line (TOML key -> value)."""
    return options_from_args(args, LearnConfig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_learn_options(parser)
    parser.add_argument("--out", metavar="MODEL.npz", help="where to save the model")
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..learning import learn
    from ..runs import make_run_folder

    config = parse_learn(learn_options(args), source="cli")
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
