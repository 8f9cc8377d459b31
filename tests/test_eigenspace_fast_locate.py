"""The locate hot path of grid models (eigenspace.fastlocate): the same answers as the
reference search and refinement, for 1, 2 and 3 DOF, in range and beyond it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.fastrefine import FastRefiner, QuadraticJet
from eigenspace.search import nearest_exhaustive, refine

V1_MODEL = Path(__file__).with_name("test_eigenspace_v1_model.npz")


@pytest.fixture(scope="module")
def model_2d():
    spec = syn.texture_spectrum(128, seed=11, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 9)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 40), seed=12)
    model = eigenspace.fit(
        learn, [ax, ax], dims=8, density=81, prefilter={"kind": "gaussian", "sigma_px": 1.0}
    )
    # in range, and up to 1.5 half ranges beyond it (the out-of-range trials of the benches)
    q = np.random.default_rng(13).uniform(-6.0, 6.0, (40, 2))
    return model, q, syn.to_sensor(syn.shifted_windows(spec, q, 40), seed=14)


@pytest.fixture(scope="module")
def model_3d():
    tex = syn.texture(128, seed=21, blur_px=1.5)
    axy, ath = np.linspace(-2.0, 2.0, 5), np.linspace(-8.0, 8.0, 5)
    learn = syn.to_sensor(
        syn.warped_windows(tex, syn.grid(axy, axy, ath), 24, supersample=2), seed=22
    )
    model = eigenspace.fit(learn, [axy, axy, ath], dims=8, density=21)
    rng = np.random.default_rng(23)
    q = rng.uniform(-1.0, 1.0, (30, 3)) * np.array([2.6, 2.6, 10.0])
    return model, q, syn.to_sensor(syn.warped_windows(tex, q, 24, supersample=2), seed=24)


@pytest.mark.parametrize("which", ["model_2d", "model_3d"])
def test_grid_search_finds_the_exhaustive_nearest_dense_point(which, request):
    model, _, test = request.getfixturevalue(which)
    for img in test:
        f = model.project(img)
        i_ref, d_ref = nearest_exhaustive(model.manifold_points, f)
        i, d = model._hot.grid.nearest(f)
        assert i == i_ref
        assert d == pytest.approx(d_ref, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("which", ["model_2d", "model_3d"])
def test_fast_refiner_is_refine(which, request):
    model, _, test = request.getfixturevalue(which)
    fr = FastRefiner(model.manifold, model.learning_step, model.box_tolerance)
    shortcut = handed_over = 0
    for img in test:
        f = model.project(img)
        i, _ = nearest_exhaustive(model.manifold_points, f)
        # from the nearest dense sample (the common case) and from half a learning
        # step away (refine's iterations, handed over)
        for q0 in (model.manifold_q[i], model.manifold_q[i] + 0.5 * model.learning_step):
            ref = refine(model.manifold, f, q0, step=model.learning_step,
                         box_tolerance=model.box_tolerance)  # fmt: skip
            got = fr.refine(f, q0)
            np.testing.assert_allclose(got.q, ref.q, rtol=0, atol=1e-12)
            assert got.distance == pytest.approx(ref.distance, rel=1e-9, abs=1e-14)
            assert (got.outside, got.iterations) == (ref.outside, ref.iterations)
            np.testing.assert_allclose(got.jtj, ref.jtj, rtol=1e-12, atol=1e-14)
            shortcut += got.iterations == 1
            handed_over += got.iterations > 1
    assert shortcut > 0 and handed_over > 0  # both paths were compared


@pytest.mark.parametrize("which", ["model_2d", "model_3d"])
def test_quadratic_jet_is_the_spline_jet(which, request):
    model = request.getfixturevalue(which)[0]
    jet = QuadraticJet(model.manifold.knots, model.manifold.coefficients)
    rng = np.random.default_rng(3)
    lo, hi = model.manifold.lower, model.manifold.upper
    for q in [lo, hi, *rng.uniform(lo, hi, (20, lo.size))]:
        np.testing.assert_allclose(jet.jet(q.tolist()), model.manifold.jet(q), atol=1e-12)
        np.testing.assert_allclose(jet.value(q.tolist()), model.manifold.value(q), atol=1e-12)


def test_quadratic_jet_one_dof():
    spec = syn.texture_spectrum(128, seed=2, blur_px=1.5)
    ax = np.linspace(-5.0, 5.0, 11)
    learn = syn.to_sensor(syn.shifted_windows(spec, np.column_stack([ax, 0 * ax]), 32), seed=3)
    model = eigenspace.fit(learn, [ax], dims=5)
    jet = QuadraticJet(model.manifold.knots, model.manifold.coefficients)
    for q in np.linspace(-5.0, 5.0, 23):
        np.testing.assert_allclose(jet.jet([q]), model.manifold.jet([q]), atol=1e-12)


def _reference(model, f, residual):
    """eq. (15) the reference way: exhaustive nearest dense point, then search.refine."""
    i, _ = nearest_exhaustive(model.manifold_points, f)
    res = refine(model.manifold, f, model.manifold_q[i], step=model.learning_step,
                 box_tolerance=model.box_tolerance)  # fmt: skip
    in_range = (
        res.distance <= model.threshold
        and not res.outside
        and model.edge_ok(res.q, res.distance)
        and model._residual_ok(residual)
    )
    return i, res, in_range


@pytest.mark.parametrize("which", ["model_2d", "model_3d"])
@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_default_locate_is_the_reference_locate(which, precision, request):
    model, q, test = request.getfixturevalue(which)
    fresh = eigenspace.EigenspaceModel(**model.state())
    searches = set()
    inside = 0
    for n, (img, qt) in enumerate(zip(test, q, strict=True)):
        b = fresh.locate(img, precision=precision)
        i, ref, in_range = _reference(model, b.point, b.feature_residual)
        # the step table is float32: its Gauss-Newton step (< 0.05 learning steps) is
        # the reference's to ~1e-7 relative
        np.testing.assert_allclose(b.q, ref.q, rtol=0, atol=1e-7 * model.learning_step.min())
        np.testing.assert_array_equal(b.q_nearest, model.manifold_q[i])
        assert b.distance == pytest.approx(ref.distance, rel=1e-6, abs=1e-12)
        assert (b.in_range, b.iterations) == (in_range, ref.iterations)
        cov_a = model.covariance_at(ref.q, ref.distance) if ref.jtj is None else None
        if cov_a is None:
            from eigenspace.uncertainty import gauss_newton_covariance

            cov_a = gauss_newton_covariance(
                ref.jtj, ref.distance, model.dims, model._floor_variance, model.covariance_scale
            )
        np.testing.assert_allclose(b.covariance, cov_a, rtol=1e-5, atol=1e-5 * cov_a.max())
        if n > 0:
            searches.add(fresh._hot.auto())
        if np.all(np.abs(qt) <= model.manifold.upper):
            inside += 1
            assert b.in_range and np.linalg.norm(b.q - qt) < 0.1 * model.learning_step.min()
    assert inside >= 10
    assert searches == {"grid"}  # the window search agrees on these models


def test_version_1_model_file_locates_as_with_the_kdtree():
    model = eigenspace.load(V1_MODEL)
    rng = np.random.default_rng(0)
    lo, hi = model.manifold.lower, model.manifold.upper
    for q in rng.uniform(lo, hi, (10, lo.size)):
        f = model.manifold_value(q) + rng.normal(0.0, 1e-3, model.dims)
        a = model.locate_point(f, search="index")
        b = model.locate_point(f)
        np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-7 * model.learning_step.min())
        assert b.in_range == a.in_range


def test_grid_search_refuses_scattered_models():
    rng = np.random.default_rng(1)
    poses = rng.uniform(-1.0, 1.0, (40, 2))
    spec = syn.texture_spectrum(64, seed=1, blur_px=1.5)
    model = eigenspace.fit(syn.shifted_windows(spec, 3.0 * poses, 16), poses=poses, dims=4)
    with pytest.raises(eigenspace.EigenspaceError, match="grid model"):
        model.locate_point(model.grid_points[0], search="grid")
    # auto is the KD-tree there
    a, b = (
        model.locate_point(model.grid_points[3]),
        model.locate_point(model.grid_points[3], search="index"),
    )
    np.testing.assert_array_equal(a.q, b.q)
    with pytest.raises(eigenspace.EigenspaceError, match="search must be one of"):
        model.locate_point(model.grid_points[0], search="tree")  # type: ignore[arg-type]


@pytest.mark.parametrize("which", ["model_2d", "model_3d"])
def test_step_table_is_the_pseudo_inverse_of_the_jacobian(which, request):
    from eigenspace.fastrefine import dense_pseudo_inverses

    model = request.getfixturevalue(which)[0]
    table = dense_pseudo_inverses(model.manifold, model.density)
    assert table.shape == (model.manifold_points.shape[0], model.m, model.dims)
    for i in np.random.default_rng(4).integers(0, table.shape[0], 25):
        j = model.manifold_jacobian(model.manifold_q[i])  # (K, m)
        np.testing.assert_allclose(table[i], np.linalg.pinv(j), rtol=1e-5, atol=1e-6)


def test_window_search_is_refused_where_it_misses(model_2d):
    model = model_2d[0]
    gs = model._hot.grid
    assert gs.agrees(model._index, model.manifold, model.threshold)
    # views far from the manifold (ten times its extent): their nearest dense point
    # is anywhere, and the window of the nearest learning projection misses some
    extent = float(np.ptp(model.manifold_points, axis=0).max())
    assert not gs.agrees(model._index, model.manifold, 10.0 * extent)
