"""Learning sets on disk: record -> folder -> learn --images -> locate (issue 15)."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

import eigenspace
from app.cli import main
from app.experiments.config import LearnConfig, PositionConfig
from app.experiments.learning import (
    LoadedModel,
    acquire_images,
    fit_images,
    learn_config_for_scene,
)
from app.experiments.positioning import position
from app.experiments.recorded import (
    fit_recorded,
    grid_order,
    read_image,
    read_set,
)

OPTS = ["--scene", "pcb", "--dofs", "x,y", "--range", "10mm,10mm", "--grid", "5,5",
        "--window", "64", "--dims", "8", "--threshold-images", "0", "--workers", "1"]  # fmt: skip


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("recorded")
    assert main(["record", *OPTS, "--out", str(root / "set"), "--quiet"]) == 0
    model = root / "m.npz"
    args = ["learn", "--images", str(root / "set"), "--dims", "8", "--window", "64"]
    assert main([*args, "--out", str(model), "--run-dir", str(root / "run")]) == 0
    return {"root": root, "set": root / "set", "model": model}


@pytest.fixture(scope="module")
def sim_model() -> tuple[Any, LearnConfig]:
    """The model ``eigenservo learn`` makes with the same options (learn = acquire + fit)."""
    config = learn_config_for_scene(
        "pcb", dofs=("x", "y"), half_range=(0.01, 0.01), grid=(5, 5), window_px=64, dims=8,
        threshold_images=0, workers=1,
    )  # fmt: skip
    return fit_images(config, acquire_images(config)).model, config


def _err(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_folder_format(recorded: dict[str, Path]) -> None:
    rows = list(csv.reader(open(recorded["set"] / "poses.csv")))
    assert rows[0] == ["file", "x_mm", "y_mm"]
    assert len(rows) == 26 and rows[1] == ["img_00000.png", "-10.0", "-10.0"]
    assert read_image(recorded["set"] / "img_00000.png").shape == (64, 64)
    full = cv2.imread(str(recorded["set"] / "desired_full.png"))
    assert full is not None and full.shape[0] > 64 and full.shape[2] == 3


def test_round_trip_equals_the_simulator_model(
    recorded: dict[str, Path], sim_model: tuple[Any, LearnConfig]
) -> None:
    sim, config = sim_model
    rec = eigenspace.load(recorded["model"])
    assert rec.metadata["dofs"] == ["x", "y"]
    np.testing.assert_allclose(rec.eigenvalues, sim.eigenvalues, rtol=1e-9, atol=0)  # type: ignore[attr-defined]
    np.testing.assert_allclose(rec.threshold, sim.threshold, rtol=1e-9)  # type: ignore[attr-defined]
    # the same trials, positioned with each model in the same world: errors within 1e-6 mm
    pc = PositionConfig(trials=12, seed=3, workers=1)
    a = position(LoadedModel(sim, config, None), pc)
    b = position(LoadedModel(rec, config, None), pc)
    assert a.out_of_range == b.out_of_range
    np.testing.assert_allclose(b.translation_errors_mm, a.translation_errors_mm, rtol=0, atol=1e-6)
    qa = np.array([r.q_end for r in a.records])
    qb = np.array([r.q_end for r in b.records])
    np.testing.assert_allclose(qb * 1e3, qa * 1e3, rtol=0, atol=1e-6)


def test_row_order_and_other_software(recorded: dict[str, Path], tmp_path: Path) -> None:
    """Shuffled rows, colour and 16-bit PNGs written by other software learn the same model."""
    src = read_set(recorded["set"])
    folder = tmp_path / "other"
    folder.mkdir()
    perm = np.random.default_rng(0).permutation(len(src.files))
    with open(folder / "poses.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["y_mm", "file", "x_mm"])
        for k, i in enumerate(perm):
            img = src.images[i]
            if k % 2:  # 16-bit grey: >> 8 gives the 8-bit values back
                name = f"p{k}.png"
                cv2.imwrite(str(folder / name), img.astype(np.uint16) << 8)
            else:  # colour with equal channels: BGR2GRAY gives the grey back
                name = f"p{k}.png"
                cv2.imwrite(str(folder / name), np.dstack([img] * 3))
            x, y = src.q[i] * 1e3
            w.writerow([repr(float(y)), name, repr(float(x))])
    other = read_set(folder)
    assert other.dofs == ("x", "y")
    base = fit_recorded(src, dims=8)
    again = fit_recorded(other, dims=8)
    np.testing.assert_array_equal(again.eigenvalues, base.eigenvalues)
    np.testing.assert_array_equal(again.grid_points, base.grid_points)


def test_colour_conversion_is_opencv_bgr2gray(tmp_path: Path) -> None:
    bgr = np.random.default_rng(1).integers(0, 256, (8, 9, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    np.testing.assert_array_equal(
        read_image(tmp_path / "c.png"), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    )
    g16 = np.random.default_rng(2).integers(0, 65536, (5, 7), dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "g.png"), g16)
    np.testing.assert_array_equal(read_image(tmp_path / "g.png"), (g16 >> 8).astype(np.uint8))


def test_grid_recognition() -> None:
    axes = np.meshgrid([0.0, 1.0, 2.0], [5.0, 6.0], indexing="ij")
    q = np.stack([a.ravel() for a in axes], axis=1)[::-1]
    got = grid_order(q)
    assert got is not None
    _axes, order = got
    np.testing.assert_array_equal(q[order], q[::-1])
    assert grid_order(q[:-1]) is None  # one combination missing
    scattered = np.random.default_rng(0).uniform(size=(6, 2))
    assert grid_order(scattered) is None


def test_window_at_cuts_full_frames(recorded: dict[str, Path], tmp_path: Path) -> None:
    src = read_set(recorded["set"])
    big = np.zeros((len(src.files), 100, 120), np.uint8)
    big[:, 10:74, 30:94] = src.images  # window centred at x = 62, y = 42
    folder = tmp_path / "big"
    from app.experiments.recorded import write_set

    write_set(folder, big, src.q, src.dofs, files=src.files)
    model = tmp_path / "big.npz"
    argv = ["learn", "--images", str(folder), "--dims", "8", "--window", "64"]
    assert main([*argv, "--window-at", "62,42", "--out", str(model),
                 "--run-dir", str(tmp_path / "r")]) == 0  # fmt: skip
    np.testing.assert_array_equal(
        eigenspace.load(model).eigenvalues, eigenspace.load(recorded["model"]).eigenvalues
    )


def _copy(recorded: dict[str, Path], tmp_path: Path) -> Path:
    folder = tmp_path / "set"
    shutil.copytree(recorded["set"], folder)
    return folder


def _rewrite_poses(folder: Path, edit: object) -> None:
    lines = (folder / "poses.csv").read_text().splitlines()
    (folder / "poses.csv").write_text("\n".join(edit(lines)) + "\n")  # type: ignore[operator]


@pytest.mark.parametrize(
    ("case", "expect"),
    [
        ("missing_image", "does not exist"),
        ("missing_column", "no 'file' column"),
        ("non_numeric", "is not a number"),
        ("duplicate", "on lines"),
        ("not_an_image", "is not an image"),
        ("mixed_sizes", "all images of one size"),
        ("one_value", "has one value in every row"),
        ("no_poses", "has no poses.csv"),
    ],
)
def test_bad_folders(
    case: str, expect: str, recorded: dict[str, Path], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    folder = _copy(recorded, tmp_path)
    if case == "missing_image":
        (folder / "img_00007.png").unlink()
    elif case == "missing_column":
        _rewrite_poses(folder, lambda ls: [ls[0].replace("file", "name"), *ls[1:]])
    elif case == "non_numeric":
        _rewrite_poses(folder, lambda ls: [*ls[:3], ls[3].replace("-10.0", "abc", 1), *ls[4:]])
    elif case == "duplicate":
        _rewrite_poses(folder, lambda ls: [*ls, ls[1]])
    elif case == "not_an_image":
        (folder / "img_00004.png").write_text("not a png\n")
    elif case == "mixed_sizes":
        cv2.imwrite(str(folder / "img_00009.png"), np.zeros((32, 32), np.uint8))
    elif case == "one_value":  # a scattered set (one pose moved) with a constant column
        _rewrite_poses(
            folder,
            lambda ls: [ls[0] + ",z_mm", *(f"{r},0" for r in ls[1:5]),
                        ls[5].replace("-10.0", "-9.5", 1) + ",0", *(f"{r},0" for r in ls[6:])],
        )  # fmt: skip
    elif case == "no_poses":
        (folder / "poses.csv").unlink()
    err = _err(capsys, ["learn", "--images", str(folder), "--dims", "8", "--out",
                        str(tmp_path / "m.npz"), "--run-dir", str(tmp_path / "r")])  # fmt: skip
    assert expect in err, err
    assert not (tmp_path / "m.npz").exists()


def test_a_moved_pose_makes_a_scattered_set_that_learns(
    recorded: dict[str, Path], tmp_path: Path
) -> None:
    folder = _copy(recorded, tmp_path)
    _rewrite_poses(folder, lambda ls: [*ls[:5], ls[5].replace("-10.0", "-9.5", 1), *ls[6:]])
    model = tmp_path / "m.npz"
    argv = ["learn", "--images", str(folder), "--dims", "8", "--out", str(model)]
    assert main([*argv, "--run-dir", str(tmp_path / "r")]) == 0
    m = eigenspace.load(model)
    assert m.metadata["eigenservo_recorded"]["layout"] == "scattered"
    assert m.poses is not None and m.poses.shape == (25, 2)  # type: ignore[attr-defined]
    np.testing.assert_allclose(m.poses.min(axis=0), [-0.01, -0.01])  # type: ignore[attr-defined]


def test_learn_images_refuses_simulator_options(
    recorded: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    err = _err(capsys, ["learn", "--images", str(recorded["set"]), "--grid", "5,5"])
    assert "--grid" in err and "--images" in err


def test_locate_output(
    recorded: dict[str, Path], sim_model: tuple[Any, LearnConfig], tmp_path: Path
) -> None:
    out = tmp_path / "loc.json"
    files = [str(recorded["set"] / f"img_{i:05d}.png") for i in (3, 12, 21)]
    assert main(["locate", "--model", str(recorded["model"]), *files, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [r["file"] for r in data["results"]] == files
    sim = sim_model[0]
    for r, i in zip(data["results"], (3, 12, 21), strict=True):
        assert set(r) >= {"file", "q", "distance", "in_range"}
        assert list(r["q"]) == ["x_mm", "y_mm"]
        x, y = (i // 5 - 2) * 5.0, (i % 5 - 2) * 5.0  # the grid sample the image was taken at
        assert abs(r["q"]["x_mm"] - x) < 0.05 and abs(r["q"]["y_mm"] - y) < 0.05
        assert r["in_range"] is True
        loc = sim.locate(read_image(r["file"]))  # type: ignore[attr-defined]
        np.testing.assert_allclose([r["q"]["x_mm"], r["q"]["y_mm"]], loc.q * 1e3, atol=1e-9)
        assert abs(r["distance"] - loc.distance) < 1e-9
        if loc.covariance is not None:
            assert np.asarray(r["covariance"]).shape == (2, 2)


def test_locate_bad_inputs(
    recorded: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((32, 32), np.uint8))
    err = _err(capsys, ["locate", "--model", str(recorded["model"]), str(small)])
    assert "32x32 px" in err and "64x64" in err
    fake = tmp_path / "fake.npz"
    fake.write_bytes(b"not a model")
    err = _err(capsys, ["locate", "--model", str(fake), str(recorded["set"] / "img_00000.png")])
    assert "fake.npz" in err
    err = _err(capsys, ["locate", "--model", str(recorded["model"]), str(tmp_path / "no.png")])
    assert "does not exist" in err


def test_reader_and_locate_are_pure_of_pybullet() -> None:
    import subprocess
    import sys

    code = (
        "import sys, app.experiments.recorded, app.experiments.commands.locate; "
        "print(sorted(m for m in ('pybullet', 'rig') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
