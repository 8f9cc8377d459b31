"""The fast locate path the peers benchmark times: float32 prefilter and projection,
one-step refinement, and the shared one-thread BLAS limiter."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from threadpoolctl import threadpool_info

import eigenspace
from app.peers.timing import single_threaded
from eigenspace import synthetic as syn
from eigenspace.normalize import Prefilter
from eigenspace.search import refine
from eigenspace.threads import blas_threads


@pytest.fixture(scope="module")
def prefiltered():
    spec = syn.texture_spectrum(128, seed=5, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 11)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 48), seed=6)
    model = eigenspace.fit(
        learn, [ax, ax], dims=10, density=101, prefilter={"kind": "gaussian", "sigma_px": 1.0}
    )
    q = np.random.default_rng(7).uniform(-4.0, 4.0, (30, 2))
    test = syn.to_sensor(syn.shifted_windows(spec, q, 48), seed=8)
    return model, q, test


@pytest.mark.parametrize("shape", [(48, 48), (17, 33), (5, 3)])
@pytest.mark.parametrize("kind", ["gaussian", "highpass"])
@pytest.mark.parametrize("sigma", [0.6, 1.0, 2.3])
def test_float32_prefilter_matches_gaussian_filter(shape, kind, sigma):
    img = np.random.default_rng(1).integers(0, 256, shape).astype(np.uint8)
    ref = ndimage.gaussian_filter(img.astype(float), sigma, mode="nearest")
    if kind == "highpass":
        ref = img - ref
    pf = Prefilter(kind, sigma)
    got32 = pf.apply_one(img, np.float32)
    assert got32.dtype == np.float32 and got32.shape == shape
    np.testing.assert_allclose(got32, ref, atol=1e-4 * 255)
    np.testing.assert_allclose(pf.apply_one(img), ref, atol=1e-9)
    np.testing.assert_allclose(pf.apply(img[None].astype(float))[0], ref, atol=1e-9)


@pytest.mark.parametrize("shape", [(48, 48), (17, 33), (5, 3), (40, 64)])
@pytest.mark.parametrize("kind", ["gaussian", "highpass"])
@pytest.mark.parametrize("sigma", [0.6, 2.3])
def test_blocked_prefilter_is_the_filter_in_another_pixel_order(shape, kind, sigma):
    from eigenspace.normalize import to_blocked

    img = np.random.default_rng(2).integers(0, 256, shape).astype(np.uint8)
    ref = ndimage.gaussian_filter(img.astype(float), sigma, mode="nearest")
    if kind == "highpass":
        ref = img - ref
    got = Prefilter(kind, sigma).apply_blocked(img)
    nbh = -(-shape[1] // 16)
    assert got.dtype == np.float32 and got.shape == (nbh, shape[0], 16)
    np.testing.assert_allclose(got, to_blocked(ref, np.float64), atol=1e-4 * 255)
    # pixel (i, 16 b + j) sits at [b, i, j]; the padding past column W is zero
    i, c = shape[0] - 1, shape[1] - 1
    assert got[c // 16, i, c % 16] == pytest.approx(ref[i, c], abs=1e-4 * 255)
    assert not got[-1, :, shape[1] - 16 * (nbh - 1) :].any()


def test_float32_locate_agrees_with_float64_and_truth(prefiltered):
    model, q, test = prefiltered
    for img, qt in zip(test, q, strict=True):
        a = model.locate(img)
        b = model.locate(img, precision="float32")
        np.testing.assert_allclose(b.q, a.q, atol=1e-4)  # learning step 0.8
        assert b.in_range == a.in_range
        assert abs(b.distance - a.distance) < 1e-4
        assert np.linalg.norm(a.q - qt) < 0.05
    # the general (validating) path and the fast path give the same f in float64
    np.testing.assert_allclose(model.project(test[0]), model.project_many(test[:1])[0], atol=1e-12)


def test_one_step_refinement_matches_full_iteration(prefiltered):
    model, _, test = prefiltered
    for img in test:
        loc = model.locate(img)
        full = refine(model.manifold, loc.point, loc.q_nearest, step=model._step, one_step=0.0)
        np.testing.assert_allclose(loc.q, full.q, atol=1e-3 * 0.8)
        assert loc.distance <= loc.distance_nearest + 1e-15


def test_bad_precision_and_bad_images_raise(prefiltered):
    model, _, test = prefiltered
    with pytest.raises(eigenspace.EigenspaceError, match="precision"):
        model.locate(test[0], precision="float16")  # type: ignore[arg-type]
    with pytest.raises(eigenspace.ImageError, match="zero energy"):
        model.locate(np.zeros(model.image_shape, np.uint8), precision="float32")
    bad = test[0].astype(float)
    bad[3, 4] = np.nan
    with pytest.raises(eigenspace.ImageError, match="NaN"):
        model.locate(bad, precision="float32")


def test_blas_limited_to_one_thread_inside_and_restored():
    before = [p["num_threads"] for p in threadpool_info()]
    with single_threaded() as what:
        assert "threadpoolctl" in what
        assert all(p["num_threads"] == 1 for p in threadpool_info())
    assert [p["num_threads"] for p in threadpool_info()] == before
    with pytest.raises(ValueError, match="thread count"):
        with blas_threads(0):
            pass


def test_short_steps_after_the_first_stop_the_refinement_at_the_optimum(prefiltered):
    # started half a learning step away (a learning sample, not the nearest dense one),
    # the first Gauss-Newton steps are long; the short one that follows is taken and ends
    # the iteration, within 1e-3 learning steps of the fully converged optimum
    model, q, test = prefiltered
    ax = model.axes
    short = 0
    for img, qt in zip(test, q, strict=True):
        f = model.project(img)
        start = np.array([a[np.argmin(np.abs(a - v))] for a, v in zip(ax, qt, strict=True)])
        got = refine(model.manifold, f, start, step=model._step)
        full = refine(model.manifold, f, start, step=model._step, one_step=0.0)
        np.testing.assert_allclose(got.q, full.q, atol=1e-3 * 0.8)
        assert got.distance <= full.distance * (1 + 1e-6) + 1e-12
        assert got.iterations <= full.iterations
        short += got.iterations < full.iterations
    assert short > len(test) // 2


def test_covariance_is_computed_on_first_access_and_pickled_as_the_matrix(prefiltered):
    import pickle

    model, _, test = prefiltered
    loc = model.locate(test[0])
    assert callable(loc.__dict__["_covariance"])  # not computed by locate
    expected = model.covariance_at(loc.q, loc.distance)
    np.testing.assert_allclose(loc.covariance, expected, rtol=0.05)
    assert loc.covariance is loc.covariance  # computed once
    back = pickle.loads(pickle.dumps(model.locate(test[1])))
    assert isinstance(back.__dict__["_covariance"], np.ndarray)
    assert back.std is not None and np.all(np.isfinite(back.std))
    flat = model.locate(test[2], refine=False)
    np.testing.assert_allclose(
        flat.covariance, model.covariance_at(flat.q, flat.distance), rtol=1e-12
    )
    assert eigenspace.Location(
        q=np.zeros(2), distance=0.0, in_range=True, point=np.zeros(3),
        q_nearest=np.zeros(2), distance_nearest=0.0, iterations=0,
    ).covariance is None  # fmt: skip
