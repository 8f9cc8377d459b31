"""eigenspace: recover known displacements from synthetic ground truth.

Translation windows come from an exact Fourier shift of a band-limited
periodic texture; rotation windows from a 4x supersampled, area-averaged
warp.  All images are quantised to 8 bits with Gaussian noise (sigma = 2
grey levels), like the camera.
"""

from __future__ import annotations

import json
import pickle
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import NdBSpline

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.manifold import SplineManifold

NOISE = 2.0


@pytest.fixture(scope="module")
def spectrum() -> np.ndarray:
    return syn.texture_spectrum(128, seed=3, blur_px=1.5)


@pytest.fixture(scope="module")
def model_2d(spectrum):
    """2 DOF: x, y over +-5 px on an 11 x 11 grid (1 px step), 64 x 64 window."""
    ax = np.linspace(-5.0, 5.0, 11)
    imgs = syn.to_sensor(
        syn.shifted_windows(spectrum, syn.grid(ax, ax), 64), noise_sigma=NOISE, seed=1
    )
    return eigenspace.fit(imgs, [ax, ax], dims=12, density=101), imgs


@pytest.fixture(scope="module")
def tests_2d(spectrum):
    rng = np.random.default_rng(11)
    q = rng.uniform(-5.0, 5.0, (40, 2))
    imgs = syn.to_sensor(syn.shifted_windows(spectrum, q, 64), noise_sigma=NOISE, seed=2)
    return q, imgs


def test_1dof_recovers_subpixel_shift(spectrum):
    ax = np.linspace(-6.0, 6.0, 13)
    learn = np.column_stack([ax, np.zeros_like(ax)])
    model = eigenspace.fit(
        syn.to_sensor(syn.shifted_windows(spectrum, learn, 64), seed=4), [ax], dims=8
    )
    q_true = np.random.default_rng(0).uniform(-6, 6, 25)
    test = syn.to_sensor(
        syn.shifted_windows(spectrum, np.column_stack([q_true, 0 * q_true]), 64), seed=5
    )
    err = np.array([model.locate(img).q[0] for img in test]) - q_true
    assert model.locate(test[0]).q.shape == (1,)
    assert np.max(np.abs(err)) < 0.05, err


def test_2dof_recovers_subpixel_shift(model_2d, tests_2d):
    model, _ = model_2d
    q, imgs = tests_2d
    res = [model.locate(img) for img in imgs]
    err = np.linalg.norm(np.array([r.q for r in res]) - q, axis=1)
    err_dense = np.linalg.norm(np.array([r.q_nearest for r in res]) - q, axis=1)
    assert all(r.in_range for r in res)
    assert err.mean() < 0.02 and err.max() < 0.08, (err.mean(), err.max())
    # Refinement beats the dense lookup (101 samples over 10 px: 0.1 px spacing).
    assert err.mean() < 0.5 * err_dense.mean()
    assert all(r.distance <= r.distance_nearest for r in res)


def test_3dof_recovers_translation_and_rotation():
    tex = syn.texture(128, seed=7, blur_px=1.5)
    axy = np.linspace(-4.0, 4.0, 5)
    ath = np.linspace(-6.0, 6.0, 5)
    imgs = syn.to_sensor(syn.warped_windows(tex, syn.grid(axy, axy, ath), 40), seed=8)
    model = eigenspace.fit(imgs, [axy, axy, ath], dims=10, density=33)
    rng = np.random.default_rng(1)
    q = np.column_stack([rng.uniform(-4, 4, (15, 2)), rng.uniform(-6, 6, 15)])
    test = syn.to_sensor(syn.warped_windows(tex, q, 40), seed=9)
    est = np.array([model.locate(img).q for img in test])
    err_xy = np.linalg.norm(est[:, :2] - q[:, :2], axis=1)
    err_th = np.abs(est[:, 2] - q[:, 2])
    assert err_xy.mean() < 0.15 and err_th.mean() < 0.25, (err_xy.mean(), err_th.mean())


def test_eigenvectors_orthonormal_and_eigenvalues_decreasing(model_2d):
    model, imgs = model_2d
    e = model.eigenvectors.reshape(model.dims, -1)
    np.testing.assert_allclose(e @ e.T, np.eye(model.dims), atol=1e-10)
    assert np.all(np.diff(model.eigenvalues) < 0)
    assert model.eigenvectors.shape == (model.dims, 64, 64)
    assert model.mean_image.shape == (64, 64)
    ev = model.explained_variance
    assert np.all(ev > 0) and ev.sum() < 1.0
    # Same eigenvalues as a plain SVD of the centred, normalised image set (eq. 4-10).
    x = imgs.reshape(len(imgs), -1).astype(float)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    np.testing.assert_allclose(model.eigenvalues, s[: model.dims] ** 2, rtol=1e-9)


