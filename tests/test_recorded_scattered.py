"""A scattered recorded set (Sobol poses in poses.csv) learns, locates and tracks like a grid set."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import eigenspace
import rig
from app.cli import main
from app.experiments.learning import grid_points, learn_config_for_scene, rig_config, to_full_q
from app.experiments.recorded import write_set
from eigenspace.scattered import sobol_poses

H = 0.006  # half-range [m]
DOFS = ("x", "y")


@pytest.mark.slow
def test_scattered_set_locates_as_well_as_the_grid_set(tmp_path: Path) -> None:
    config = learn_config_for_scene(
        "pcb", dofs=DOFS, half_range=(H, H), grid=(8, 8), window_px=64, dims=10,
        threshold_images=0, workers=1,
    )  # fmt: skip
    rc = rig_config(config)
    sets = {"scattered": sobol_poses(64, (H, H), seed=0), "grid": grid_points(config)}
    test_q = np.random.default_rng(11).uniform(-0.9 * H, 0.9 * H, (16, 2))
    test_images = rig.acquire(rc, to_full_q(test_q, DOFS), workers=1)
    errors, models = {}, {}
    for name, poses in sets.items():
        write_set(tmp_path / name, rig.acquire(rc, to_full_q(poses, DOFS), workers=1), poses, DOFS)
        out = tmp_path / f"{name}.npz"
        argv = ["learn", "--images", str(tmp_path / name), "--dims", "10", "--out", str(out)]
        assert main([*argv, "--run-dir", str(tmp_path / f"run-{name}")]) == 0
        model = eigenspace.load(out)
        assert model.metadata["eigenservo_recorded"]["layout"] == name
        locs = [model.locate(im) for im in test_images]
        assert sum(bool(loc.in_range) for loc in locs) >= 15
        pairs = zip(locs, test_q, strict=True)
        errors[name] = np.array([np.hypot(*(loc.q - q)) * 1e3 for loc, q in pairs])
        models[name] = out
    # the same number of images, placed by Sobol instead of on the grid: as accurate
    # (median 0.17 mm scattered vs 0.19 mm grid on another draw of test poses)
    assert np.median(errors["scattered"]) <= 1.5 * np.median(errors["grid"]) + 0.05, errors
    assert np.median(errors["scattered"]) < 0.4

    # the scattered model tracks a video of the test windows (track --camera, a dry run)
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"FFV1"), 30.0, (64, 64))
    for im in test_images:
        writer.write(cv2.cvtColor(im, cv2.COLOR_GRAY2BGR))
    writer.release()
    out_json = tmp_path / "track.json"
    argv = ["track", "--model", str(models["scattered"]), "--camera", str(video),
            "--json", str(out_json), "--run-dir", str(tmp_path / "run-track")]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out_json.read_text())
    assert data["frames"] == len(test_images)
    model = eigenspace.load(models["scattered"])
    for r, im in zip(data["results"], test_images, strict=True):
        np.testing.assert_allclose(
            [r["q"]["x_mm"], r["q"]["y_mm"]], model.locate(im).q * 1e3, rtol=0, atol=1e-9
        )
