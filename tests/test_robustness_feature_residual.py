"""The ordinary locate's residual test (distance from feature space), calibrated on held-out views."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn

V1_MODEL = Path(__file__).parent / "test_eigenspace_v1_model.npz"


@pytest.fixture(scope="module")
def synthetic():
    spec = syn.texture_spectrum(128, seed=0, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 9)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 48), noise_sigma=2.0, seed=1)
    model = eigenspace.fit(
        learn, [ax, ax], dims=8, density=33, prefilter={"kind": "gaussian", "sigma_px": 1.0}
    )
    rng = np.random.default_rng(2)
    held = syn.to_sensor(
        syn.shifted_windows(spec, rng.uniform(-3.5, 3.5, (12, 2)), 48), noise_sigma=2.0, seed=3
    )
    q = rng.uniform(-3.5, 3.5, (10, 2))
    test = syn.to_sensor(syn.shifted_windows(spec, q, 48), noise_sigma=2.0, seed=4)
    return model, held, test, q


def test_feature_residual_is_the_reconstruction_error_over_the_learning_images(synthetic):
    model, _, test, _ = synthetic
    scale = np.sqrt(np.sum(model.residual_rms**2))
    for img in test[:4]:
        x = model.prefilter.apply(img[np.newaxis].astype(float))[0].reshape(-1)
        x /= np.linalg.norm(x)
        f = model.eigenvectors_flat @ (x - model.mean)
        direct = np.linalg.norm(x - model.mean - model.eigenvectors_flat.T @ f) / scale
        for precision in ("float64", "float32"):
            loc = model.locate(img, precision=precision)
            assert loc.feature_residual == pytest.approx(direct, rel=1e-3)
        # the general (validating) path and the stack path give the same residual
        loc64 = model.locate(img.astype(np.float64).reshape(-1))
        assert loc64.feature_residual == pytest.approx(direct, rel=1e-9)
        many = model.locate_many(img[np.newaxis])[0]
        assert many.feature_residual == pytest.approx(direct, rel=1e-9)
    # a point located without its image has no residual
    assert model.locate_point(model.grid_points[3]).feature_residual is None


def test_calibrated_range_flags_a_uniform_window_and_keeps_in_range_views(synthetic):
    model, held, test, q = synthetic
    cal = eigenspace.calibrate_residual_range_from_images(model, held, margin=1.5)
    assert cal.residuals.shape == (12,)
    assert cal.lower == pytest.approx(cal.residuals.min() / 1.5)
    assert cal.upper == pytest.approx(cal.residuals.max() * 1.5)
    calibrated = model.replace(residual_range=cal.residual_range)
    for img, qt in zip(test, q, strict=True):
        loc = calibrated.locate(img, precision="float32")
        assert loc.in_range and np.linalg.norm(loc.q - qt) < 0.1
    # a view without the detail the K eigenimages miss (the model's own reconstruction
    # of a learning pose; on the rig: an empty table metered to mid-grey): on the
    # manifold by d of eq. (15), but reconstructed far too well
    smooth = calibrated.reconstruct(calibrated.grid_points[40]) * 1e3
    loc = calibrated.locate(smooth)
    assert loc.distance <= calibrated.threshold and loc.feature_residual < cal.lower
    assert not loc.in_range
    assert model.locate(smooth).in_range  # no test without a range
    loose = calibrated.replace(threshold=10.0)
    # another texture: reconstructed too badly
    other = syn.to_sensor(
        syn.shifted_windows(syn.texture_spectrum(128, seed=11, blur_px=1.5), q[:3], 48),
        noise_sigma=2.0,
        seed=5,
    )
    assert all(loose.locate(im).feature_residual > cal.upper for im in other)
    with pytest.raises(eigenspace.EigenspaceError, match="at least 10"):
        eigenspace.calibrate_residual_range_from_images(model, held[:5])
    with pytest.raises(eigenspace.EigenspaceError, match="margin"):
        eigenspace.calibrate_residual_range_from_images(model, held, margin=0.5)


def test_the_range_survives_a_model_file_and_old_files_load_without_it(synthetic, tmp_path):
    model, held, test, _ = synthetic
    cal = eigenspace.calibrate_residual_range_from_images(model, held)
    saved = model.replace(residual_range=cal.residual_range).save(tmp_path / "m.npz")
    back = eigenspace.load(saved)
    assert back.residual_range == pytest.approx(cal.residual_range)
    assert back.locate(test[0]).feature_residual == pytest.approx(
        model.locate(test[0]).feature_residual
    )
    assert eigenspace.load(model.save(tmp_path / "u.npz")).residual_range is None
    old = eigenspace.load(V1_MODEL)
    assert old.residual_range is None
    for bad in ((0.5,), (2.0, 1.0), (-1.0, 1.0), (0.1, float("inf")), "ab"):
        with pytest.raises(eigenspace.EigenspaceError, match="residual_range"):
            model.replace(residual_range=bad)


def test_learning_with_held_out_renders_calibrates_the_range():
    from app import experiments as ex
    from app.experiments.learning import acquire_held_out

    cfg = ex.LearnConfig(
        scene="pcb", dofs=("x", "y"), half_range=(0.004, 0.004), grid=(5, 5), window_px=32,
        dims=6, threshold_images=10, workers=1, auto_exposure=True,
    )  # fmt: skip
    res = ex.learn(cfg)
    held = acquire_held_out(cfg)
    expect = eigenspace.calibrate_residual_range_from_images(
        res.model.replace(residual_range=None), held, margin=1.5
    )
    assert res.model.residual_range == pytest.approx(expect.residual_range)
    no_held_out = ex.learn(dataclasses.replace(cfg, threshold_images=0))
    assert no_held_out.model.residual_range is None
