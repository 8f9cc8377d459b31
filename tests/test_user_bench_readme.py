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


def test_a_merged_file_keeps_the_other_cases_and_captions_each_run(tmp_path):
    from app.experiments.user_bench import merge_results

    old = _data(0.02, 1.2)
    new = {
        "provenance": {
            "command": "eigenservo bench user --only two-windows --merge",
            "date_utc": "2026-12-16T10:00:00",
            "cpus": 2,
            "loadavg_1min_mean": 9.0,
            "loadavg_1min_max": 9.5,
            "elapsed_s": 120.0,
            "trials": {"two-windows": 300},
            "cases": ["two-windows"],
        },
        "two-windows": {
            "trials": 300,
            "translation_error_mm": {"mean": 0.07},
            "rotation_error_deg": {"mean": 0.04},
            "window_centers_px": [[1, 2]],
        },
    }
    merged = merge_results(old, new, ("two-windows",))
    assert merged["board"] == old["board"] and merged["covariance"] == old["covariance"]
    assert [r["cases"] for r in merged["merged_runs"]] == [["board", "covariance"]]
    again = merge_results(
        merged,
        {**new, "provenance": {**new["provenance"], "cases": ["board"], "trials": {"board": 100}}},
        ("board",),
    )
    assert [r["cases"] for r in again["merged_runs"]] == [["covariance"], ["two-windows"]]
    (tmp_path / "user.json").write_text(json.dumps(merged))
    table = readme.render_table("user", tmp_path)
    assert "--only two-windows --merge" in table and "`eigenservo bench user`" in table
    assert "**reduced run**: trials two-windows 300" in table  # 1000 is the protocol
    assert "**missed**" in _line(table, "| hole-slot, two")  # 0.07 mm > 0.05 mm
