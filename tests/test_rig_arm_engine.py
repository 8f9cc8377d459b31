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
    # each trial's start and final error, signed, per learned DOF (rx is not in start_deg)
    rows = res["errors"]
    assert all(list(r["start"]) == ["x", "rx"] and list(r["error"]) == ["x", "rx"] for r in rows)
    assert max(abs(r["start"]["rx"]) for r in rows) > 0.05  # drawn from +-0.5 deg
    acted = [r for r in rows if r["iterations"] > 0]
    assert max(abs(r["error"]["rx"]) for r in acted) == pytest.approx(
        res["axis_error"]["rx"]["max"], rel=1e-12
    )
    assert all(abs(r["error"]["x"]) <= r["translation_mm"] + 1e-12 for r in rows)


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
    """The issue's 6-DOF box as a tensor grid (3^6 = 729 renders; a small window: the
    grid's path, not its accuracy, is under test)."""
    out = tmp_path / "arm6.npz"
    code = main(
        ["learn", "--robot", "arm6", "--scene", "pcb", "--dofs", "x,y,z,rx,ry,rz",
         "--range", "5mm,5mm,5mm,3deg,3deg,5deg", "--grid", "3,3,3,3,3,3", "--window", "64",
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


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"sampling": "grid", "samples": 64}, "only with sampling = sobol"),
        ({"sampling": "sobol"}, "needs the number of poses"),
        ({"sampling": "sobol", "samples": 3}, "4..70000 poses for 2 DOF"),
        ({"sampling": "sobol", "samples": 16, "dims": 16}, "fewer than the 16 learning images"),
        ({"sampling": "sobol", "samples": 64, "cluster": "local:1"}, "cluster takes a grid"),
        ({"sampling": "halton", "samples": 64}, "grid or sobol"),
    ],
)
def test_scattered_sampling_config_is_checked(kw, match):
    base = {"dofs": ("x", "y"), "half_range": (0.002, 0.002), "grid": (5, 5), "dims": 4}
    with pytest.raises(ConfigError, match=match):
        LearnConfig(**{**base, **kw})


def test_sobol_learning_points_are_seeded_and_start_at_the_desired_pose():
    c = LearnConfig(
        robot="arm6", dofs=("x", "rz"), half_range=(0.002, 0.03), sampling="sobol", samples=32,
        dims=4, seed=3,
    )  # fmt: skip
    q = L.learning_points(c)
    assert q.shape == (32, 2) and c.n_images == 32 and c.describe_sampling() == "32 sobol poses"
    assert np.all(q[0] == 0.0) and np.all(np.abs(q) <= np.array(c.half_range))
    assert np.array_equal(q, L.learning_points(c))  # the learning seed fixes them
    assert not np.array_equal(q, L.learning_points(LearnConfig(**{**c.__dict__, "seed": 4})))


def test_learn_sobol_through_the_cli_then_position_reports_axis_errors(tmp_path, capsys):
    """learn --samples N --sampling sobol (any robot, any m), then position: per-axis JSON."""
    import json

    model = tmp_path / "s.npz"
    code = main(
        ["learn", "--robot", "scara", "--scene", "pcb", "--dofs", "x,y",
         "--range", "2mm,2mm", "--samples", "128", "--sampling", "sobol", "--window", "64",
         "--dims", "8", "--workers", "1", "--threshold-images", "10", "--out", str(model),
         "--quiet", "--run-dir", str(tmp_path / "learn")]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert "128 sobol poses over x,y" in capsys.readouterr().out
    loaded = L.load_model(model)
    assert loaded.model.layout == "scattered" and loaded.config.samples == 128
    assert np.allclose(loaded.model.poses, L.learning_points(loaded.config))
    out = tmp_path / "pos.json"
    code = main(
        ["position", "--model", str(model), "--trials", "8", "--workers", "1", "--json",
         str(out), "--quiet", "--run-dir", str(tmp_path / "pos")]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    ax = res["axis_error"]
    assert list(ax) == ["x", "y"]
    printed = capsys.readouterr().out
    assert (
        f"per DOF, mean |error|: x {ax['x']['mean']:.4f} mm, y {ax['y']['mean']:.4f} mm" in printed
    )
    assert all(set(v) == {"mean", "std", "median", "p95", "max"} for v in ax.values())
    # |x|, |y| never exceed the translation norm, and together they make it up
    t = res["translation_error_mm"]
    assert max(ax["x"]["max"], ax["y"]["max"]) <= t["max"] + 1e-12
    assert t["mean"] <= ax["x"]["mean"] + ax["y"]["mean"] + 1e-12
    # one move from starts within +-2 mm: a small fraction of the box
    assert res["acted"] >= 6 and t["mean"] < 0.3


def test_sobol_from_a_toml_script_key():
    from app.experiments.options import parse_learn

    c = parse_learn(
        {"robot": "arm6", "dofs": "x,y,z,rx,ry,rz", "sampling": "sobol", "samples": 512,
         "range": "5mm,5mm,5mm,3deg,3deg,5deg", "window": 64},
        source="toml",
    )  # fmt: skip
    assert c.scattered and c.n_images == 512 and len(L.learning_points(c)) == 512


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--sampling", "sobol"], "needs the number of poses (--samples N)"),
        (["--samples", "64"], "only with sampling = sobol"),
        (["--sampling", "sobol", "--samples", "3"], "poses for 2 DOF"),
        (["--sampling", "sobol", "--samples", "abc"], "samples"),
        (["--sampling", "sobol", "--samples", "16", "--dims", "20"], "fewer than the 16"),
        (["--sampling", "halton", "--samples", "64"], "sampling"),
        (["--sampling", "sobol", "--samples", "64", "--dofs", "x,rz"], "scara has no DOF 'rz'"),
    ],
)
def test_bad_scattered_learning_input_is_one_line_exit_2(args, match, capsys, tmp_path):
    base = ["learn", "--scene", "pcb", "--dofs", "x,y", "--range", "2mm,2mm", "--window", "32",
            "--run-dir", str(tmp_path / "run")]  # fmt: skip
    if "--dofs" in args:
        base = base[:3] + base[7:]
    err = _one_line_error(capsys, main(base + args))
    assert match in err
    assert not (tmp_path / "run").exists()  # refused before any file is written


