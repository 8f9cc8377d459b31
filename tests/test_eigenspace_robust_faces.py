"""The face test of the out-of-range verdict (``EigenspaceModel.face_threshold``,
:mod:`eigenspace.robust.faces`): placed on held-out renders on the box's faces, applied
to the estimates the box clamps only, stored in the model file, set by the engine."""

from __future__ import annotations

import json

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.io import _header_checksum
from eigenspace.robust.faces import MIN_CLAMPED, clamped

HALF = 4.0  # the fixture's box is [-4, 4] px on both axes, learning step 0.8 px


@pytest.fixture(scope="module")
def scene():
    spec = syn.texture_spectrum(128, seed=31, blur_px=1.5)
    ax = np.linspace(-HALF, HALF, 11)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 40), seed=32)
    model = eigenspace.fit(learn, [ax, ax], dims=10, density=81, blocks=4)
    rng = np.random.default_rng(33)
    q_face = eigenspace.face_displacements([HALF, HALF], 30, rng)
    faces = syn.to_sensor(syn.shifted_windows(spec, q_face, 40), seed=34)
    # just outside the x = +4 face (within the box tolerance: the box test passes), and inside
    q_test = np.array([[HALF + 0.05, 0.7], [0.3, -1.1]])
    test = syn.to_sensor(syn.shifted_windows(spec, q_test, 40), seed=35)
    return model, q_face, faces, test


def test_face_displacements_lie_on_one_face_each():
    q = eigenspace.face_displacements([1.0, 2.0, 3.0], 200, np.random.default_rng(0))
    assert q.shape == (200, 3)
    on = np.isclose(np.abs(q), [1.0, 2.0, 3.0])
    assert np.all(on.sum(axis=1) == 1)
    assert np.all(np.abs(q) <= [1.0, 2.0, 3.0])
    assert np.all(on.any(axis=0))


def test_threshold_is_the_largest_d_of_the_clamped_face_renders(scene):
    model, _, faces, _ = scene
    cal = eigenspace.calibrate_face_threshold_from_images(model, faces)
    locs = model.locate_many(faces)
    d = np.array([loc.distance for loc in locs])
    on = np.array([clamped(model, loc.q) for loc in locs])
    np.testing.assert_array_equal(cal.clamped, on)
    np.testing.assert_allclose(cal.distances, d)
    # enough of them clamped (renders on a face clamp about half the time): those alone
    assert on.sum() >= MIN_CLAMPED
    assert cal.threshold == pytest.approx(d[on].max(), rel=1e-12)
    # too few (12 renders): the largest d of all of them
    few = eigenspace.calibrate_face_threshold_from_images(model, faces[:12])
    assert 0 < few.clamped.sum() < MIN_CLAMPED
    assert few.threshold == pytest.approx(d[:12].max(), rel=1e-12)
    with pytest.raises(eigenspace.EigenspaceError, match="at least 10"):
        eigenspace.calibrate_face_threshold_from_images(model, faces[:5])


def test_face_test_flags_only_clamped_estimates(scene):
    model, _, _, test = scene
    outside, inside = (model.locate(im) for im in test)
    assert outside.in_range and inside.in_range
    assert clamped(model, outside.q) and not clamped(model, inside.q)
    below = 0.99 * min(outside.distance, inside.distance)
    tight = model.replace(face_threshold=below)
    assert not tight.locate(test[0]).in_range
    assert tight.locate(test[1]).in_range  # not on a face: no face test
    assert not tight.edge_ok(outside.q, outside.distance)
    loose = model.replace(face_threshold=1.01 * max(outside.distance, inside.distance))
    assert loose.locate(test[0]).in_range
    # the robust block method tests its completed point the same way
    assert model.locate_robust(test[0]).in_range
    assert not tight.locate_robust(test[0]).in_range


def test_face_threshold_saved_loaded_and_validated(tmp_path, scene):
    model, _, faces, _ = scene
    ft = eigenspace.calibrate_face_threshold_from_images(model, faces).threshold
    path = model.replace(face_threshold=ft).save(tmp_path / "m.npz")
    assert eigenspace.load(path).face_threshold == ft
    assert eigenspace.load(model.save(tmp_path / "none.npz")).face_threshold is None
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(eigenspace.EigenspaceError, match="face_threshold"):
            model.replace(face_threshold=bad)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {n: npz[n] for n in npz.files}
    header = json.loads(str(arrays.pop("header")[()]))
    # files written before the test existed have no such entry: they load without it
    old = dict(header)
    del old["face_threshold"]
    old["header_checksum"] = _header_checksum(old)
    np.savez(tmp_path / "old.npz", header=np.array(json.dumps(old)), **arrays)
    assert eigenspace.load(tmp_path / "old.npz").face_threshold is None
    header["face_threshold"] = -2.0
    header["header_checksum"] = _header_checksum(header)
    np.savez(tmp_path / "bad.npz", header=np.array(json.dumps(header)), **arrays)
    with pytest.raises(eigenspace.ModelFileError, match="face_threshold"):
        eigenspace.load(tmp_path / "bad.npz")


def test_learning_with_held_out_renders_calibrates_the_face_test():
    from app import experiments as ex
    from app.experiments.learning import acquire_faces, face_points, held_out_points

    cfg = ex.LearnConfig(
        scene="pcb", dofs=("x", "y"), half_range=(0.004, 0.004), grid=(5, 5), window_px=32,
        dims=6, threshold_images=10, workers=1,
    )  # fmt: skip
    q = face_points(cfg)
    assert q.shape == (10, 2) and np.all(np.isclose(np.abs(q), 0.004).sum(axis=1) == 1)
    assert not np.allclose(q, held_out_points(cfg))
    res = ex.learn(cfg)
    expect = eigenspace.calibrate_face_threshold_from_images(res.model, acquire_faces(cfg))
    assert res.model.face_threshold == pytest.approx(expect.threshold)