def test_eq13_eigenspace_distance_approximates_image_distance(model_2d):
    model, imgs = model_2d
    x = imgs.reshape(len(imgs), -1).astype(float)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    f = model.project_many(imgs)
    rng = np.random.default_rng(0)
    r, s = rng.integers(0, len(imgs), (2, 200))
    keep = r != s
    d_img = np.sum((x[r] - x[s]) ** 2, axis=1)[keep]
    d_eig = np.sum((f[r] - f[s]) ** 2, axis=1)[keep]
    assert np.all(d_eig <= d_img + 1e-12)  # a projection never lengthens a vector
    captured = model.explained_variance.sum()
    assert np.median(d_eig / d_img) > captured - 0.1, (np.median(d_eig / d_img), captured)


def test_grid_projections_match_project(model_2d):
    model, imgs = model_2d
    np.testing.assert_allclose(model.project_many(imgs), model.grid_points, atol=1e-12)
    np.testing.assert_allclose(model.project(imgs[5]), model.grid_points[5], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(0.05, 20.0), idx=st.integers(0, 39))
def test_brightness_invariance(model_2d, tests_2d, scale, idx):
    model, _ = model_2d
    img = tests_2d[1][idx].astype(float)
    q = model.locate(img).q
    np.testing.assert_allclose(model.locate(img * scale).q, q, atol=1e-7)


def test_brightness_half_and_double_exact(model_2d, tests_2d):
    model, _ = model_2d
    img = tests_2d[1][0].astype(float)
    q = model.locate(img).q
    assert np.array_equal(model.locate(0.5 * img).q, q)
    assert np.array_equal(model.locate(2.0 * img).q, q)


def test_exhaustive_reference_agrees_with_index(model_2d, tests_2d):
    model, _ = model_2d
    rng = np.random.default_rng(3)
    for img in tests_2d[1][:20]:
        for search in ("index", "auto"):
            a = model.locate(img, refine=False, search=search)
            b = model.locate(img, refine=False, search="exhaustive")
            assert np.array_equal(a.q, b.q)
            assert a.distance == pytest.approx(b.distance, abs=1e-12)
    # Also for points off the manifold (the KD-tree; the default window search looks
    # near the nearest learning projection only, see eigenspace.fastlocate).
    for _ in range(50):
        f = rng.normal(0, 0.05, model.dims)
        a = model.locate_point(f, refine=False, search="index")
        b = model.locate_point(f, refine=False, search="exhaustive")
        assert a.distance == pytest.approx(b.distance, rel=1e-9, abs=1e-12)


def test_refinement_converges_to_grid_points(model_2d):
    model, imgs = model_2d
    for j in (0, 17, 60, 120):
        res = model.locate(imgs[j])
        np.testing.assert_allclose(res.q, syn.grid(*model.axes)[j], atol=1e-6)
        assert res.distance < 1e-7


def test_out_of_range_detection(spectrum, model_2d):
    model, _ = model_2d
    beyond = syn.to_sensor(
        syn.shifted_windows(spectrum, np.array([[7.5, 0.0], [0.0, -8.0], [9.0, 9.0]]), 64)
    )
    for img in beyond:
        res = model.locate(img)
        assert not res.in_range, res
        assert np.all(res.q >= -5) and np.all(res.q <= 5)
    other = syn.to_sensor(
        syn.shifted_windows(syn.texture_spectrum(128, seed=99), np.zeros((1, 2)), 64)
    )
    res = model.locate(other[0])
    assert not res.in_range and res.distance > model.threshold
    assert model.threshold_source.startswith("calibrated")


def test_threshold_override(model_2d, tests_2d):
    model, _ = model_2d
    strict = model.replace(threshold=1e-9)
    assert strict.threshold_source == "override"
    assert not strict.locate(tests_2d[1][0]).in_range
    assert model.locate(tests_2d[1][0]).in_range


def test_locate_result_is_frozen_and_has_point(model_2d, tests_2d):
    model, _ = model_2d
    res = model.locate(tests_2d[1][0])
    assert res.point.shape == (model.dims,) and res.q.shape == (2,)
    with pytest.raises(AttributeError):
        res.q = np.zeros(2)  # type: ignore[misc]


