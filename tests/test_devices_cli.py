"""``learn`` / ``position`` / ``locate`` on a robot and camera over TCP (the fake robot server
with the simulator's window as its camera: every move answered by the image seen there)."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import eigenspace
from app.cli import main
from app.devices.fake_robot import FakeRobotServer, RigView
from app.experiments.learning import learn_config_for_scene, rig_config
from app.experiments.recorded import read_set

# 1.5 mm learning steps (6 px): over 10 held-out poses and the pcb seeds 0-2 the locate
# error was at most 0.46 mm (median 0.05-0.11); at 3 mm (5 x 5) the median was 0.35-0.62
# mm and the largest 0.73-1.38, as large as the checks below allow
GRID = ["--dofs", "x,y", "--range", "6mm,6mm", "--grid", "9,9", "--window", "64", "--dims", "8",
        "--threshold-images", "10"]  # fmt: skip
LIMITS = {"x_mm": 20.0, "y_mm": 20.0}


@pytest.fixture(scope="module")
def view() -> Iterator[RigView]:
    config = learn_config_for_scene("pcb", window_px=64)
    with RigView(rig_config(config)) as v:
        yield v


@pytest.fixture(scope="module")
def learned(tmp_path_factory: pytest.TempPathFactory, view: RigView) -> dict[str, Path]:
    """The same model learned in the simulator and over TCP."""
    root = tmp_path_factory.mktemp("devices_cli")
    sim, tcp = root / "sim.npz", root / "tcp.npz"
    assert main(["learn", *GRID, "--workers", "1", "--out", str(sim),
                 "--run-dir", str(root / "run_sim"), "--quiet"]) == 0  # fmt: skip
    with FakeRobotServer(LIMITS, camera=view) as server:
        a = server.address
        assert main(["learn", "--robot-at", a, "--camera", a, *GRID, "--out", str(tcp),
                     "--run-dir", str(root / "run_tcp"), "--quiet"]) == 0  # fmt: skip
        moves = [r for r in server.requests if r.get("op") == "move"]
    assert len(moves) == 81 + 10  # the grid, then the held-out displacements
    return {"root": root, "sim": sim, "tcp": tcp}


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_learning_over_tcp_equals_the_simulator(learned: dict[str, Path]) -> None:
    sim, tcp = eigenspace.load(learned["sim"]), eigenspace.load(learned["tcp"])
    np.testing.assert_allclose(tcp.eigenvalues, sim.eigenvalues, rtol=1e-9, atol=0)  # type: ignore[attr-defined]
    np.testing.assert_allclose(tcp.threshold, sim.threshold, rtol=1e-9)  # type: ignore[attr-defined]
    # every image the robot gave is in the run folder, a learning set that reads back
    images = read_set(learned["root"] / "run_tcp" / "images")
    assert images.images.shape == (81, 64, 64) and images.dofs == ("x", "y")
    assert np.abs(images.q).max() == pytest.approx(0.006)
    assert len(read_set(learned["root"] / "run_tcp" / "images" / "held_out").files) == 10


def test_positioning_over_tcp_equals_the_simulator(
    learned: dict[str, Path], view: RigView, tmp_path: Path
) -> None:
    trials = ["--trials", "4", "--seed", "3"]
    assert main(["position", "--model", str(learned["sim"]), *trials, "--workers", "1",
                 "--run-dir", str(tmp_path / "sim"), "--quiet"]) == 0  # fmt: skip
    with FakeRobotServer(LIMITS, camera=view) as server:
        a = server.address
        assert main(["position", "--model", str(learned["tcp"]), "--robot-at", a, "--camera", a,
                     *trials, "--run-dir", str(tmp_path / "tcp"), "--quiet"]) == 0  # fmt: skip
    sim = json.loads((tmp_path / "sim" / "results.json").read_text())
    tcp = json.loads((tmp_path / "tcp" / "results.json").read_text())
    assert tcp["trials"] == sim["trials"] == 4 and tcp["acted"] == sim["acted"] > 0
    a_mm = [e["translation_mm"] for e in sim["errors"]]
    b_mm = [e["translation_mm"] for e in tcp["errors"]]
    np.testing.assert_allclose(b_mm, a_mm, rtol=0, atol=1e-6)
    assert json.loads((tmp_path / "tcp" / "config.json").read_text())["robot_at"] == a


@pytest.mark.parametrize("command", ["position", "track", "insert"])
def test_a_model_learned_on_a_robot_is_not_simulated(
    learned: dict[str, Path], tmp_path: Path, command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # its LearnConfig holds the simulator's pcb defaults, not the robot's object
    run = tmp_path / "run"
    assert main([command, "--model", str(learned["tcp"]), "--run-dir", str(run)]) == 2
    err = _one_line(capsys)
    assert "learned on a real robot" in err and "--robot-at" in err, err
    assert not run.exists()


def test_a_server_that_disconnects_mid_learn_keeps_the_images(
    view: RigView, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    with FakeRobotServer(LIMITS, camera=view, disconnect_after=10) as server:
        a = server.address
        capsys.readouterr()
        assert main(["learn", "--robot-at", a, "--camera", a, *GRID, "--run-dir", str(run),
                     "--quiet"]) == 1  # fmt: skip
    err = _one_line(capsys)
    assert "closed the connection" in err and str(run / "images") in err
    results = json.loads((run / "results.json").read_text())
    taken = results["images_taken"]
    assert 5 <= taken < 81 and "closed the connection" in results["stop_reason"]
    rows = list(csv.reader(open(run / "images" / "poses.csv")))
    assert len(rows) == taken + 1
    assert len(read_set(run / "images").files) == taken
    assert not (run / "model.npz").exists()


def test_a_server_that_disconnects_mid_position_keeps_the_trials(
    learned: dict[str, Path], view: RigView, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    with FakeRobotServer(LIMITS, camera=view, disconnect_after=12) as server:
        a = server.address
        capsys.readouterr()
        code = main(["position", "--model", str(learned["tcp"]), "--robot-at", a, "--camera", a,
                     "--trials", "20", "--run-dir", str(run), "--quiet"])  # fmt: skip
    assert code == 1
    err = _one_line(capsys)
    assert "ended early" in err and "closed the connection" in err
    results = json.loads((run / "results.json").read_text())
    assert 1 <= results["trials"] < 20 and "closed the connection" in results["stop_reason"]
    assert len(results["errors"]) == results["trials"]


def test_locate_frames_of_the_robot_camera(
    learned: dict[str, Path], view: RigView, tmp_path: Path
) -> None:
    out = tmp_path / "locate.json"
    with FakeRobotServer(LIMITS, camera=view) as server:
        server.q = {"x_mm": 2.5, "y_mm": -1.5}
        assert main(["locate", "--model", str(learned["tcp"]), "--camera", server.address,
                     "--frames", "2", "--json", str(out)]) == 0  # fmt: skip
    rows = json.loads(out.read_text())["results"]
    assert [r["frame"] for r in rows] == [0, 1]
    # the window the robot's camera sees there, located by the model itself
    expected = eigenspace.load(learned["tcp"]).locate(view({"x_mm": 2.5, "y_mm": -1.5}))
    for r in rows:
        assert r["in_range"]
        got = [r["q"]["x_mm"], r["q"]["y_mm"]]
        np.testing.assert_allclose(got, np.asarray(expected.q) * 1e3, rtol=0, atol=1e-9)
        assert got == pytest.approx([2.5, -1.5], abs=0.5)  # 1.5 mm learning steps, 64 px


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["learn", "--camera", "tcp://127.0.0.1:9"], "needs --robot-at"),
        (["learn", "--robot-at", "tcp://127.0.0.1:9"], "only with --camera"),
        (
            ["learn", "--robot-at", "tcp://127.0.0.1:9", "--camera", "0", "--scene", "pcb"],
            "--scene cannot be used with a robot over TCP",
        ),
        (
            ["learn", "--robot-at", "tcp://127.0.0.1:9", "--camera", "tcp://127.0.0.1:9"],
            "cannot connect",
        ),
        (["position", "--model", "M", "--camera", "tcp://127.0.0.1:9"], "needs --robot-at"),
        (
            [
                "position",
                "--model",
                "M",
                "--camera",
                "0",
                "--robot-at",
                "tcp://127.0.0.1:9",
                "--noise",
            ],
            "--noise cannot be used",
        ),
        (["locate", "--model", "M"], "give image files, or --camera"),
        (["locate", "--model", "M", "x.png", "--frames", "2"], "are for --camera"),
    ],
)
def test_bad_device_options(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(argv) == 2
    assert needle in _one_line(capsys)


def test_a_server_without_a_camera_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with FakeRobotServer(LIMITS) as server:
        a = server.address
        capsys.readouterr()
        assert main(["learn", "--robot-at", a, "--camera", a, *GRID, "--quiet"]) == 2
    assert "has no camera" in _one_line(capsys)


def test_a_model_learned_from_the_robots_images_positions_it(
    learned: dict[str, Path], view: RigView, tmp_path: Path
) -> None:
    """learn --images on the images/ a robot run wrote, then position that robot with it."""
    model = tmp_path / "rec.npz"
    images = learned["root"] / "run_tcp" / "images"
    assert main(["learn", "--images", str(images), "--dims", "8", "--out", str(model),
                 "--run-dir", str(tmp_path / "learn")]) == 0  # fmt: skip
    with FakeRobotServer(LIMITS, camera=view) as server:
        a = server.address
        assert main(["position", "--model", str(model), "--robot-at", a, "--camera", a,
                     "--trials", "3", "--run-dir", str(tmp_path / "pos"), "--quiet"]) == 0  # fmt: skip
    res = json.loads((tmp_path / "pos" / "results.json").read_text())
    assert res["trials"] == 3 and res["acted"] >= 1
    # the 1.5 mm steps of the 9 x 9 grid, a 64 px window: well under a step
    assert res["translation_error_mm"]["max"] < 1.0


def test_the_window_is_cut_where_learn_cut_it_in_large_frames(
    learned: dict[str, Path], view: RigView, tmp_path: Path
) -> None:
    """A camera's full frames (1000 x 800 px, larger than the simulated sensor): the window at
    --window-at when learning, at the model's centre when positioning (no --window-at)."""

    def full_frame(q: dict[str, float]) -> np.ndarray:
        frame = np.full((800, 1000), 30, np.uint8)
        frame[668:732, 868:932] = view(q)  # the 64 px window centred at (900, 700)
        return frame

    model = tmp_path / "big.npz"
    with FakeRobotServer(LIMITS, camera=full_frame) as server:
        a = server.address
        assert main(["learn", "--robot-at", a, "--camera", a, *GRID, "--window-at", "900,700",
                     "--out", str(model), "--run-dir", str(tmp_path / "learn"), "--quiet"]) == 0  # fmt: skip
        assert main(["position", "--model", str(model), "--robot-at", a, "--camera", a,
                     "--trials", "4", "--seed", "3", "--run-dir", str(tmp_path / "pos"),
                     "--quiet"]) == 0  # fmt: skip
    big = eigenspace.load(model)
    assert big.metadata["eigenservo_devices"]["window_at_px"] == [900, 700]
    np.testing.assert_allclose(big.eigenvalues, eigenspace.load(learned["tcp"]).eigenvalues,  # type: ignore[attr-defined]
                               rtol=1e-9)  # fmt: skip
    with FakeRobotServer(LIMITS, camera=view) as server:  # the window alone, as before
        a = server.address
        assert main(["position", "--model", str(learned["tcp"]), "--robot-at", a, "--camera", a,
                     "--trials", "4", "--seed", "3", "--run-dir", str(tmp_path / "ref"),
                     "--quiet"]) == 0  # fmt: skip
    res = json.loads((tmp_path / "pos" / "results.json").read_text())
    ref = json.loads((tmp_path / "ref" / "results.json").read_text())
    assert res["acted"] == ref["acted"] >= 1
    np.testing.assert_allclose([e["translation_mm"] for e in res["errors"]],
                               [e["translation_mm"] for e in ref["errors"]], rtol=0, atol=1e-6)  # fmt: skip


def test_closed_loop_coarse_to_fine_over_tcp(
    learned: dict[str, Path], view: RigView, tmp_path: Path
) -> None:
    with FakeRobotServer(LIMITS, camera=view) as server:
        a = server.address
        assert main(["position", "--model", str(learned["tcp"]), "--robot-at", a, "--camera", a,
                     "--closed-loop", "--fine-model", str(learned["tcp"]), "--trials", "2",
                     "--run-dir", str(tmp_path / "pos"), "--quiet"]) == 0  # fmt: skip
    res = json.loads((tmp_path / "pos" / "results.json").read_text())
    assert res["mode"] == "closed_loop" and res["coarse_to_fine"] and res["trials"] == 2
