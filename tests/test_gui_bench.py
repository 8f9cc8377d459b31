"""The viewer's loop-rate benchmark runs and prints its table (slow: it learns a model)."""

from __future__ import annotations

import re

import pytest


@pytest.mark.slow
def test_bench_prints_each_condition_and_the_viewer_cost(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from app.gui.bench import main

    rc = main(
        ["--grid", "3", "--window", "32", "--dims", "3", "--duration", "1", "--reps", "1",
         "--only", "engine,gui,gui + ws client"]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert rc == 0
    for cond in ("engine", "gui", "gui + ws client"):
        assert re.search(rf"^\| {re.escape(cond)} +\| +\d+\.\d \|", out, re.M), out
    assert re.search(r"gui \+ ws client: [+-]\d+\.\d ms of CPU per second", out), out


def test_bench_refuses_unknown_conditions(capsys: pytest.CaptureFixture[str]) -> None:
    from app.gui.bench import main

    assert main(["--only", "gui,warp drive"]) == 2
    assert "unknown condition" in capsys.readouterr().err
