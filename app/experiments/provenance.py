"""Where a benchmark's figures came from: the command, the date, the machine's load.

Every ``eigenservo bench ... --json`` file carries a ``"provenance"`` block so
that a figure in the README can be traced to the run that measured it, and a
timing figure can be read against the load the machine was under (other jobs
inflate wall-clock times; they do not change accuracy).
"""

from __future__ import annotations

import datetime as _dt
import os
import shlex
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["RunRecord", "command_line", "record"]

_APP = Path(__file__).resolve().parents[1]
_ENTRY_POINTS = (_APP / "cli.py", _APP / "__main__.py")  # python -m app.cli / python -m app


def command_line(subcommand: str, module: str | None = None, argv: list[str] | None = None) -> str:
    """The ``eigenservo ...`` command equivalent to this process's arguments.

    Parameters
    ----------
    subcommand : str
        The subcommand, e.g. ``"bench peers"``.
    module : str, optional
        The ``__file__`` of the module that also runs as ``python -m`` (its
        arguments are then the subcommand's).
    argv : list of str, optional
        Default ``sys.argv``.

    Returns
    -------
    str
        ``eigenservo ...``; when the bench was called from other code (a test,
        a script), ``eigenservo SUBCOMMAND (called in-process by ...)``.
    """
    argv = list(sys.argv if argv is None else argv)
    rest = shlex.join(argv[1:])
    first = Path(argv[0]) if argv else Path()
    if first.name == "eigenservo" or (argv and first.resolve() in _ENTRY_POINTS):
        return f"eigenservo {rest}".strip()
    if module is not None and argv and first.resolve() == Path(module).resolve():
        return f"eigenservo {subcommand} {rest}".strip()
    return f"eigenservo {subcommand} (called in-process by {shlex.join(argv)})"


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
            capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


class RunRecord:
    """Samples the 1-minute load average while a benchmark runs.

    Parameters
    ----------
    command : str
        The command line that reproduces the run (see :func:`command_line`).
    sample_s : float
        Seconds between load samples (a daemon thread; stopped by :meth:`finish`).
    """

    def __init__(self, command: str, sample_s: float = 15.0) -> None:
        self.command = command
        self._t0 = time.perf_counter()
        self._date = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        # the revision that started the run: a checkout that moves on during a long run
        # (another commit landing) must not be credited with figures it did not measure
        self._commit = _git_commit()
        self._start = os.getloadavg()
        self._samples: list[float] = [self._start[0]]
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._sample, args=(sample_s,), daemon=True, name="loadavg"
        )
        self._thread.start()

    def _sample(self, every_s: float) -> None:
        while not self._stop.wait(every_s):
            self._samples.append(os.getloadavg()[0])

    def finish(self, **extra: Any) -> dict[str, Any]:
        """Stop sampling and return the ``provenance`` block.

        Parameters
        ----------
        **extra
            Added as is (e.g. ``trials=1000``, ``reduced=True``).

        Returns
        -------
        dict
            ``command``, ``date_utc`` (start), ``elapsed_s``, ``cpus``,
            ``git_commit`` (at the start), ``loadavg_start`` (1/5/15 min), ``loadavg_end``,
            ``loadavg_1min_mean`` / ``_max`` over the run, then ``extra``.
        """
        self._stop.set()
        self._thread.join(timeout=1.0)
        end = os.getloadavg()
        samples = [*self._samples, end[0]]
        return {
            "command": self.command,
            "date_utc": self._date,
            "elapsed_s": round(time.perf_counter() - self._t0, 1),
            "cpus": os.cpu_count(),
            "git_commit": self._commit,
            "loadavg_start": [round(v, 2) for v in self._start],
            "loadavg_end": [round(v, 2) for v in end],
            "loadavg_1min_mean": round(sum(samples) / len(samples), 2),
            "loadavg_1min_max": round(max(samples), 2),
            **extra,
        }


def _eigenservo_command(cmd: list[str]) -> str:
    """``python -m app.cli bench rig ...`` -> ``eigenservo bench rig ...``."""
    if cmd[1:3] == ["-m", "app.cli"] or cmd[1:3] == ["-m", "app"]:
        cmd = ["eigenservo", *cmd[3:]]
    return shlex.join(cmd)


def record(cmd: list[str], out: Path, **extra: Any) -> int:
    """Run ``cmd``, then add a ``provenance`` block to the JSON file it wrote at ``out``.

    For benchmarks that write their JSON without one; besides the load
    average it records ``peak_rss_mb``, the peak resident memory of the
    largest process ``cmd`` started (``getrusage(RUSAGE_CHILDREN)``).

    Returns
    -------
    int
        ``cmd``'s exit status (the file is left alone when it is not 0).
    """
    import json
    import resource

    from .runs import write_json_atomic

    rec = RunRecord(_eigenservo_command(cmd))
    status = subprocess.run(cmd, check=False).returncode
    if status != 0:
        rec.finish()
        return status
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # kB on Linux
    data = json.loads(out.read_text(encoding="utf-8"))
    data["provenance"] = rec.finish(peak_rss_mb=round(peak_kb / 1024.0, 1), **extra)
    write_json_atomic(out, data)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m app.experiments.provenance --json OUT -- CMD ...``."""
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m app.experiments.provenance",
        description="run a benchmark command and add a provenance block to the JSON it writes",
    )
    ap.add_argument("--json", type=Path, required=True, help="the JSON file CMD writes")
    ap.add_argument("--trials", type=int, default=None, help="recorded as the trial count")
    ap.add_argument("cmd", nargs=argparse.REMAINDER, help="-- then the command")
    args = ap.parse_args(argv)
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        print("provenance: no command given (use -- CMD ...)", file=sys.stderr)
        return 2
    extra = {} if args.trials is None else {"trials": args.trials}
    return record(cmd, args.json, **extra)


if __name__ == "__main__":
    raise SystemExit(main())