def test_reconstruct(model_2d):
    model, imgs = model_2d
    img = imgs[30].astype(float)
    rec = model.reconstruct(img)
    assert rec.shape == (64, 64)
    # The residual is the part of i_hat - c orthogonal to the eigenspace (Pythagoras).
    norm = np.linalg.norm(img)
    centred = img.ravel() / norm - model.mean
    f = model.project(img)
    expected = np.sqrt(centred @ centred - f @ f) * norm
    assert np.linalg.norm(rec - img) == pytest.approx(expected, rel=1e-6)
    assert np.linalg.norm(rec - img) < 0.5 * np.linalg.norm(model.mean_image * norm - img)
    unit = model.reconstruct(model.grid_points[30])
    np.testing.assert_allclose(unit * np.linalg.norm(img), rec, atol=1e-9)


def test_pickle_and_threads_give_identical_results(model_2d, tests_2d):
    model, _ = model_2d
    clone = pickle.loads(pickle.dumps(model))
    # compact: the eigenspace, the grid projections and the block projections (for the
    # robust projection), never the dense manifold or the index
    assert model.block_points is not None
    extra = model.block_points.nbytes + model.residual_rms.nbytes
    assert len(pickle.dumps(model)) < 2 * (model.mean.nbytes * (model.dims + 2)) + extra
    imgs = tests_2d[1][:16]
    expected = [model.locate(i) for i in imgs]
    assert all(np.array_equal(a.q, clone.locate(i).q) for a, i in zip(expected, imgs, strict=True))
    results: dict[int, list] = {}

    def work(k: int) -> None:
        results[k] = [model.locate(i).q for i in imgs for _ in range(3)][::3]

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(4):
        assert all(np.array_equal(a.q, b) for a, b in zip(expected, results[k], strict=True))


def test_prefilter_applied_identically(spectrum):
    ax = np.linspace(-3.0, 3.0, 7)
    imgs = syn.to_sensor(syn.shifted_windows(spectrum, syn.grid(ax, ax), 48), seed=3)
    model = eigenspace.fit(
        imgs, [ax, ax], dims=8, density=41, prefilter={"kind": "highpass", "sigma_px": 4.0}
    )
    assert model.prefilter == eigenspace.Prefilter("highpass", 4.0)
    np.testing.assert_allclose(model.project_many(imgs), model.grid_points, atol=1e-12)
    q = np.array([[1.3, -2.2]])
    res = model.locate(syn.to_sensor(syn.shifted_windows(spectrum, q, 48), seed=4)[0])
    assert np.linalg.norm(res.q - q[0]) < 0.08
    # Highpass removes a brightness offset almost entirely.
    res2 = model.locate(syn.to_sensor(syn.shifted_windows(spectrum, q, 48, mean=100.0), seed=4)[0])
    assert np.linalg.norm(res2.q - q[0]) < 0.08


def test_randomized_pca_matches_gram():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((300, 400)) @ np.diag(np.exp(-np.arange(400) / 10.0)) + 5.0
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    from eigenspace.pca import pca

    a = pca(x, 8, method="gram")
    b = pca(x, 8, method="randomized")
    np.testing.assert_allclose(b.eigenvalues, a.eigenvalues, rtol=1e-4)
    overlap = np.abs(np.sum(a.eigenvectors * b.eigenvectors, axis=1))
    assert np.all(overlap > 0.999), overlap
    assert b.eigenvectors.dtype == np.float32


def test_large_m_uses_randomized_float32():
    # 10^4 images: 1 DOF sweep of a 12 x 12 window; "auto" switches to float32 randomized.
    spec = syn.texture_spectrum(32, seed=5, blur_px=2.0)
    ax = np.linspace(-4.0, 4.0, 10_000)
    f = np.fft.fftfreq(32)
    # Fourier shift along x only: the phase is separable, so shift the row DFT.
    rows = np.fft.ifft(spec, axis=0)[10:22]  # (12, 32): 12 rows, still in x-frequency
    phase = np.exp(-2j * np.pi * f[None, :] * ax[:, None])  # (M, 32)
    shifted = np.real(np.fft.ifft(rows[None] * phase[:, None, :], axis=2))[:, :, 10:22]
    imgs = 128.0 + 40.0 * shifted / shifted.std()
    model = eigenspace.fit(imgs, [ax], dims=6, density=2001)
    assert model._eigenvectors.dtype == np.float32
    res = model.locate(imgs[4321])
    assert abs(res.q[0] - ax[4321]) < 1e-3


