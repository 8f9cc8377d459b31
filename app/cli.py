"""The ``eigenservo`` command line.

Subcommands are registered lazily: the top-level parser knows only their names
and one-line help, and a subcommand's module (which may pull in numpy,
pybullet or viser) is imported only when that subcommand runs, so
``eigenservo --help`` is instant.  Each subcommand module exposes
``add_arguments(parser)`` and ``run(args) -> int``.

Errors from bad user input (``ValueError`` and the project's own exception
types) are printed as one line on stderr with exit status 2; genuine bugs
still crash with a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import Any, NamedTuple, NoReturn

__all__ = ["COMMANDS", "build_parser", "main"]


class _Command(NamedTuple):
    module: str
    help: str
    #: the command may import pybullet (its banner is silenced first); False for a command
    #: that never does, which then starts without pybullet's import time
    pybullet: bool = True


COMMANDS: dict[str, _Command] = {
    "learn": _Command(
        "app.experiments.commands.learn",
        "move over a grid of displacements, acquire the window, fit and save a model",
    ),
    "record": _Command(
        "app.experiments.commands.record",
        "write a simulated learning set to a folder (PNG images and poses.csv)",
    ),
    "locate": _Command(
        "app.experiments.commands.locate",
        "the displacement in each of some images (PNG) or camera frames, from a learned model",
        pybullet=False,
    ),
    "position": _Command(
        "app.experiments.commands.position",
        "positioning trials (single-shot or closed-loop) with a learned model",
    ),
    "track": _Command(
        "app.experiments.commands.track",
        "track the socket on the turntable with a learned model",
    ),
    "insert": _Command(
        "app.experiments.commands.insert",
        "position with a method, then insert the peg (hole-slot) or the chip (pcb)",
    ),
    "snapshot": _Command(
        "app.experiments.commands.snapshot",
        "render the camera window and full image at a displacement to PNG",
    ),
    "run": _Command(
        "app.experiments.commands.script",
        "run a scripted experiment (a TOML file of learn/position/track/bench steps)",
    ),
    "serve": _Command("app.gui.server", "open the browser viewer (viser)"),
}

BENCH_COMMANDS: dict[str, _Command] = {
    "paper": _Command(
        "app.experiments.commands.bench_paper",
        "reproduce the paper's experiments and print them side by side with its figures",
    ),
    "eigenspace": _Command("eigenspace.bench", "benchmark the eigenspace core (fit, locate)"),
    "rig": _Command("rig.bench", "benchmark the simulated rig (render, acquire)"),
    "peers": _Command("app.peers.bench", "compare against baseline methods"),
    "robustness": _Command(
        "app.robustness.bench", "out-of-range detection, appearance changes, occlusion"
    ),
    "soak": _Command("app.robustness.soak", "tracking soak: memory over minutes of simulated time"),
    "user": _Command(
        "app.experiments.user_bench",
        "user objects: own texture, untextured refusal, two windows, covariance calibration",
    ),
    "insertion": _Command(
        "app.experiments.insertion_bench",
        "insertion success against clearance for each positioning method (peg, chip)",
    ),
    "cluster": _Command(
        "app.cluster.bench", "learning on a Dask cluster vs the local pool (memory, time, equality)"
    ),
    "recorded": _Command(
        "app.experiments.recorded_bench",
        "learning sets from other software, locate's start-up, track of a 30 fps video",
    ),
    "basin": _Command(
        "app.experiments.basin",
        "convergence basin: eigenspace closed loop vs photometric servoing (in-house, ViSP)",
    ),
    "dof": _Command(
        "app.experiments.dof_bench",
        "positioning in 4 and 6 DOF (SCARA, arm): single shot, cascade closed loop, Cramer-Rao",
    ),
    "dof-timing": _Command(
        "app.experiments.dof_timing",
        "the six-axis arm's speed: learning 8192 poses at 256 px end to end, locate after a render",
    ),
}

_EPILOG = """\
units: lengths accept mm, cm, m (bare numbers are metres); angles accept deg,
rad (bare numbers are degrees); speeds cm/s, mm/s, m/s; durations s, ms;
rates Hz.  Examples: --range 10mm,10mm   --range 1cm,1cm,10deg   --speed 5cm/s
"""


def _module_missing(exc: ModuleNotFoundError, module: str) -> bool:
    """True if ``exc`` says ``module`` itself (or a parent package) is absent."""
    if exc.name is None:
        return False
    return module == exc.name or module.startswith(exc.name + ".")


def _quiet_pybullet_import() -> None:
    """Import pybullet with its build-time banner (printed on fd 2) silenced.

    The command line promises one clean line on stderr for bad input; the
    banner would be an extra line on every run.
    """
    if "pybullet" in sys.modules:
        return
    try:
        saved = os.dup(2)
    except OSError:
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            try:
                importlib.import_module("pybullet")
            except ImportError:
                pass
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _load(module: str, pybullet: bool = True) -> object | None:
    if pybullet and not module.startswith("eigenspace"):
        _quiet_pybullet_import()
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if _module_missing(exc, module):
            return None
        raise


def _version() -> str:
    """The installed distribution's version (package metadata), or why there is none."""
    from importlib import metadata

    try:
        return metadata.version("eigenservo")
    except metadata.PackageNotFoundError:
        return "unknown (not installed: no package metadata; pip install -e .)"


