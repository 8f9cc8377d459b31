"""The robust projection's residual cut is calibrated on held-out renders at learn time."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.robust import UNCALIBRATED_MIN_RESIDUAL


@pytest.fixture(scope="module")
def synthetic():
    spec = syn.texture_spectrum(128, seed=0, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 9)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 48), noise_sigma=2.0, seed=1)
    model = eigenspace.fit(learn, [ax, ax], dims=8, density=33)
    rng = np.random.default_rng(2)
    held = syn.to_sensor(
        syn.shifted_windows(spec, rng.uniform(-3.5, 3.5, (12, 2)), 48), noise_sigma=2.0, seed=3
    )
    test = syn.to_sensor(
        syn.shifted_windows(spec, rng.uniform(-3.5, 3.5, (8, 2)), 48), noise_sigma=2.0, seed=4
    )
    return model, held, test


def test_cut_is_the_smallest_held_out_residual_over_the_margin(synthetic):
    model, held, test = synthetic
    cal = eigenspace.calibrate_min_residual_from_images(model, held, margin=1.5)
    assert cal.residuals.shape == (12,)
    assert cal.min_residual == pytest.approx(cal.residuals.min() / 1.5)
    calibrated = model.replace(robust_min_residual=cal.min_residual)
    # other in-range views pass; the model's own reconstruction of a learning pose
    # (no detail the K eigenimages miss, as an empty table) does not
    assert all(calibrated.locate_robust(im).trusted for im in test)
    smooth = calibrated.reconstruct(calibrated.grid_points[40]) * 1e3
    r = calibrated.locate_robust(smooth)
    assert r.residual < cal.min_residual and not r.in_range
    with pytest.raises(eigenspace.EigenspaceError, match="at least 10"):
        eigenspace.calibrate_min_residual_from_images(model, held[:5])


def test_options_use_the_models_cut_unless_given_one(synthetic):
    model, _, _ = synthetic
    smooth = model.reconstruct(model.grid_points[40]) * 1e3
    uncal = model.locate_robust(smooth)
    assert model.robust_min_residual is None and uncal.residual < UNCALIBRATED_MIN_RESIDUAL
    assert not uncal.trusted
    # a cut below the view's residual: the model's cut decides ...
    low = model.replace(robust_min_residual=uncal.residual / 2)
    assert low.locate_robust(smooth).trusted
    # ... unless the caller's options name one
    opts = eigenspace.RobustOptions(min_residual=UNCALIBRATED_MIN_RESIDUAL)
    assert not low.locate_robust(smooth, options=opts).trusted


def test_the_cut_survives_a_model_file(synthetic, tmp_path):
    model, held, _ = synthetic
    cal = eigenspace.calibrate_min_residual_from_images(model, held)
    saved = model.replace(robust_min_residual=cal.min_residual).save(tmp_path / "m.npz")
    assert eigenspace.load(saved).robust_min_residual == pytest.approx(cal.min_residual)
    assert eigenspace.load(model.save(tmp_path / "u.npz")).robust_min_residual is None
    with pytest.raises(eigenspace.EigenspaceError, match="robust_min_residual"):
        model.replace(robust_min_residual=1.5)


def test_learning_with_held_out_renders_calibrates_the_cut(tmp_path):
    from app import experiments as ex
    from app.experiments.learning import acquire_held_out

    cfg = ex.LearnConfig(
        scene="pcb", dofs=("x", "y"), half_range=(0.004, 0.004), grid=(5, 5), window_px=32,
        dims=6, threshold_images=10, workers=1,
    )  # fmt: skip
    res = ex.learn(cfg)
    held = acquire_held_out(cfg)
    expect = eigenspace.calibrate_min_residual_from_images(res.model, held, margin=1.5)
    assert res.model.robust_min_residual == pytest.approx(expect.min_residual)
    assert 0.0 < res.model.robust_min_residual < 1.0
    no_held_out = ex.learn(dataclasses.replace(cfg, threshold_images=0))
    assert no_held_out.model.robust_min_residual is None
