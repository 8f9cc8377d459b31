"""``bench dof-timing``'s parts: the learn stages, locate's parts, the README table, bad input."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import eigenspace
from app.cli import main
from app.experiments import readme
from app.experiments.dof_timing import held_out_summary, learn_command, targets
from app.experiments.errors import ConfigError
from app.experiments.learning import acquire_images, learn_config_for_scene, rig_config
from eigenspace import synthetic as syn
from eigenspace.scattered import sobol_poses
from eigenspace.scattered_locate import locate_parts


@pytest.fixture(scope="module")
def scattered():
    """A 2-DOF scattered model of a synthetic plane (32 px, 0.5 mm pixels) and test views."""
    tex = syn.texture(256, seed=2, blur_px=3.0)
    cam = syn.PlaneCamera(mm_per_px=0.5)

    def render(q, seed):
        views = syn.plane_windows(tex, q, 32, dofs=("x", "y"), camera=cam, supersample=2)
        return syn.to_sensor(views, noise_sigma=2.0, seed=seed)

    q = sobol_poses(96, [2.0, 2.0], seed=1)
    timings: dict[str, float] = {}
    model = eigenspace.fit(render(q, 1), poses=q, dims=8, timings=timings)
    qt = np.random.default_rng(3).uniform(-1.5, 1.5, (6, 2))
    return model, timings, qt, render(qt, 2)


def test_fit_reports_its_steps_and_the_refiner_is_the_locate_path(scattered):
    model, timings, qt, test = scattered
    assert list(timings) == ["normalize", "pca", "project", "manifold"]
    assert all(v >= 0 for v in timings.values())
    for im, q in zip(test, qt, strict=True):
        loc = model.locate(im)
        f = model.project(im)
        i, _ = model._index.nearest(f)
        res = model.refiner.refine(f, model.manifold_q[i])
        # the parts locate_parts times are the ones locate runs
        np.testing.assert_array_equal(res.q, loc.q)
        assert np.abs(loc.q - q).max() < 0.05
    parts = locate_parts(model, test[0], precision="float64")
    assert set(parts) == {"project", "start", "refine"} and all(v > 0 for v in parts.values())


def test_locate_parts_refuses_a_grid_model():
    ax = np.linspace(-1.0, 1.0, 5)
    rng = np.random.default_rng(0)
    grid = eigenspace.fit(rng.uniform(0, 255, (25, 8, 8)), [ax, ax], dims=3)
    with pytest.raises(ValueError, match="scattered"):
        locate_parts(grid, np.ones((8, 8)))


def test_learn_supersample_renders_the_learning_images_alone_cheaper():
    cfg = learn_config_for_scene(
        "pcb", grid=(3, 3), window_px=24, dims=4, threshold_images=0, learn_supersample=1, workers=1
    )
    cheap = acquire_images(cfg)
    camera = acquire_images(
        learn_config_for_scene("pcb", grid=(3, 3), window_px=24, dims=4, workers=1)
    )
    assert cheap.shape == camera.shape and not np.array_equal(cheap, camera)
    # the camera (what positioning and the held-out renders see) keeps the rig's factor
    assert rig_config(cfg) == rig_config(replace(cfg, learn_supersample=None))
    with pytest.raises(ConfigError, match="learn_supersample"):
        learn_config_for_scene("pcb", learn_supersample=9)


def _data(load: float, learn_s: float, locate_ms: float) -> dict:
    d = {
        "learn": {"command": "eigenservo " + " ".join(learn_command(8192, 1)) + " --out M.npz",
                  "wall_s": learn_s, "cpu_s": 2 * learn_s, "peak_rss_mb": 1.0, "samples": 8192,
                  "stage_s": {"render": learn_s / 2, "pca": 1.0}},
        "locate": {"precision": "float32", "blas_threads": "1", "renders": 10,
                   "locate_ms": locate_ms, "locate_p90_ms": locate_ms, "iterations_mean": 3.0,
                   "at_iteration_cap": 0, "parts_ms": {"project": 0.5, "refine": 0.4}},
        "held_out": held_out_summary(("x", "rz"), np.array([[1e-3, 0.01]]), np.array([True])),
        "provenance": {"command": "eigenservo bench dof-timing", "date_utc": "2026-12-16",
                       "loadavg_1min_mean": load, "loadavg_1min_max": load, "cpus": 2},
    }  # fmt: skip
    d["targets"] = targets(d)
    return d


def test_the_readme_table_judges_the_targets_only_on_a_quiet_machine(tmp_path):
    (tmp_path / "dof_timing.json").write_text(json.dumps(_data(1.2, 250.0, 2.5)))
    text = readme.render_dof_timing(tmp_path)
    assert "<= 300 s: met" in text and "<= 2 ms: **missed**" in text
    assert "x 1.00 mm, rz 0.573 deg" in text
    (tmp_path / "dof_timing.json").write_text(json.dumps(_data(6.0, 250.0, 1.5)))
    text = readme.render_dof_timing(tmp_path)
    assert text.count("not judged (measured at load 6 on 2 cores)") == 2
    # a development run (fewer poses) does not stand for the learning target
    small = _data(1.0, 10.0, 1.0)
    small["learn"]["samples"] = 1024
    assert [t["met"] for t in targets(small)] == [None, True]
    small["targets"] = targets(small)
    (tmp_path / "dof_timing.json").write_text(json.dumps(small))
    assert "<= 300 s for 8192 poses: not measured (1024)" in readme.render_dof_timing(tmp_path)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--samples", "10"], "--samples"),
        (["--renders", "2"], "--renders"),
        (["--model", "/nonexistent/M.npz"], "does not exist"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, match, capsys):
    assert main(["bench", "dof-timing", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


@pytest.mark.parametrize("sigma_px", [2.0, 4.0])
def test_half_resolution_projection_is_the_full_one_for_a_wide_blur(sigma_px: float) -> None:
    """The float32 locate of a scattered model blurred by 2 px or more projects at half
    resolution, and gives the full-resolution projection's f."""
    from eigenspace.scattered_locate import HalfResolutionProjector

    tex = syn.texture(512, seed=5, blur_px=3.0)
    cam = syn.PlaneCamera(mm_per_px=0.25)
    q = sobol_poses(48, [2.0, 2.0], seed=2)

    def render(qq, seed):
        views = syn.plane_windows(tex, qq, 64, dofs=("x", "y"), camera=cam, supersample=1)
        return syn.to_sensor(views, noise_sigma=2.0, seed=seed)

    pf = {"kind": "gaussian", "sigma_px": sigma_px}
    model = eigenspace.fit(render(q, 1), poses=q, dims=6, prefilter=pf)
    assert isinstance(model._projector, HalfResolutionProjector)
    for im in render(np.random.default_rng(0).uniform(-1.5, 1.5, (4, 2)), 3):
        f64, c64 = model._projector.project(im, "float64")  # the exact path
        f32, c32 = model._projector.project(im, "float32")
        # f is in units of the unit-energy image: 64 px has 4x the 256 px window's edge share
        assert np.linalg.norm(f32 - f64) < 5e-4
        assert abs(c32 - c64) < 1e-4
        np.testing.assert_allclose(
            model.locate(im, precision="float32").q, model.locate(im).q, atol=0.01
        )
    # a 1 px prefilter keeps the full-resolution projection
    sharp = eigenspace.fit(render(q, 1), poses=q, dims=6, prefilter={"kind": "gaussian"})
    assert not isinstance(sharp._projector, HalfResolutionProjector)


