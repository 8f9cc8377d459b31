"""``bench basin`` on a tiny pcb model: starts, the rig's true depth, the JSON, the figure, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

import rig
from app import experiments as ex
from app.cli import main
from app.experiments.basin import BasinConfig, basin_starts
from app.experiments.config import LearnConfig

# +-1 mm over x, y in a 64 px window: learns in a few seconds.  A 48 px window was too
# small to converge reliably: over 20 starts at a quarter of the box the closed loop's
# success ranged 0.25-1.0 with the pcb's texture seed (seeds 0-4), 0.95-1.0 at 64 px
TINY = LearnConfig(scene="pcb", dofs=("x", "y"), half_range=(0.001, 0.001), grid=(7, 7),
                   window_px=64, dims=6, workers=1)  # fmt: skip


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("models") / "tiny.npz"
    ex.learn(TINY, out=path)
    return path


def test_starts_lie_on_the_scaled_box_in_the_same_directions():
    half = np.array([0.002, 0.001, 0.05])
    s = basin_starts(half, (0.5, 2.0), 20, seed=3)
    assert s.shape == (2, 20, 3)
    for i, off in enumerate((0.5, 2.0)):
        np.testing.assert_allclose(np.max(np.abs(s[i] / half), axis=1), off)
    np.testing.assert_allclose(s[1], 4.0 * s[0])


def test_window_depth_is_the_true_distance_along_the_optical_axis():
    with rig.World(rig.RigConfig(scene="pcb", window_px=48)) as world:
        world.move_to(np.zeros(4))
        d0 = world.window_depth()
        assert d0.shape == (48, 48)
        # the pcb's board top is the look point, 120 mm below the camera; parts stand above it
        assert abs(float(np.max(d0)) - 0.12) < 1e-5
        assert np.all(d0 > 0.11)
        world.move_to(np.array([0.0, 0.0, 0.001, 0.0]))
        np.testing.assert_allclose(world.window_depth() - d0, 0.001, atol=2e-5)
        (K,) = world.window_intrinsics()
        assert (K.fx, K.cx, K.cy, K.width) == (480.0, 24.0, 24.0, 48)


def test_bench_basin_writes_the_issue_json_and_the_figure(tiny_model, tmp_path):
    out = tmp_path / "basin.json"
    run_dir = tmp_path / "run"
    argv = ["bench", "basin", "--model", str(tiny_model), "--trials", "3",
            "--offsets", "0.25,2", "--json", str(out), "--run-dir", str(run_dir), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["offsets"] == [0.25, 2.0]
    names = {"eigenspace", "photometric", "visp"}
    assert set(data["methods"]) | set(data["skipped"]) == names
    assert set(data["methods"]) >= {"eigenspace", "photometric"}
    for r in data["methods"].values():
        assert set(r) == {"success", "final_error_mm", "final_error_deg", "moves", "ms_per_move"}
        assert all(
            len(r[k]) == 2 for k in ("success", "final_error_mm", "final_error_deg", "moves")
        )
        assert all(0 <= v <= 1 for v in r["success"])
        assert all(v is None or 1 <= v <= 10 for v in r["moves"])
    eig, pho = data["methods"]["eigenspace"], data["methods"]["photometric"]
    # a quarter of the box: both converge
    assert eig["success"][0] == 1.0 and eig["final_error_mm"][0] < 0.05
    assert pho["success"][0] >= 2 / 3 and pho["final_error_mm"][0] < 0.05
    assert eig["final_error_mm"][1] > 0.5  # twice the box: far from converged
    assert (run_dir / "basin.png").stat().st_size > 1000
    assert json.loads((run_dir / "results.json").read_text())["offsets"] == [0.25, 2.0]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--offsets", "a,b"], "--offsets"),
        (["--offsets", "0,1"], "offsets"),
        (["--methods", "eigenspace,sift"], "methods"),
        (["--trials", "0"], "trials"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tiny_model, capsys, extra, message):
    assert main(["bench", "basin", "--model", str(tiny_model), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_config_refuses_nonsense():
    with pytest.raises(ValueError, match="max_moves"):
        BasinConfig(max_moves=0)
    with pytest.raises(ValueError, match="distinct"):
        BasinConfig(methods=("eigenspace", "eigenspace"))


def test_reach_and_ratio_read_the_success_curves():
    from app.experiments.basin import reach, reach_ratio

    offs = [0.25, 0.5, 1.0, 2.0]
    assert reach(offs, [1.0, 0.96, 0.5, 1.0]) == 0.5  # the first shortfall ends the reach
    assert reach(offs, [0.9, 1.0, 1.0, 1.0]) is None
    data = {
        "offsets": offs,
        "methods": {
            "eigenspace": {"success": [1.0, 1.0, 0.97, 0.2]},
            "photometric": {"success": [1.0, 0.5, 0.0, 0.0]},
            "visp": {"success": [0.5, 0.0, 0.0, 0.0]},
        },
    }
    assert reach_ratio(data, "photometric") == (4.0, False)
    assert reach_ratio(data, "visp") == (4.0, True)  # visp's reach is below 0.25x: a bound


def test_readme_table_is_rendered_from_the_results_file(tiny_model, tmp_path):
    from app.experiments.readme import render_table

    out = tmp_path / "results" / "basin-tiny.json"
    out.parent.mkdir()
    argv = ["bench", "basin", "--model", str(tiny_model), "--trials", "2", "--offsets", "0.25",
            "--methods", "eigenspace,photometric", "--json", str(out),
            "--run-dir", str(tmp_path / "run"), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["provenance"]["trials"] == 2
    table = render_table("basin", out.parent)
    assert "basin-tiny.json" in table and "| photometric |" in table
    assert "Model: 7x7 grid over x +-1 mm, y +-1 mm, 64 px, 6-D" in table
    s = data["methods"]["eigenspace"]["success"][0]
    assert f"| eigenspace | {100 * s:.0f}% |" in table
