"""Where a located q comes from: the model's ``estimate`` (forward refinement or inverse network).

A small 6-DOF scattered model of the synthetic textured plane (no simulator): with
``estimate="inverse"`` the q of every locate path is the inverse network's q(f) at the
image's projection, and the rest of the Location (distance, in-range tests) is the
forward refinement's; the setting survives a model file and a pickle; bad values and
grid models are refused with a message.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.errors import EigenspaceError
from eigenspace.io import ModelFileError
from eigenspace.scattered import sobol_poses

DOFS = ("x", "y", "z", "rx", "ry", "rz")
HALF = [0.5, 0.5, 0.5, 0.005, 0.005, 0.01]  # mm, rad


@pytest.fixture(scope="module")
def plane6():
    tex = syn.texture(512, seed=3, blur_px=3.0)
    cam = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.25)

    def render(q, seed):
        views = syn.plane_windows(tex, q, 32, dofs=DOFS, camera=cam, supersample=2)
        return syn.to_sensor(views, noise_sigma=2.0, seed=seed)

    q = sobol_poses(256, HALF, seed=4)
    model = eigenspace.fit(render(q, 1), poses=q, dims=12)
    qt = np.random.default_rng(6).uniform(-0.7, 0.7, (12, 6)) * np.array(HALF)
    return model, render(qt, 2), qt


def test_forward_is_the_default_and_inverse_takes_q_from_the_inverse_network(plane6):
    model, images, _ = plane6
    assert model.estimate == "forward"
    inv = model.replace(estimate="inverse")
    assert inv.estimate == "inverse"
    for im in images:
        a, b = model.locate(im), inv.locate(im)
        np.testing.assert_array_equal(b.point, a.point)
        np.testing.assert_array_equal(b.q, model.inverse(a.point))
        assert not np.array_equal(b.q, a.q)  # the two estimates differ
        # the forward refinement still says whether the view is in range
        assert (b.distance, b.in_range, b.iterations) == (a.distance, a.in_range, a.iterations)
        np.testing.assert_array_equal(b.covariance, a.covariance)


def test_every_locate_path_honours_the_estimate(plane6):
    model, images, _ = plane6
    inv = model.replace(estimate="inverse")
    many = inv.locate_many(images)
    for im, loc in zip(images, many, strict=True):
        one = inv.locate(im, precision="float64")
        np.testing.assert_allclose(loc.q, one.q, rtol=0, atol=1e-12)
        pt = inv.locate_point(one.point)
        np.testing.assert_array_equal(pt.q, inv.inverse(one.point))


def test_the_estimate_survives_a_model_file_and_a_pickle(plane6, tmp_path):
    model, images, _ = plane6
    inv = model.replace(estimate="inverse")
    loaded = eigenspace.load(inv.save(tmp_path / "m.npz"))
    assert loaded.estimate == "inverse"
    np.testing.assert_array_equal(loaded.locate(images[0]).q, inv.locate(images[0]).q)
    assert pickle.loads(pickle.dumps(inv)).estimate == "inverse"
    assert eigenspace.load(model.save(tmp_path / "f.npz")).estimate == "forward"


@pytest.mark.parametrize("value", ["backward", "", None, 1])
def test_an_unknown_estimate_is_refused(plane6, value):
    model, _, _ = plane6
    with pytest.raises(EigenspaceError, match="estimate must be 'forward' or 'inverse'"):
        model.replace(estimate=value)


def _grid_model(n: int) -> tuple[eigenspace.EigenspaceModel, np.ndarray]:
    """A 2-DOF grid model of the synthetic plane (n x n poses) and its learning images."""
    axis = np.linspace(-1.0, 1.0, n)
    tex = syn.texture(256, seed=1, blur_px=2.0)
    q = np.array([[x, y] for x in axis for y in axis])
    images = syn.to_sensor(syn.plane_windows(tex, q, 24, dofs=("x", "y"), supersample=1),
                           noise_sigma=1.0, seed=1)  # fmt: skip
    return eigenspace.fit(images, [axis, axis], dims=6), images


def test_a_grid_model_has_no_inverse_network_to_estimate_with():
    model, _ = _grid_model(9)
    with pytest.raises(EigenspaceError, match="needs a scattered model"):
        model.replace(estimate="inverse")


def test_a_file_with_an_unknown_estimate_is_corrupt(plane6, tmp_path):
    from eigenspace.io import write_state

    model, _, _ = plane6
    path = write_state({**model.state(), "estimate": "sideways"}, tmp_path / "bad.npz")
    with pytest.raises(ModelFileError, match="estimate 'sideways'"):
        eigenspace.load(path)


def test_the_box_tolerance_is_set_on_held_out_views_up_to_the_faces(plane6):
    from eigenspace.scattered_locate import box_overshoot

    model, _, _ = plane6
    tex = syn.texture(512, seed=3, blur_px=3.0)
    cam = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.25)
    q = np.random.default_rng(8).uniform(-1.0, 1.0, (60, 6)) * np.array(HALF)
    views = syn.plane_windows(tex, q, 32, dofs=DOFS, camera=cam, supersample=2)
    images = syn.to_sensor(views, noise_sigma=2.0, seed=9)
    over = [box_overshoot(model, f) for f in model.project_many(images)]
    assert min(over) == 0.0  # views inside: nothing clamped
    tol = eigenspace.calibrate_box_tolerance_from_images(model, images, margin=1.5)
    assert tol == pytest.approx(max(model.box_tolerance, 1.5 * max(over)))
    wide = model.replace(box_tolerance=tol)
    # the refinement's outside test: some of these in-box views fail it at the default
    # tolerance, none at the calibrated one
    def outside(m):
        return [m.refiner.refine(f, m.manifold_q[m._index.nearest(f)[0]]).outside
                for f in m.project_many(images)]  # fmt: skip

    assert any(outside(model)) and not any(outside(wide))
    # a tolerance is only ever widened
    assert eigenspace.calibrate_box_tolerance_from_images(wide, images[:3]) >= tol


def test_a_grid_model_has_no_box_tolerance_to_calibrate():
    model, images = _grid_model(7)
    with pytest.raises(EigenspaceError, match="scattered model"):
        eigenspace.calibrate_box_tolerance_from_images(model, images[:3])
