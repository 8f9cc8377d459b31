"""Location.covariance: the predicted uncertainty of q against the measured error.

Ground truth from ``eigenspace.synthetic`` (exact Fourier shifts of a
band-limited texture, 8-bit, Gaussian noise), so the error of every estimate
is known.
"""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.uncertainty import gauss_newton_covariance

W = 64


@pytest.fixture(scope="module")
def setup():
    spec = syn.texture_spectrum(256, seed=3, blur_px=1.5)
    ax = np.linspace(-6.0, 6.0, 13)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), W), noise_sigma=2.0, seed=1)
    return spec, ax, eigenspace.fit(learn, [ax, ax], dims=10)


def _trials(spec, model, q, sigma, seed):
    test = syn.to_sensor(syn.shifted_windows(spec, q, W), noise_sigma=sigma, seed=seed)
    locs = [model.locate(im) for im in test]
    err = np.array([loc.q for loc in locs]) - q
    std = np.array([loc.std for loc in locs])
    return err, std


@pytest.mark.parametrize("sigma", [2.0, 6.0])
def test_predicted_std_matches_the_measured_error_over_the_box(setup, sigma):
    spec, _, model = setup
    q = np.random.default_rng(0).uniform(-5.5, 5.5, (400, 2))
    err, std = _trials(spec, model, q, sigma, seed=2)
    ratio = err.std(axis=0) / std.mean(axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio


def test_predicted_std_matches_the_noise_at_one_pose(setup):
    spec, _, model = setup
    q = np.tile([[1.3, -2.1]], (300, 1))
    err, std = _trials(spec, model, q, 6.0, seed=5)
    ratio = err.std(axis=0) / std.mean(axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # more noise, more predicted uncertainty
    _, std_low = _trials(spec, model, q[:50], 1.0, seed=6)
    assert np.all(std_low.mean(axis=0) < 0.5 * std.mean(axis=0))


def test_covariance_is_symmetric_positive_and_in_the_axes_units(setup):
    spec, ax, model = setup
    img = syn.to_sensor(syn.shifted_windows(spec, np.array([[0.4, 0.7]]), W), seed=9)[0]
    loc = model.locate(img)
    cov = loc.covariance
    assert cov.shape == (2, 2)
    np.testing.assert_allclose(cov, cov.T, rtol=1e-12, atol=0)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the same model in units ten times smaller: std ten times larger
    scaled = eigenspace.from_basis(
        axes=[10 * ax, 10 * ax],
        image_shape=model.image_shape,
        mean=model.mean,
        eigenvectors=model.eigenvectors_flat,
        eigenvalues=model.eigenvalues,
        total_variance=model.total_variance,
        projections=model.grid_points,
    )
    loc10 = scaled.locate(img)
    np.testing.assert_allclose(loc10.std, 10 * loc.std, rtol=1e-3)
    # without refinement too, and through the robust locate
    assert model.locate(img, refine=False).covariance.shape == (2, 2)
    assert model.locate_robust(img).location.covariance.shape == (2, 2)


def test_manifold_jacobian_is_the_derivative_of_the_manifold(setup):
    _, _, model = setup
    q = np.array([0.37, -1.21])
    j = model.manifold_jacobian(q)
    assert j.shape == (model.dims, 2)
    h = 1e-5
    for a in range(2):
        dq = np.zeros(2)
        dq[a] = h
        fd = (model.manifold_value(q + dq) - model.manifold_value(q - dq)) / (2 * h)
        np.testing.assert_allclose(j[:, a], fd, rtol=1e-5, atol=1e-9)
    with pytest.raises(eigenspace.EigenspaceError, match="finite"):
        model.manifold_jacobian([np.nan, 0.0])
    with pytest.raises(eigenspace.EigenspaceError, match="2 finite"):
        model.manifold_jacobian([0.0])


def test_gauss_newton_covariance_formula_and_degenerate_cases():
    jtj = np.array([[4.0, 1.0], [1.0, 2.0]])
    cov = gauss_newton_covariance(jtj, distance=0.3, dims=11, floor_variance=1.0)
    np.testing.assert_allclose(cov, 0.09 / 9 * np.linalg.inv(jtj))
    # K = m: no residual direction, the noise floor
    np.testing.assert_allclose(
        gauss_newton_covariance(jtj, 0.3, dims=2, floor_variance=0.5), 0.5 * np.linalg.inv(jtj)
    )
    # a direction the window cannot see
    assert np.all(np.isinf(gauss_newton_covariance(np.zeros((2, 2)), 0.3, 11, 1.0)))
