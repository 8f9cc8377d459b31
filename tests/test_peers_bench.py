"""The ``bench peers`` command on a tiny configuration writes the documented JSON."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from app.peers import bench

STATS = {"mean", "p95", "max"}


def _args(**kw):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    argv = []
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return parser.parse_args(argv)


def test_tiny_bench_writes_the_documented_layout(tmp_path, capsys):
    out = tmp_path / "peers.json"
    args = _args(
        scenes="pcb,mesh",
        trials=4,
        grid=3,
        window_px=32,
        scaling_points="100,400",
        out_of_range_fraction=0.25,
        workers=1,
        json=out,
    )
    assert bench.run(args) == 0
    data = json.loads(out.read_text())
    assert set(data) == {"scenes", "scaling", "config", "provenance"}
    assert data["config"]["trials"] == 4 and data["provenance"]["trials"] == 4
    assert data["provenance"]["command"].startswith("eigenservo bench peers")
    assert set(data["scenes"]) == {"pcb", "mesh"}
    for scene, methods in data["scenes"].items():
        assert tuple(methods) == bench.METHODS, scene
        for name, s in methods.items():
            assert set(s["translation_error_mm"]) >= STATS
            assert set(s["rotation_error_deg"]) >= STATS
            assert set(s["estimate_ms"]) == {"median", "p95"}
            assert 0.0 <= s["converged_fraction"] <= 1.0
            assert s["trials"] == 4 and s["out_of_range_trials"] == 1
            assert s["estimate_ms"]["median"] > 0, (scene, name)
            t = s["translation_error_mm"]["mean"]
            assert t is None or (math.isfinite(t) and t >= 0)
        assert "iterations" in methods["photometric"]
    # pcb has no theta: no rotation errors; the mesh scene learns theta
    assert data["scenes"]["pcb"]["eigenspace"]["rotation_error_deg"]["mean"] is None
    assert data["scenes"]["mesh"]["eigenspace"]["rotation_error_deg"]["mean"] is not None
    rows = data["scaling"]
    assert {r["method"] for r in rows} == set(bench.SCALING_METHODS)
    assert sorted({r["points"] for r in rows}) == [100, 400]
    assert all(r["locate_ms"] > 0 for r in rows)
    printed = capsys.readouterr().out
    assert "GIVEN the true pixel scale" in printed and "scene mesh" in printed


def test_bad_scene_is_exit_status_2(capsys):
    assert bench.run(_args(scenes="moon")) == 2
    assert "scenes must be among" in capsys.readouterr().err


@pytest.mark.parametrize("fraction", [0.0, 0.5])
def test_sample_trials_marks_out_of_range(fraction):
    import numpy as np

    trials = bench.sample_trials((0.01, 0.2), 40, fraction, np.random.default_rng(0))
    outside = [q for q, inside in trials if not inside]
    assert len(outside) == round(40 * fraction)
    for q, inside in trials:
        beyond = np.any(np.abs(q) > np.array([0.01, 0.2]))
        assert beyond == (not inside)
