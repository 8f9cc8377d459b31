"""The command line's progress bar (tqdm) over the engine's Progress events."""

from __future__ import annotations

import io

from app.experiments.commands._common import TerminalProgress
from app.experiments.events import Progress


def test_one_bar_per_stage_ending_at_its_total():
    out = io.StringIO()
    bar = TerminalProgress(True, out)
    bar(Progress("acquire", 0, 10, ""))
    assert (
        out.getvalue() == ""
    )  # nothing before the first unit of work (an early error stays one line)
    for i in range(1, 11):
        bar(Progress("acquire", i, 10, "img"))
    bar(Progress("fit", 1, 1, ""))
    bar(Progress("fit", 1, 1, ""))  # a repeated final event draws no second bar
    lines = [ln.split("\r")[-1] for ln in out.getvalue().split("\n") if ln]
    assert len(lines) == 2
    assert (
        lines[0].lstrip().startswith("acquire: 100%") and "10/10" in lines[0] and "img" in lines[0]
    )
    assert lines[1].lstrip().startswith("fit: 100%") and "1/1" in lines[1]


def test_quiet_draws_nothing():
    out = io.StringIO()
    bar = TerminalProgress(False, out)
    for i in range(1, 4):
        bar(Progress("trials", i, 3, ""))
    assert out.getvalue() == ""
