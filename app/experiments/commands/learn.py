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
    parser.add_argument(
        "--json", metavar="LEARN.json", help="write the learn summary (and learnability) here"
    )
    add_run_dir(parser)


def run(args: argparse.Namespace) -> int:
    from ..learning import learn, user_object_appearance, weak_warning
    from ..runs import make_run_folder, write_json_atomic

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
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(folder.model_path, args.out)
    summary = result.summary()
    if appearance is not None:
        summary["appearance"] = appearance
    summary["model"] = str(Path(args.out) if args.out else folder.model_path)
    folder.write_results(summary)
    if args.json:
        write_json_atomic(Path(args.json), summary)
    ev = summary["explained_variance"]
    print(
        f"learned {config.n_images} images ({'x'.join(map(str, config.grid))} over "
        f"{','.join(config.dofs)}) into a {config.dims}-D eigenspace "
        f"({100 * sum(ev):.1f}% of the variance) in {result.learn_s:.1f} s"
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
