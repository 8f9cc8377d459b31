"""Helpers shared by the subcommands: terminal progress bar, common flags, output."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from ..events import Progress

__all__ = ["TerminalProgress", "add_run_dir", "print_json_summary"]


class TerminalProgress:
    """A one-line progress bar on stderr (plain periodic lines when not a TTY)."""

    def __init__(self, enabled: bool = True, stream: Any = None) -> None:
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = 0.0
        self._stage: str | None = None
        self._t0 = time.perf_counter()

    def __call__(self, p: Progress) -> None:
        if not self.enabled or (p.done == 0 and p.total > 0):
            return  # nothing to show yet (and no stray line before an early error)
        now = time.perf_counter()
        if p.stage != self._stage:
            if self._stage is not None and self.tty:
                self.stream.write("\n")
            self._stage, self._t0 = p.stage, now
        final = p.done >= p.total
        if not final and now - self._last < (0.1 if self.tty else 5.0):
            return
        self._last = now
        width = 30
        fill = round(width * p.fraction)
        bar = "#" * fill + "-" * (width - fill)
        eta = ""
        if 0 < p.done < p.total:
            eta = f" eta {(now - self._t0) / p.done * (p.total - p.done):.0f}s"
        msg = f"{p.stage:>8} [{bar}] {p.done}/{p.total}{eta} {p.message}".rstrip()
        if self.tty:
            self.stream.write("\r" + msg.ljust(79) + ("\n" if final else ""))
            if final:
                self._stage = None
        else:
            self.stream.write(msg + "\n")
        self.stream.flush()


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
