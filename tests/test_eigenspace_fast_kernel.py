"""The compiled locate (eigenspace.kernels): the same answers as the numpy hot path and the
reference search and refinement, for 2 and 3 DOF, in range and beyond it, on every search."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

import eigenspace
from eigenspace import kernel_layout, kernels
from eigenspace import synthetic as syn
from eigenspace.search import nearest_exhaustive, refine
from eigenspace.uncertainty import gauss_newton_covariance

HAS_NUMBA = importlib.util.find_spec("numba") is not None


@pytest.fixture(scope="module")
def pcb_like():
    """2 DOF, Gaussian prefilter, uint8 sensor images: the pcb bench's kind of model."""
    spec = syn.texture_spectrum(128, seed=31, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 9)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 40), seed=32)
    model = eigenspace.fit(
        learn, [ax, ax], dims=8, density=81, prefilter={"kind": "gaussian", "sigma_px": 1.0}
    )
    q = np.random.default_rng(33).uniform(-6.0, 6.0, (30, 2))  # in range and beyond
    return model, syn.to_sensor(syn.shifted_windows(spec, q, 40), seed=34)


@pytest.fixture(scope="module")
def three_dof():
    tex = syn.texture(128, seed=41, blur_px=1.5)
    axy, ath = np.linspace(-2.0, 2.0, 5), np.linspace(-8.0, 8.0, 5)
    learn = syn.to_sensor(
        syn.warped_windows(tex, syn.grid(axy, axy, ath), 24, supersample=2), seed=42
    )
    model = eigenspace.fit(learn, [axy, axy, ath], dims=8, density=21)
    q = np.random.default_rng(43).uniform(-1.0, 1.0, (24, 3)) * np.array([2.6, 2.6, 10.0])
    return model, syn.to_sensor(syn.warped_windows(tex, q, 24, supersample=2), seed=44)


def _numpy_model(model, monkeypatch):
    """The same model on the numpy hot path (the kernel switched off)."""
    monkeypatch.setenv("EIGENSERVO_KERNELS", "0")
    out = eigenspace.EigenspaceModel(**model.state())
    assert out._hot.kernel(out) is None
    monkeypatch.delenv("EIGENSERVO_KERNELS")
    return out


@pytest.mark.skipif(not HAS_NUMBA, reason="numba is not installed")
def test_the_compiled_locate_is_used_when_numba_is_installed(pcb_like, monkeypatch):
    model, test = pcb_like
    assert kernels.available() and model._hot.kernel(model) is not None

    def no_projection(*args, **kwargs):
        raise AssertionError("the numpy projection ran")

    fresh = eigenspace.EigenspaceModel(**model.state()).warm_up()
    monkeypatch.setattr(fresh._projector, "project", no_projection)
    loc = fresh.locate(test[0], precision="float32")
    assert loc.point.shape == (model.dims,) and np.isfinite(loc.distance)


def test_without_numba_the_numpy_path_locates(pcb_like, monkeypatch):
    model, test = pcb_like
    monkeypatch.setattr(kernel_layout, "_numba", None)
    assert not kernels.available()
    fresh = eigenspace.EigenspaceModel(**model.state())
    assert fresh._hot.kernel(fresh) is None
    a = fresh.locate(test[0], precision="float32")
    b = model.locate(test[0], precision="float32")
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-5 * model.learning_step.min())