@settings(max_examples=30, deadline=None)
@given(
    m=st.integers(1, 3),
    order=st.integers(1, 3),
    seed=st.integers(0, 1000),
    u=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
)
def test_spline_jet_matches_scipy(m, order, seed, u):
    rng = np.random.default_rng(seed)
    axes = [np.cumsum(rng.uniform(0.5, 1.5, 4 + a)) for a in range(m)]
    vals = rng.standard_normal((*(len(a) for a in axes), 3))
    spl = SplineManifold.interpolate(axes, vals, order)
    grid = syn.grid(*axes)
    np.testing.assert_allclose(spl.evaluate(grid), vals.reshape(-1, 3), atol=1e-10)
    q = np.array([a[0] + ui * (a[-1] - a[0]) for a, ui in zip(axes, u, strict=False)])
    jet = spl.jet(q)
    ref = NdBSpline(spl.knots, spl.coefficients, order)
    np.testing.assert_allclose(jet[0], ref(q[None])[0], atol=1e-10)
    for a in range(m):
        nu = np.eye(m, dtype=int)[a]
        np.testing.assert_allclose(jet[1 + a], ref(q[None], nu=nu)[0], atol=1e-9)


def test_4dof_grid():
    """m = 4: translation, rotation and a blend between two textures."""
    tex_a, tex_b = syn.texture(64, seed=1, blur_px=1.5), syn.texture(64, seed=2, blur_px=1.5)
    axy = np.linspace(-2.0, 2.0, 4)
    ath = np.linspace(-4.0, 4.0, 4)
    amix = np.linspace(0.0, 1.0, 4)

    def render(q: np.ndarray) -> np.ndarray:
        a = syn.warped_windows(tex_a, q[:, :3], 24, supersample=2)
        b = syn.warped_windows(tex_b, q[:, :3], 24, supersample=2)
        w = q[:, 3, None, None]
        return (1 - w) * a + w * b

    model = eigenspace.fit(render(syn.grid(axy, axy, ath, amix)), [axy, axy, ath, amix], dims=12)
    assert model.manifold_q.shape == (eigenspace.default_density(4) ** 4, 4)
    q = np.array([[0.4, -0.9, 1.5, 0.35], [-1.2, 1.1, -2.5, 0.8]])
    est = np.array([model.locate(img).q for img in render(q)])
    step = np.array([axy[1] - axy[0], axy[1] - axy[0], ath[1] - ath[0], amix[1] - amix[0]])
    # Within a tenth of a learning step on every axis (no noise; 4^4 coarse grid).
    assert np.all(np.abs(est - q) < 0.1 * step), (est - q) / step


def test_axis_units_do_not_matter(model_2d, tests_2d):
    """Axes in metres (1 px = 0.1 mm) give the same answer, scaled."""
    model, imgs = model_2d
    scale = 1e-4
    metric = eigenspace.fit(
        imgs, [a * scale for a in model.axes], dims=model.dims, density=model.density
    )
    assert metric.threshold == pytest.approx(model.threshold, rel=1e-12)
    for img in tests_2d[1][:10]:
        a, b = model.locate(img), metric.locate(img)
        np.testing.assert_allclose(b.q, a.q * scale, rtol=0, atol=1e-6 * scale)
        assert a.in_range == b.in_range


def test_bench_runs_and_reports_targets(capsys):
    import argparse

    from eigenspace import bench

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert (
        bench.run(parser.parse_args(["--case", "2dof", "--trials", "4", "--calls", "5", "--json"]))
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    figures = {t["figure"] for t in out["targets"]}
    assert figures == {"mean_err_px", "max_err_px", "locate_ms"}
    assert out["2dof"]["mean_err_px"] < 0.05
    # measured in the case's own process: more than the bare imports (a 21 x 21 set of
    # 128 px images and a 251^2 manifold are tens of MB)
    assert out["2dof"]["peak_rss_mb"] > out["2dof"]["baseline_rss_mb"] + 20
    assert bench.run(parser.parse_args(["--trials", "0"])) == 2


@settings(max_examples=20, deadline=None)
@given(
    m=st.integers(8, 40), n=st.integers(20, 60), k=st.integers(1, 6), seed=st.integers(0, 10_000)
)
def test_pca_properties(m, n, k, seed):
    from eigenspace.pca import pca

    k = min(k, m - 2)
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((m, n)) + 3.0
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    es = pca(x, k, method="gram")
    np.testing.assert_allclose(es.eigenvectors @ es.eigenvectors.T, np.eye(k), atol=1e-9)
    assert np.all(np.diff(es.eigenvalues) <= 1e-12)
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    np.testing.assert_allclose(es.eigenvalues, s[:k] ** 2, rtol=1e-8)
    assert es.total_variance == pytest.approx(float(np.sum(s**2)), rel=1e-10)