@pytest.fixture(scope="module")
def arm6_model(tmp_path_factory):
    """A 6-DOF scattered model on the arm through the CLI: 512 Sobol poses, 256 px.

    The box: +-0.4 mm and +-0.4 deg about z, tilts of +-0.005 deg only.  A tilt
    of the camera moves the view nearly as a translation does (x with ry, y
    with rx; only the perspective tells them apart), and one model over a small
    box cannot tell those two diagonals apart (``bench dof`` learns a cascade of
    shaped boxes for them); so the tilts are kept to what they can move x and y.
    """
    out = tmp_path_factory.mktemp("arm6") / "m.npz"
    code = main(
        ["learn", "--robot", "arm6", "--scene", "pcb", "--dofs", "x,y,z,rx,ry,rz",
         "--range", "0.4mm,0.4mm,0.4mm,0.005deg,0.005deg,0.4deg", "--samples", "512",
         "--sampling", "sobol", "--window", "256", "--dims", "30", "--prefilter", "gaussian:2",
         "--workers", "2", "--threshold-images", "20", "--out", str(out), "--quiet",
         "--run-dir", str(out.parent / "run")]
    )  # fmt: skip
    assert code == 0
    return out


def _position_errors(model, tmp_path, *extra) -> tuple[dict, np.ndarray, np.ndarray]:
    """``position`` on the model: its JSON, the starts and the final errors (acted trials)."""
    import json

    out = tmp_path / "pos.json"
    code = main(
        ["position", "--model", str(model), "--trials", "16", "--workers", "2", "--json",
         str(out), "--quiet", "--run-dir", str(tmp_path / "run"), *extra]
    )  # fmt: skip
    assert code == 0
    res = json.loads(out.read_text())
    dofs = res["dofs"]
    rows = [r for r in res["errors"] if r["iterations"] > 0]
    start = np.array([[r["start"][d] for d in dofs] for r in rows])
    end = np.array([[r["error"][d] for d in dofs] for r in rows])
    return res, start, end


@pytest.mark.slow
def test_arm6_single_shot_and_closed_loop_converge_in_six_dof(arm6_model, tmp_path):
    """Single shot, then the closed loop, on the arm in x, y, z, rx, ry, rz (the real renderer)."""
    _, start, shot = _position_errors(arm6_model, tmp_path / "shot")
    res, start_loop, loop = _position_errors(
        arm6_model, tmp_path / "loop", "--closed-loop", "--max-iterations", "5",
        "--tolerance", "0.001mm", "--tolerance-angle", "0.0005deg",
    )  # fmt: skip
    assert len(start) >= 12 and np.array_equal(start, start_loop)  # the same seeded starts
    assert np.abs(start[:, [0, 1, 2]]).max() > 0.3 and np.abs(start[:, 5]).max() > 0.3
    rms = lambda e: np.sqrt((e**2).mean(axis=0))  # noqa: E731
    # one move: z and rz from +-0.4 to a tenth of that; x, y to the tilts' share
    assert np.all(rms(shot)[[0, 1, 2]] < 0.05) and rms(shot)[5] < 0.03
    # repeated moves: every trial ends within 0.02 mm in z and 0.01 deg about it, and
    # the rms of both at least 3x below one move's; x and y within 0.04 mm, where the
    # tilts' diagonals leave them, and the tilts within 4x their box
    assert res["iterations"]["max"] <= 5 and res["iterations"]["mean"] > 2
    assert np.abs(loop[:, 2]).max() < 0.02 and np.abs(loop[:, 5]).max() < 0.01
    assert rms(loop)[2] < rms(shot)[2] / 3 and rms(loop)[5] < rms(shot)[5] / 3
    assert np.abs(loop[:, [0, 1]]).max() < 0.04 and np.abs(loop[:, [3, 4]]).max() < 0.02
