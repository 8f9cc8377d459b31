"""Location.covariance calibrated on held-out images: interpolation error included.

A coarse synthetic manifold (exact Fourier shifts of a band-limited texture,
32 px, 9 x 9 over +-6 px, K = 6) errs mostly by interpolation, which the
residual sees only in part: uncalibrated, the measured error is over twice
the predicted std along one axis.  Calibrated on held-out images of one noise seed, the
prediction matches the error on trials of another.
"""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.errors import EigenspaceError
from eigenspace.uncertainty import calibrate_covariance

W = 32


@pytest.fixture(scope="module")
def coarse():
    spec = syn.texture_spectrum(256, seed=3, blur_px=1.5)
    ax = np.linspace(-6.0, 6.0, 9)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), W), noise_sigma=2.0, seed=1)
    return spec, eigenspace.fit(learn, [ax, ax], dims=6)


def _images(spec, q, seed):
    return syn.to_sensor(syn.shifted_windows(spec, q, W), noise_sigma=2.0, seed=seed)


def _ratio(model, spec, q, seed):
    locs = [model.locate(im) for im in _images(spec, q, seed)]
    err = np.array([loc.q for loc in locs]) - q
    return err.std(axis=0) / np.array([loc.std for loc in locs]).mean(axis=0)


def test_held_out_calibration_brings_the_prediction_into_the_band(coarse):
    spec, model = coarse
    rng = np.random.default_rng(0)
    held_q = rng.uniform(-5.4, 5.4, (30, 2))  # as many as the scenes' held-out renders
    cal = calibrate_covariance(model, _images(spec, held_q, seed=11), held_q)
    assert cal.scale is not None and cal.n_images == 30
    trial_q = rng.uniform(-5.4, 5.4, (300, 2))
    before = _ratio(model, spec, trial_q, seed=12)
    assert before.max() > 2.0, before  # the uncalibrated residual under-predicts
    after = _ratio(model.replace(covariance_scale=cal.scale), spec, trial_q, seed=12)
    # the band; 30 held-out images estimate each scale to about +-15%
    assert np.all((after > 0.5) & (after < 2.0)), after
    assert np.abs(np.log(after)).max() < np.abs(np.log(before)).max()


def test_the_calibration_is_kept_in_the_model_file_and_checked(coarse, tmp_path):
    _, model = coarse
    cal = model.replace(covariance_scale=np.array([2.0, 3.0]))
    back = eigenspace.load(cal.save(tmp_path / "m.npz"))
    np.testing.assert_array_equal(back.covariance_scale, [2.0, 3.0])
    img = syn.to_sensor(syn.shifted_windows(coarse[0], np.array([[0.3, -0.8]]), W), seed=4)[0]
    c0, c1 = model.locate(img).covariance, back.locate(img).covariance
    np.testing.assert_allclose(c1, c0 * np.outer([2.0, 3.0], [2.0, 3.0]), rtol=1e-9)
    assert eigenspace.load(model.save(tmp_path / "u.npz")).covariance_scale is None
    with pytest.raises(EigenspaceError, match="covariance_scale"):
        model.replace(covariance_scale=np.array([1.0, -1.0]))
    with pytest.raises(EigenspaceError, match="covariance_scale"):
        model.replace(covariance_scale=np.array([1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="q_true"):
        calibrate_covariance(model, np.zeros((3, W, W), np.uint8), np.zeros((2, 2)))


def test_too_few_usable_held_out_images_give_no_calibration(coarse):
    spec, model = coarse
    q = np.array([[0.5, 0.5], [1.0, -1.0]])
    cal = calibrate_covariance(model, _images(spec, q, seed=3), q)
    assert cal.scale is None and cal.n_images == 2
