"""bench paper: JSON layout and table (tiny stand-ins in the fast suite, the real --quick run is slow)."""

import dataclasses
import json
import math

import pytest

from app.experiments import bench
from app.experiments.config import LearnConfig

NAMES = [
    "pcb-16",
    "pcb-21",
    "hole-slot-5d",
    "hole-slot-10d",
    "hole-slot-5d-w128",
    "hole-slot-10d-w128",
]
POSITION_KEYS = {"trials", "translation_error_mm", "out_of_range", "locate_ms", "errors"}


def _check_layout(data, trials):
    assert [e["name"] for e in data["experiments"]] == NAMES
    for e in data["experiments"]:
        assert set(e["paper"]) == {"mean_mm", "std_mm", "mean_deg", "std_deg"}
        for mode in ("single_shot", "closed_loop"):
            assert POSITION_KEYS <= set(e[mode])
            assert e[mode]["trials"] == trials
            assert set(e[mode]["translation_error_mm"]) == {"mean", "std", "median", "p95", "max"}
        assert ("rotation_error_deg" in e["single_shot"]) == e["name"].startswith("hole-slot")
        assert e["learn_s"] > 0 and e["locate_ms"] > 0
    t = data["tracking"]
    for key in (
        "rms_distance_error_mm",
        "max_distance_error_mm",
        "lost_frames",
        "cycle_ms",
        "series",
    ):
        assert key in t


def test_bench_layout_with_tiny_stand_ins(tmp_path, monkeypatch, capsys):
    tiny_xy = LearnConfig(scene="pcb", dofs=("x", "y"), half_range=(0.001, 0.001), grid=(4, 4),
                          window_px=32, dims=4, workers=1)  # fmt: skip
    tiny_xyt = LearnConfig(scene="hole-slot", dofs=("x", "y", "theta"),
                           half_range=(0.001, 0.001, math.radians(1)), grid=(3, 3, 3),
                           window_px=32, dims=4, workers=1)  # fmt: skip
    exps = tuple(
        dataclasses.replace(e, learn=tiny_xy if e.learn.scene == "pcb" else tiny_xyt)
        for e in bench.PAPER_EXPERIMENTS
    )
    monkeypatch.setattr(bench, "PAPER_EXPERIMENTS", exps)
    monkeypatch.setattr(
        bench, "TRACK_LEARN", dataclasses.replace(tiny_xyt, scene="socket", grid=(3, 3, 3))
    )
    opts = bench.BenchOptions(trials=2, workers=1, track_duration_s=0.3, track_speed_m_s=0.002)
    data = bench.bench_paper(options=opts, run_dir=tmp_path / "run")
    _check_layout(data, 2)
    # the hole-slot pair shares one acquisition
    hs10 = data["experiments"][3]
    assert hs10["images_shared_with"] == "hole-slot-5d"
    assert data["experiments"][5]["images_shared_with"] == "hole-slot-5d-w128"
    on_disk = json.loads((tmp_path / "run" / "results.json").read_text())
    assert on_disk["experiments"][0]["name"] == "pcb-16"
    for name in NAMES:
        assert (tmp_path / "run" / f"{name}-single_shot.png").is_file()
    assert (tmp_path / "run" / "tracking.png").is_file()
    table = bench.format_table(data)
    for name in NAMES:
        assert name in table
    assert "0.676" in table and "tracking" in table


def test_paper_setups_match_the_paper():
    by = {e.name: e for e in bench.PAPER_EXPERIMENTS}
    assert by["pcb-16"].learn.grid == (16, 16) and by["pcb-21"].learn.grid == (21, 21)
    assert by["pcb-21"].learn.dims == 15 and by["pcb-21"].learn.half_range == (0.01, 0.01)
    assert by["hole-slot-5d"].learn.grid == (11, 11, 11) and by["hole-slot-5d"].learn.dims == 5
    assert by["hole-slot-10d"].learn.dims == 10
    assert by["hole-slot-10d"].learn.half_range[2] == pytest.approx(math.radians(10))
    for name in ("hole-slot-5d", "hole-slot-10d", "hole-slot-5d-w128", "hole-slot-10d-w128"):
        assert by[name].learn.grid == (11, 11, 11) and by[name].learn.dofs == ("x", "y", "theta")
    assert by["hole-slot-10d"].learn.window_px == 256
    assert by["hole-slot-10d-w128"].learn.window_px == 128
    assert bench.TRACK_LEARN.grid == (13, 13, 13) and bench.TRACK_LEARN.window_px == 96