def test_the_float32_stack_normalisation_is_the_float64_one():
    from eigenspace.normalize import Prefilter, as_image_stack, normalize
    from eigenspace.stack_filter import normalize_uint8_stack

    rng = np.random.default_rng(7)
    imgs = rng.integers(0, 256, (5, 64, 96), dtype=np.uint8)
    for pf in (None, Prefilter("gaussian", 4.0), Prefilter("gaussian", 1.0)):
        ref = normalize(as_image_stack(imgs, None), pf)
        got = normalize_uint8_stack(imgs, pf)
        assert got.dtype == np.float32 and got.shape == ref.shape
        np.testing.assert_allclose(got, ref, atol=1e-6 * np.abs(ref).max())
    with pytest.raises(eigenspace.ImageError, match="zero energy"):
        normalize_uint8_stack(np.zeros((2, 8, 8), np.uint8), Prefilter("gaussian", 1.0))


def test_the_float32_projection_pass_is_the_float64_one():
    from eigenspace.learning import _project_rows, _residual_rms
    from eigenspace.stack_filter import project_and_residual

    rng = np.random.default_rng(8)
    x = rng.normal(size=(700, 300)).astype(np.float32)
    e, _ = np.linalg.qr(rng.normal(size=(300, 12)))
    mean = x.mean(axis=0)
    f64 = _project_rows(x, e.T, mean)
    got_f, got_r = project_and_residual(x, e.T, mean, chunk=256)
    np.testing.assert_allclose(got_f, f64, atol=1e-4)
    np.testing.assert_allclose(got_r, _residual_rms(x, mean, e.T, f64), rtol=1e-4)


def test_the_readme_table_times_the_single_shot_model_beside_the_cascades(tmp_path):
    (tmp_path / "dof_timing.json").write_text(json.dumps(_data(1.2, 250.0, 1.5)))
    single = _data(1.2, 250.0, 9.5)
    single["learn"] = None
    single["model"] = {"follow_margin_px": 64}
    single["targets"] = targets(single)
    (tmp_path / "dof_timing-single.json").write_text(json.dumps(single))
    text = readme.render_dof_timing(tmp_path)
    assert "<= 2 ms: met" in text and "window following within 64 px" in text
    assert "9.50 ms" in text and "<= 2 ms: **missed**" in text
    assert "registration and projection" in text