@pytest.mark.skipif(not HAS_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("which", ["pcb_like", "three_dof"])
def test_compiled_locate_is_the_reference_locate(which, request):
    """From the kernel's own projection f: the exhaustive nearest dense sample and
    search.refine give the same q, distance, iterations and in_range."""
    model, test = request.getfixturevalue(which)
    inside = long_steps = 0
    for img in test:
        b = model.locate(img, precision="float32")
        f = b.point
        i, _ = nearest_exhaustive(model.manifold_points, f)
        ref = refine(model.manifold, f, model.manifold_q[i], step=model.learning_step,
                     box_tolerance=model.box_tolerance)  # fmt: skip
        in_range = (
            ref.distance <= model.threshold
            and not ref.outside
            and model.edge_ok(ref.q, ref.distance)
            and model._residual_ok(b.feature_residual)
        )
        np.testing.assert_array_equal(b.q_nearest, model.manifold_q[i])
        np.testing.assert_allclose(b.q, ref.q, rtol=0, atol=1e-7 * model.learning_step.min())
        assert b.distance == pytest.approx(ref.distance, rel=1e-6, abs=1e-12)
        assert (b.in_range, b.iterations) == (in_range, ref.iterations)
        # refine's J^T J is the one at its last step's start (the dense sample on the one-step path)
        cov = gauss_newton_covariance(ref.jtj, ref.distance, model.dims, model._floor_variance,
                                      model.covariance_scale)  # fmt: skip
        np.testing.assert_allclose(b.covariance, cov, rtol=1e-5, atol=1e-5 * np.abs(cov).max())
        inside += b.in_range
        long_steps += b.iterations > 1
    assert inside >= 8
    if which == "three_dof":
        assert long_steps > 0  # the Levenberg-Marquardt iterations were compared too


@pytest.mark.skipif(not HAS_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("which", ["pcb_like", "three_dof"])
@pytest.mark.parametrize("search", ["auto", "grid", "index", "exhaustive"])
def test_compiled_search_is_the_numpy_search(which, search, request, monkeypatch):
    model, test = request.getfixturevalue(which)
    slow = _numpy_model(model, monkeypatch)
    for img in test[:12]:
        f = model.project(img)
        a = model.locate_point(f, search=search)
        b = slow.locate_point(f, search=search)
        np.testing.assert_array_equal(a.q_nearest, b.q_nearest)
        np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-7 * model.learning_step.min())
        assert (a.in_range, a.iterations) == (b.in_range, b.iterations)
        assert a.feature_residual is None and b.feature_residual is None


@pytest.mark.skipif(not HAS_NUMBA, reason="numba is not installed")
def test_compiled_projection_is_the_float64_projection(pcb_like, monkeypatch):
    """int16 eigenvectors: f within ~3e-6 relative of float64 (eq. 14; the float32 path ~1e-6)."""
    model, test = pcb_like
    slow = _numpy_model(model, monkeypatch)
    for img in test[:10]:
        a = model.locate(img, precision="float32")
        b = slow.locate(img, precision="float64")
        scale = float(np.abs(b.point).max())
        np.testing.assert_allclose(a.point, b.point, rtol=0, atol=1e-5 * scale)
        assert a.feature_residual == pytest.approx(b.feature_residual, rel=1e-4)
        assert a.in_range == b.in_range


def test_quantized_rows_reconstruct_the_eigenvectors(pcb_like):
    model = pcb_like[0]
    h, w = model.image_shape
    rows, scales, mean_proj = kernels.quantized_rows(model.eigenvectors_flat, model.mean, (h, w))
    assert rows.dtype == np.int16 and rows.shape == (h, model.dims + 1, w)
    back = rows.transpose(1, 0, 2).reshape(model.dims + 1, -1) * scales[:, np.newaxis]
    peak = np.abs(model.eigenvectors_flat).max(axis=1, keepdims=True)
    err = np.abs(back[:-1] - model.eigenvectors_flat)
    assert np.all(err <= peak / 32767.0)  # half a step of each row's scale, with room
    np.testing.assert_allclose(mean_proj, model.mean_projection, rtol=0, atol=1e-5)


@pytest.mark.skipif(not HAS_NUMBA, reason="numba is not installed")
def test_the_entry_point_call_is_the_dispatched_call(pcb_like):
    """After warm_up the model's locate enters the compiled code without numba's dispatch,
    straight from model.locate to the kernel: the same records as the dispatched call."""
    model, test = pcb_like
    fresh = eigenspace.EigenspaceModel(**model.state()).warm_up()
    kern = fresh._hot.kernel(fresh)
    assert kern._call is not kernels._locate  # numba gave the signature's entry point
    assert fresh._hot.locate_image == kern.locate_image
    for img in test[:8]:
        a = fresh.locate(img, precision="float32")
        b = kern.locate(img, kernels.SEARCH_GRID)
        res = kernels._locate(img, kernels._NO_F, 0.0, kern.arena, kernels.SEARCH_GRID, True, True)
        np.testing.assert_array_equal(a.point, res[: model.dims])
        for loc in (a, b):
            np.testing.assert_array_equal(loc.q, res[model.dims : model.dims + model.m])
        assert (a.distance, a.in_range, a.iterations) == (b.distance, b.in_range, b.iterations)
        assert a.feature_residual == b.feature_residual
        np.testing.assert_array_equal(a.q_nearest, b.q_nearest)
        np.testing.assert_array_equal(a.covariance, b.covariance)
    # the cases the kernel has not go the general way: another precision, a read-only image
    img = test[0].copy()
    assert kern.locate_image(fresh, img, "auto", "float64") is None
    img.setflags(write=False)
    assert kern.locate_image(fresh, img, "auto", "float32") is None
    general = fresh.locate(img, precision="float32")  # the numpy float32 path
    np.testing.assert_allclose(general.q, fresh.locate(test[0], precision="float32").q, rtol=0,
                               atol=1e-5 * model.learning_step.min())  # fmt: skip


@pytest.mark.skipif(not HAS_NUMBA, reason="numba is not installed")
def test_a_prefilter_the_kernel_has_not_stays_on_the_numpy_path(pcb_like, monkeypatch):
    # the kernel filters with a Gaussian or not at all: a high-pass model's images must
    # not reach it (they would be projected unfiltered), however the locate is asked
    _, test = pcb_like
    spec = syn.texture_spectrum(128, seed=31, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 9)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 40), seed=32)
    hp = {"kind": "highpass", "sigma_px": 2.0}
    model = eigenspace.fit(learn, [ax, ax], dims=8, density=81, prefilter=hp)
    ref = _numpy_model(model, monkeypatch)
    model.warm_up()
    for image in test[:8]:
        a, b = model.locate(image, precision="float32"), ref.locate(image, precision="float32")
        np.testing.assert_allclose(a.q, b.q, atol=1e-6)
        assert a.in_range == b.in_range
