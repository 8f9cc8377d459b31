"""A learning set written by other software (its own PNG encoder, 16-bit and RGB images,
shuffled rows, 6-decimal poses) learns and locates as the simulated set does (issue 15)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import rig
from app.cli import main
from app.experiments.learning import acquire_images, grid_points, learn_config_for_scene, rig_config
from app.experiments.recorded import read_image, read_set, write_set
from app.experiments.recorded_bench import write_foreign_set


def test_a_foreign_set_learns_and_locates_as_the_simulated_set(tmp_path: Path) -> None:
    config = learn_config_for_scene(
        "pcb", dofs=("x", "y"), half_range=(0.005, 0.005), grid=(11, 11), window_px=64,
        threshold_images=0, workers=1,
    )  # fmt: skip
    images = acquire_images(config)
    q = grid_points(config)
    write_set(tmp_path / "record", images, q, config.dofs)
    write_foreign_set(tmp_path / "foreign", images, q * 1e3, seed=1)
    foreign = read_set(tmp_path / "foreign")
    # the writer is not OpenCV: 16-bit grey and RGB files, in another row order
    header = (tmp_path / "foreign" / "poses.csv").read_text().splitlines()[0]
    assert header == "y_mm,file,x_mm"
    assert (
        cv2.imread(str(tmp_path / "foreign" / foreign.files[0]), cv2.IMREAD_UNCHANGED).dtype
        == np.uint16
    )
    assert cv2.imread(str(tmp_path / "foreign" / foreign.files[1]), cv2.IMREAD_UNCHANGED).ndim == 3
    assert foreign.files[0] == "frame-0001.png" and len(foreign.files) == 121
    # test windows at known displacements between the learning samples (at 1.25 mm steps,
    # 9 x 9, one of the three lay 0.92 mm off with the pcb's seed 0: too coarse to check)
    truth = np.array([[1.3, -2.2], [-3.1, 0.7], [2.6, 3.4]])
    names = []
    with rig.World(rig_config(config, noise_seed=7)) as world:
        for k, (x, y) in enumerate(truth * 1e-3):
            world.move_to(np.array([x, y, 0.0, 0.0]), teleport=True)
            names.append(str(tmp_path / f"test{k}.png"))
            cv2.imwrite(names[-1], world.window())
    located = {}
    for name in ("record", "foreign"):
        model = tmp_path / f"{name}.npz"
        assert main(["learn", "--images", str(tmp_path / name), "--dims", "8", "--out",
                     str(model), "--run-dir", str(tmp_path / f"run-{name}")]) == 0  # fmt: skip
        out = tmp_path / f"{name}.json"
        assert main(["locate", "--model", str(model), *names, "--json", str(out)]) == 0
        rows = json.loads(out.read_text())["results"]
        located[name] = np.array([[r["q"]["x_mm"], r["q"]["y_mm"]] for r in rows])
    np.testing.assert_allclose(located["foreign"], located["record"], rtol=0, atol=1e-6)
    assert np.abs(located["foreign"] - truth).max() < 0.5  # 1 mm learning steps, 64 px
    assert read_image(names[0]).shape == (64, 64)


@pytest.mark.parametrize("bad", ["missing", "columns", "number", "duplicate", "text", "sizes"])
def test_a_broken_foreign_set_is_one_line_exit_2(
    bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    images = np.random.default_rng(0).integers(0, 255, (9, 16, 16), dtype=np.uint8)
    q_mm = np.array([[x, y] for x in (-1.0, 0.0, 1.0) for y in (-1.0, 0.0, 1.0)])
    folder = tmp_path / "set"
    poses = write_foreign_set(folder, images, q_mm)
    lines = poses.read_text().splitlines()
    first = lines[1].split(",")[1]
    if bad == "missing":
        (folder / first).unlink()
    elif bad == "columns":
        poses.write_text("\n".join(["y_mm,file", *(",".join(r.split(",")[:2]) for r in lines[1:])]))
    elif bad == "number":
        poses.write_text("\n".join([lines[0], lines[1].replace(lines[1].split(",")[0], "abc", 1),
                                    *lines[2:]]))  # fmt: skip
    elif bad == "duplicate":
        poses.write_text("\n".join([*lines, lines[1]]))
    elif bad == "text":
        (folder / first).write_text("not an image\n")
    else:
        cv2.imwrite(str(folder / first), np.zeros((20, 16), np.uint8))
    capsys.readouterr()
    assert main(["learn", "--images", str(folder), "--dims", "4", "--run-dir",
                 str(tmp_path / "run")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("eigenservo learn: error:")
