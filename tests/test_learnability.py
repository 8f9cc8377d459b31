"""The learnability report: the Cramer-Rao bound of q against measured errors, and refusals."""

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.learnability import learnability

SIGMA = 6.0  # grey levels of sensor noise in the synthetic case


def _white(x: np.ndarray) -> np.ndarray:
    return np.full(x.shape, SIGMA**2)


@pytest.fixture(scope="module")
def textured():
    spec = syn.texture_spectrum(256, seed=1, blur_px=3.0)
    ax = np.linspace(-2.0, 2.0, 17)  # px
    clean = syn.shifted_windows(spec, syn.grid(ax, ax), 48)
    return spec, ax, clean


def test_bound_from_noisy_learning_images_equals_the_noiseless_one(textured):
    _, ax, clean = textured
    noisy = clean + np.random.default_rng(0).normal(0, SIGMA, clean.shape)
    exact = learnability(clean, (ax, ax), _white, dofs=("x", "y"), noisy=False)
    est = learnability(noisy, (ax, ax), _white, dofs=("x", "y"))
    np.testing.assert_allclose(est.predicted_std, exact.predicted_std, rtol=0.1)
    # without removing the learning images' own noise the bound would be far too optimistic
    naive = learnability(noisy, (ax, ax), _white, dofs=("x", "y"), noisy=False)
    assert np.all(naive.predicted_std < 0.75 * exact.predicted_std)


def test_bound_matches_the_measured_error_std_of_the_eigenspace_estimate(textured):
    spec, ax, clean = textured
    rep = learnability(clean, (ax, ax), _white, dofs=("x", "y"), noisy=False)
    model = eigenspace.fit(clean, (ax, ax), dims=8, order=2)
    rng = np.random.default_rng(5)
    q = rng.uniform(-1.5, 1.5, (300, 2))
    test = syn.shifted_windows(spec, q, 48) + rng.normal(0, SIGMA, (300, 48, 48))
    err = np.array([model.locate(t).q for t in test]) - q
    ratio = err.std(axis=0) / rep.predicted_std
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    assert rep.weak_dofs == () and np.isfinite(rep.condition)


def test_a_one_dimensional_texture_names_the_unseen_dof(textured):
    # vertical stripes: a shift along y (rows) changes nothing
    ax = np.linspace(-2.0, 2.0, 9)
    cols = np.cos(2 * np.pi * (np.arange(48)[None, :] - ax[:, None]) / 12.0)  # (9, 48)
    imgs = np.array([[128 + 40 * np.tile(c, (48, 1)) for _ in ax] for c in cols])
    noisy = imgs.reshape(-1, 48, 48) + np.random.default_rng(1).normal(0, SIGMA, (81, 48, 48))
    rep = learnability(noisy, (ax, ax), _white, dofs=("x", "y"), units=("px", "px"))
    assert rep.weak_dofs == ("y",)
    assert np.isfinite(rep.predicted_std[0]) and rep.predicted_std[0] < 0.1
    assert abs(rep.weakest_direction[1]) > 0.99
    js = rep.to_dict()
    assert js["units"] == {"x": "px", "y": "px"} and js["weak_dofs"] == ["y"]
    assert js["predicted_std"]["y"] is None or js["predicted_std"]["y"] > 0.25
    assert "y" in rep.describe()


def test_bad_input_is_named():
    ax = np.linspace(-1, 1, 5)
    with pytest.raises(ValueError, match="M = 25"):
        learnability(np.zeros((24, 8, 8)), (ax, ax), _white, dofs=("x", "y"))
    with pytest.raises(ValueError, match="at least 3"):
        learnability(np.zeros((10, 8, 8)), (ax, np.array([0.0, 1.0])), _white, dofs=("x", "y"))
    with pytest.raises(ValueError, match="dof names"):
        learnability(np.zeros((25, 8, 8)), (ax, ax), _white, dofs=("x",))
