"""The engine and the command line on the six-axis arm (``--robot arm6``) and the SCARA's z."""

from __future__ import annotations

import numpy as np
import pytest

import rig
from app.cli import main
from app.experiments import learning as L
from app.experiments.config import LearnConfig
from app.experiments.errors import ConfigError


def _one_line_error(capsys, code: int) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    return err


def test_learn_config_robot_and_rotation_dofs():
    c = LearnConfig(robot="arm6", dofs=("x", "rx"), half_range=(0.002, 0.03), grid=(3, 3), dims=2)
    assert c.robot == "arm6"
    assert L.rig_config(c).robot == "arm6"
    with pytest.raises(ConfigError, match="the scara has no DOF 'rx'"):
        LearnConfig(dofs=("x", "rx"), half_range=(0.002, 0.03), grid=(3, 3), dims=2)
    with pytest.raises(ConfigError, match="robot"):
        LearnConfig(robot="puma")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="order"):
        LearnConfig(robot="arm6", dofs=("rx", "x"), half_range=(0.03, 0.002), grid=(3, 3))


def test_to_full_q_width_follows_the_dofs():
    q = np.array([[0.001, 0.02]])
    assert L.to_full_q(q, ("x", "theta")).tolist() == [[0.001, 0.0, 0.0, 0.02]]
    full = L.to_full_q(q, ("x", "ry"))
    assert (
        full.shape == (1, 7) and full[0, 0] == 0.001 and full[0, rig.DOF_NAMES.index("ry")] == 0.02
    )


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["learn", "--robot", "scara", "--dofs", "x,rx"], "scara has no DOF 'rx'"),
        (["learn", "--robot", "puma"], "robot"),
        (["learn", "--robot", "arm6", "--dofs", "x,rx", "--range", "5mm,120deg"], "90 deg"),
    ],
)
def test_bad_robot_input_is_one_line_exit_2(args, match, capsys):
    err = _one_line_error(capsys, main(args))
    assert match in err


@pytest.fixture(scope="module")
def arm_model(tmp_path_factory):
    """A small x, rx model on the arm, learned through the CLI (the arm renders rx)."""
    out = tmp_path_factory.mktemp("arm") / "m.npz"
    code = main(
        ["learn", "--robot", "arm6", "--scene", "pcb", "--dofs", "x,rx", "--range", "2mm,0.5deg",
         "--grid", "5,5", "--window", "64", "--dims", "4", "--workers", "1",
         "--threshold-images", "10", "--out", str(out), "--quiet",
         "--run-dir", str(out.parent / "run")]
    )  # fmt: skip
    assert code == 0
    return out


def test_learn_on_the_arm_with_a_rotation_dof(arm_model):
    loaded = L.load_model(arm_model)
    assert loaded.config.robot == "arm6" and loaded.config.dofs == ("x", "rx")


def test_position_on_the_arm_reports_the_rotation_error(arm_model, tmp_path, capsys):
    import json

    out = tmp_path / "pos.json"
    code = main(
        [
            "position",
            "--model",
            str(arm_model),
            "--trials",
            "4",
            "--json",
            str(out),
            "--quiet",
            "--run-dir",
            str(tmp_path / "run"),
        ]
    )
    assert code == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    assert res["dofs"] == ["x", "rx"]
    # single shot from starts within +-2 mm, +-0.5 deg: the error is a fraction of the box
    assert res["acted"] == 4
    assert res["translation_error_mm"]["mean"] < 0.5
    assert 0 < res["rotation_error_deg"]["max"] < 0.2


def test_learn_scara_x_y_z_theta(tmp_path):
    """The SCARA learns its quill: a 4-DOF grid acquires and fits."""
    cfg = L.learn_config_for_scene(
        "pcb", dofs=("x", "y", "z", "theta"), half_range=(0.002, 0.002, 0.002, 0.02),
        grid=(3, 3, 3, 3), window_px=32, dims=4, workers=1, threshold_images=0,
    )  # fmt: skip
    res = L.learn(cfg, keep_images=True)
    imgs = res.images
    assert imgs is not None and imgs.shape == (81, 32, 32)
    # the z axis is the grid's third: images 1 z-step apart differ
    grid = imgs.reshape(3, 3, 3, 3, 32, 32).astype(float)
    assert np.abs(grid[1, 1, 0, 1] - grid[1, 1, 2, 1]).mean() > 1.0


@pytest.mark.slow
def test_issue_command_arm6_six_dof_grid_acquires_and_fits(tmp_path, capsys):
    out = tmp_path / "arm6.npz"
    code = main(
        ["learn", "--robot", "arm6", "--scene", "pcb", "--dofs", "x,y,z,rx,ry,rz",
         "--range", "5mm,5mm,5mm,3deg,3deg,5deg", "--grid", "3,3,3,3,3,3", "--window", "128",
         "--out", str(out), "--run-dir", str(tmp_path / "run")]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    loaded = L.load_model(out)
    assert loaded.config.dofs == ("x", "y", "z", "rx", "ry", "rz")


def test_snapshot_on_the_arm_with_named_dofs(tmp_path, capsys):
    out = tmp_path / "snap.png"
    args = ["snapshot", "--robot", "arm6", "--scene", "pcb", "--dofs", "x,z,rx",
            "--q", "1mm,-2mm,1deg", "--window", "48", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert out.is_file() and "wrote" in capsys.readouterr().out
    bad = ["snapshot", "--dofs", "x,rx", "--q", "1mm,1deg", "--out", str(tmp_path / "b.png")]
    err = _one_line_error(capsys, main(bad))
    assert "scara has no DOF 'rx'" in err
