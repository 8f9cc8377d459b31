"""Helpers shared by the subcommands: the terminal progress bar (tqdm), common flags, output."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from tqdm import tqdm

from ..events import Progress

__all__ = ["TerminalProgress", "add_run_dir", "print_json_summary"]


class TerminalProgress:
    """The engine's :class:`Progress` events as one tqdm bar per stage on stderr.

    Not a TTY (a log file, CI): the bar is redrawn at most every 5 s.  Nothing is
    drawn before the first unit of work, so an early error stays one line.
    """

    def __init__(self, enabled: bool = True, stream: Any = None) -> None:
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._bar: tqdm[Any] | None = None
        self._stage: str | None = None

    def __call__(self, p: Progress) -> None:
        if not self.enabled or (p.done == 0 and p.total > 0):
            return
        final = p.done >= p.total
        if self._bar is None or p.stage != self._stage:
            self.close()
            if final and p.stage == self._stage:
                return  # a repeated final event of the stage just finished
            self._stage = p.stage
            self._bar = tqdm(
                total=p.total, desc=f"{p.stage:>8}", file=self.stream, leave=True,
                mininterval=0.1 if self.tty else 5.0, dynamic_ncols=self.tty,
                ascii=not self.tty,
            )  # fmt: skip
        bar = self._bar
        if bar.total != p.total:
            bar.total = p.total
        if p.message:
            bar.set_postfix_str(p.message, refresh=False)
        bar.update(p.done - bar.n)
        if final:
            self.close()

    def close(self) -> None:
        """Finish the current bar (if any)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def with_fine_model(loaded: Any, fine_path: str | Sequence[str] | None) -> Any:
    """``loaded`` with the ``--fine-model`` file(s) as its fine stage(s), if given.

    One file (or a comma-separated list, coarse to fine: a cascade); each must be
    learned on the same scene over the same DOFs.  The camera then renders with the
    finest stage's supersampling.
    """
    if not fine_path:
        return loaded
    from ..learning import load_model

    paths = fine_path.split(",") if isinstance(fine_path, str) else list(fine_path)
    return loaded.with_stages(load_model(p.strip()) for p in paths if p.strip())


def with_assist_model(loaded: Any, assist_path: str | None, dofs: Sequence[str]) -> Any:
    """``loaded`` with the ``--assist-model`` file giving ``--assist-dofs``, if given
    (:meth:`~app.experiments.learning.LoadedModel.with_assist`)."""
    if not assist_path:
        return loaded
    from ..learning import load_model

    return loaded.with_assist(load_model(assist_path), dofs)


def add_run_dir(parser: argparse.ArgumentParser) -> None:
    """``--run-dir`` and ``--quiet``, common to every experiment command."""
    parser.add_argument(
        "--run-dir",
        metavar="DIR",
        help="folder for the run record (config, model, results JSON, figures); "
        "default runs/<UTC timestamp>-<command>/",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def print_json_summary(data: dict[str, Any], keys: list[str]) -> None:
    """Print a few fields of a report as ``key: value`` lines on stdout."""
    for k in keys:
        if k in data:
            v = data[k]
            print(f"{k}: {json.dumps(v) if isinstance(v, dict | list) else v}")
