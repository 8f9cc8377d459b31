"""``bench eigenspace --case scattered``: both locate arithmetics timed, and the README rows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.experiments import readme
from eigenspace.bench_6dof import BOX_6DOF, SCATTERED_TARGETS, bench_scattered


@pytest.fixture(scope="module")
def small_run():
    """The 6-DOF synthetic-plane case at a size a test affords (128 poses, 64 px)."""
    return bench_scattered(samples=128, window=64, trials=6, seed=4)


def test_both_arithmetics_are_timed_on_the_same_images(small_run):
    half = np.asarray(BOX_6DOF)
    for search in ("index", "inverse"):
        r = small_run[search]
        for key in ("locate_ms", "locate_cpu_ms", "locate_float32_ms", "locate_float32_cpu_ms"):
            assert np.isfinite(r[key]) and r[key] > 0, (search, key)
        diff = np.asarray(r["float32_max_q_difference"])
        assert diff.shape == (6,)
        # the float32 path projects this 2 px-blurred model at half resolution, whose f is
        # the full one's to ~1e-3 relative (more at 64 px than at 256: the window's edges
        # weigh more); q moves along the shallow valley by far less than its own error:
        # measured 0.1 % of it from the index start, 2.2 % from the inverse start (which
        # on the full bench can end in another minimum)
        assert np.all(diff <= 0.05 * np.asarray(r["mean_abs_error"]) + 1e-9), diff
        if search == "index":
            assert np.all(diff <= 1e-3 * half), diff


def test_the_readme_judges_each_arithmetic_on_its_own_figure(small_run, tmp_path):
    limit = dict((k, v) for k, v, _ in SCATTERED_TARGETS)["locate_ms"]
    run = dict(small_run)
    # one arithmetic on each side of the target, whatever this machine measured
    run["index"] = {**run["index"], "locate_float32_ms": 0.5 * limit, "locate_ms": 1.5 * limit}
    data = {"scattered": run,
            "provenance": {"command": "bench", "date_utc": "2026-12-24", "cpus": 2,
                           "loadavg_1min_mean": 1.0, "loadavg_1min_max": 1.0}}  # fmt: skip
    (tmp_path / "scattered.json").write_text(json.dumps(data))
    table = readme.render_scattered(tmp_path)
    rows = {line.split(" | ")[0].strip("| "): line for line in table.splitlines()}
    assert "met" in rows["locate, index start, float32"]
    assert "missed" in rows["locate, index start, float64"]
    assert "largest float32 - float64 difference in q, index start" in rows
    # a results file from before the float32 figure still renders its float64 row
    run["inverse"] = {k: v for k, v in run["inverse"].items() if k != "locate_float32_ms"}
    (tmp_path / "scattered.json").write_text(json.dumps(data))
    table = readme.render_scattered(tmp_path)
    assert "locate, inverse start, float64" in table
    assert "locate, inverse start, float32" not in table
