"""The README's user-object table is rendered from results/user.json, verdicts from the code."""

from __future__ import annotations

import json

import pytest

from app.experiments import readme
from app.experiments.user_bench import TARGETS


def _data(board_mm: float, ratio: float) -> dict:
    return {
        "provenance": {"command": "eigenservo bench user", "date_utc": "2026-12-16T07:00:00",
                       "cpus": 2, "loadavg_1min_mean": 3.0, "loadavg_1min_max": 4.0,
                       "elapsed_s": 60.0, "trials": {"board": 100, "covariance": 1000}},
        # the file's own "met" says the opposite of the figures: the table must not use it
        "board": {"trials": 100, "translation_error_mm": {"mean": board_mm}, "out_of_range": 0,
                  "met": board_mm > TARGETS["board_mm"]},
        "covariance": {"pcb": {"dofs": {
            "x": {"measured_std": 0.01, "predicted_std": 0.01 / ratio, "ratio": ratio,
                  "met": True}}}},
    }  # fmt: skip


def _line(table: str, start: str) -> str:
    return next(ln for ln in table.splitlines() if ln.startswith(start))


def test_user_table_judges_the_figures_against_the_declared_targets(tmp_path):
    (tmp_path / "user.json").write_text(json.dumps(_data(0.5, 3.3)))
    table = readme.render_table("user", tmp_path)
    assert "**missed**" in _line(table, "| textured board")
    assert "3.30x" in _line(table, "| pcb: measured") and "**missed**" in _line(table, "| pcb:")
    assert "not measured" in _line(table, "| hole-slot, two")
    (tmp_path / "user.json").write_text(json.dumps(_data(0.02, 1.2)))
    table = readme.render_table("user", tmp_path)
    assert _line(table, "| textured board").endswith("| met |")
    assert _line(table, "| pcb | x").endswith("| met |")
    assert "reduced run" not in table  # 100 board and 1000 covariance trials: the full protocol


def test_user_table_names_a_reduced_run_and_its_command_when_missing(tmp_path):
    d = _data(0.02, 1.2)
    d["provenance"]["trials"]["covariance"] = 200
    (tmp_path / "user.json").write_text(json.dumps(d))
    assert "**reduced run**" in readme.render_table("user", tmp_path)
    with pytest.raises(readme.ResultsMissing, match="eigenservo bench user"):
        readme.render_table("user", tmp_path / "nowhere")