class _VersionAction(argparse.Action):
    """``--version``: the version looked up only when asked (package metadata takes a while)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        kwargs.setdefault("nargs", 0)
        kwargs.setdefault("default", argparse.SUPPRESS)
        kwargs.setdefault("help", "show the version and exit")
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
        print(f"eigenservo {_version()}")  # on stdout, as argparse's own version action
        parser.exit(0)


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line on stderr (exit status 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(argv: Sequence[str] = ()) -> tuple[argparse.ArgumentParser, dict[str, str]]:
    """Build the parser, loading only the subcommand named in ``argv``.

    Returns
    -------
    parser : argparse.ArgumentParser
    unavailable : dict
        Subcommand path (``"serve"``, ``"bench rig"``) -> module name, for the
        selected subcommand if its module is not installed.
    """
    parser = _Parser(
        prog="eigenservo",
        description=(
            "Learn an object's appearance from a hand camera, then position the robot "
            "and track the object from appearance alone (Nayar, Murase & Nene)."
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    positional = [a for a in argv if not a.startswith("-")]
    chosen = positional[0] if positional else None
    unavailable: dict[str, str] = {}

    def _attach(p: argparse.ArgumentParser, name: str, cmd: _Command, selected: bool) -> None:
        if not selected:
            return
        mod = _load(cmd.module, cmd.pybullet)
        if mod is None:
            unavailable[name] = cmd.module
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
            return
        mod.add_arguments(p)  # type: ignore[attr-defined]
        p.set_defaults(_run=mod.run)  # type: ignore[attr-defined]

    for name, cmd in COMMANDS.items():
        p = sub.add_parser(
            name,
            help=cmd.help,
            description=cmd.help,
            epilog=_EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.set_defaults(_name=name)
        _attach(p, name, cmd, chosen == name)

    bench = sub.add_parser("bench", help="benchmarks: paper, eigenspace, rig, peers")
    bench.set_defaults(_print_help=bench.print_help)
    bench_sub = bench.add_subparsers(dest="bench", metavar="BENCH", parser_class=_Parser)
    bench_chosen = positional[1] if chosen == "bench" and len(positional) > 1 else None
    for name, cmd in BENCH_COMMANDS.items():
        p = bench_sub.add_parser(
            name,
            help=cmd.help,
            description=cmd.help,
            epilog=_EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.set_defaults(_name=f"bench {name}")
        _attach(p, f"bench {name}", cmd, bench_chosen == name)
    return parser, unavailable


def _user_error_types() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad input, not a bug (imported only if loaded)."""
    types: list[type[BaseException]] = [ValueError, FileNotFoundError, IsADirectoryError]
    for modname, attrs in (
        ("app.experiments.errors", ("ExperimentError",)),
        ("rig", ("Unreachable",)),
        ("eigenspace", ("EigenspaceError", "ModelFormatError")),
    ):
        mod = sys.modules.get(modname)
        for attr in attrs:
            t = getattr(mod, attr, None) if mod is not None else None
            if isinstance(t, type) and issubclass(t, BaseException):
                types.append(t)
    return tuple(types)


def _cancel_types() -> tuple[type[BaseException], ...]:
    types: list[type[BaseException]] = [KeyboardInterrupt]
    for modname in ("app.experiments.events", "rig"):
        t = getattr(sys.modules.get(modname), "Cancelled", None)
        if isinstance(t, type) and issubclass(t, BaseException):
            types.append(t)
    return tuple(types)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``eigenservo`` console script; returns the exit status."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser, unavailable = build_parser(args_list)
    args = parser.parse_args(args_list)
    name = getattr(args, "_name", None)
    if name is None:
        getattr(args, "_print_help", parser.print_help)(sys.stderr)
        return 2
    if name in unavailable:
        print(
            f"eigenservo {name}: not available in this build (module {unavailable[name]} "
            "is not installed yet)",
            file=sys.stderr,
        )
        return 2
    try:
        return int(args._run(args))
    except _cancel_types():
        print(f"eigenservo {name}: cancelled", file=sys.stderr)
        return 130
    except _user_error_types() as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"eigenservo {name}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
