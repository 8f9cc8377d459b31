"""eigenspace.from_basis: a model from an eigenspace computed elsewhere, and the state dictionary."""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import io as eio
from eigenspace import synthetic as syn
from eigenspace.normalize import normalize

PF = eigenspace.Prefilter("gaussian", 0.7)


@pytest.fixture(scope="module")
def data():
    spec = syn.texture_spectrum(64, seed=4, blur_px=1.5)
    ax = np.linspace(-3.0, 3.0, 9)
    ay = np.linspace(-2.0, 2.0, 7)
    imgs = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ay), 32), seed=0)
    rng = np.random.default_rng(5)
    q = np.column_stack([rng.uniform(-3, 3, 20), rng.uniform(-2, 2, 20)])
    test = syn.to_sensor(syn.shifted_windows(spec, q, 32), seed=1)
    return imgs, [ax, ay], test, q


def _svd_basis(imgs: np.ndarray, k: int) -> dict:
    """An eigenspace computed independently of eigenspace.pca (what an out-of-core PCA hands over)."""
    x = normalize(np.asarray(imgs, dtype=np.float64), PF)
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    e = vt[:k]
    # the sign of an eigenvector is arbitrary: the model must not care
    e[1] *= -1.0
    return {
        "mean": mean,
        "eigenvectors": e,
        "eigenvalues": s[:k] ** 2,
        "total_variance": float(np.sum(s**2)),
        "projections": (x - mean) @ e.T,
    }


def test_from_basis_locates_like_fit(data):
    imgs, axes, test, q = data
    fitted = eigenspace.fit(imgs, axes, dims=8, prefilter=PF, pca_method="gram")
    built = eigenspace.from_basis(
        axes=axes, image_shape=(32, 32), prefilter=PF, **_svd_basis(imgs, 8)
    )
    assert built.dims == 8 and built.grid_shape == (9, 7)
    assert built.threshold == pytest.approx(fitted.threshold, rel=1e-6)
    err_fit = np.array([fitted.locate(im).q for im in test]) - q
    err_built = np.array([built.locate(im).q for im in test]) - q
    np.testing.assert_allclose(err_built, err_fit, atol=1e-6)
    assert np.abs(err_built).max() < 0.05


def test_from_basis_of_a_fitted_model_is_the_same_model(data, tmp_path):
    imgs, axes, test, _ = data
    fitted = eigenspace.fit(imgs, axes, dims=6, prefilter=PF)
    st = fitted.state()
    built = eigenspace.from_basis(
        axes=axes,
        image_shape=fitted.image_shape,
        prefilter=PF,
        mean=st["mean"],
        eigenvectors=st["eigenvectors"],
        eigenvalues=st["eigenvalues"],
        total_variance=st["total_variance"],
        projections=st["grid_points"],
        residual_rms=st["residual_rms"],
        block_points=st["block_points"],
    )
    loaded = eigenspace.load(built.save(tmp_path / "b.npz"))
    for im in test[:5]:
        a, b, c = fitted.locate(im), built.locate(im), loaded.locate(im)
        assert np.array_equal(a.q, b.q) and np.array_equal(b.q, c.q)
        ra, rb = fitted.locate_robust(im), built.locate_robust(im)
        assert np.array_equal(ra.q, rb.q)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"eigenvectors": "double"}, "orthonormal"),
        ({"eigenvectors": "short"}, r"shape \(K, 1024\)"),
        ({"eigenvalues": "increasing"}, "non-increasing"),
        ({"projections": "short"}, "projections must have shape"),
        ({"projections": "nan"}, "NaN"),
        ({"mean": "short"}, r"mean must have shape \(1024,\)"),
        ({"total_variance": "small"}, "total_variance"),
    ],
)
def test_from_basis_refuses_an_inconsistent_basis(data, change, match):
    imgs, axes, _, _ = data
    b = _svd_basis(imgs, 6)
    what = next(iter(change.values()))
    key = next(iter(change))
    if what == "double":
        b[key] = 2.0 * b[key]
    elif what == "short":
        b[key] = b[key][..., :-1] if key != "projections" else b[key][:-1]
    elif what == "increasing":
        b[key] = b[key][::-1].copy()
    elif what == "nan":
        b[key] = b[key].copy()
        b[key][3, 2] = np.nan
    elif what == "small":
        b[key] = 0.5 * float(np.sum(b["eigenvalues"]))
    with pytest.raises(eigenspace.EigenspaceError, match=match):
        eigenspace.from_basis(axes=axes, image_shape=(32, 32), prefilter=PF, **b)


def test_state_dictionary_round_trips_through_io(data, tmp_path):
    imgs, axes, test, _ = data
    model = eigenspace.fit(imgs, axes, dims=6)
    path = eio.write_state(model.state(), tmp_path / "s.npz")
    state = eio.read_state(path)
    assert set(state) == set(model.state())
    again = eigenspace.EigenspaceModel.from_state(state)
    assert np.array_equal(again.locate(test[0]).q, model.locate(test[0]).q)
