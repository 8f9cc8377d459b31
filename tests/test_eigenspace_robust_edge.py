"""The edge test of the out-of-range verdict (``EigenspaceModel.edge_threshold``) and the
default box tolerance: placed on held-out images, applied near the box's boundary only,
stored in the model file, used by the ordinary and the robust locate."""

from __future__ import annotations

import json

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.io import _header_checksum
from eigenspace.location import BOX_TOLERANCE_STEPS, EDGE_BAND_STEPS

STEP = 0.8  # learning step of the fixture [px]


@pytest.fixture(scope="module")
def scene():
    spec = syn.texture_spectrum(128, seed=11, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 11)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 40), seed=12)
    model = eigenspace.fit(learn, [ax, ax], dims=10, density=81, blocks=4)
    rng = np.random.default_rng(13)
    q_cal = rng.uniform(-3.6, 3.6, (20, 2))
    cal = syn.to_sensor(syn.shifted_windows(spec, q_cal, 40), seed=14)
    # in range: one view near the x = +4 edge (inside the band), one in the middle
    q_test = np.array([[3.85, 0.3], [0.2, -0.1]])
    test = syn.to_sensor(syn.shifted_windows(spec, q_test, 40), seed=15)
    return model, cal, test


def test_fit_uses_the_default_box_tolerance(scene):
    model, _, _ = scene
    assert model.box_tolerance == BOX_TOLERANCE_STEPS == 0.1
    assert model.edge_threshold is None  # not calibrated: no edge test


def test_edge_threshold_is_the_largest_held_out_distance(scene):
    model, cal, _ = scene
    got = eigenspace.calibrate_edge_threshold_from_images(model, cal)
    d = np.array([loc.distance for loc in model.locate_many(cal)])
    assert got.threshold == pytest.approx(d.max(), rel=1e-12)
    assert got.margin == 1.0
    thr = eigenspace.calibrate_threshold_from_images(model, cal)
    assert thr.threshold == pytest.approx(1.5 * got.threshold, rel=1e-12)


def test_near_edge_band(scene):
    model, _, _ = scene
    band = EDGE_BAND_STEPS * STEP
    assert model.near_edge(np.array([4.0 - 0.9 * band, 0.0]))
    assert model.near_edge(np.array([0.0, -4.0 + 0.5 * band]))
    assert not model.near_edge(np.array([4.0 - 1.1 * band, 4.0 - 1.1 * band]))
    assert not model.near_edge(np.zeros(2))


def test_edge_test_flags_only_estimates_near_the_boundary(scene):
    model, _, test = scene
    edge_view, middle_view = (model.locate(im) for im in test)
    assert edge_view.in_range and middle_view.in_range
    assert model.near_edge(edge_view.q) and not model.near_edge(middle_view.q)
    # an edge threshold just below both views' d: the one near the edge is flagged
    below = 0.99 * min(edge_view.distance, middle_view.distance)
    tight = model.replace(edge_threshold=below)
    assert not tight.locate(test[0]).in_range
    assert tight.locate(test[1]).in_range
    assert not tight.edge_ok(edge_view.q, edge_view.distance)
    assert tight.edge_ok(middle_view.q, middle_view.distance)
    # above d: nothing changes; without refinement there is no box or edge test
    loose = model.replace(edge_threshold=1.01 * max(edge_view.distance, middle_view.distance))
    assert loose.locate(test[0]).in_range
    assert tight.locate(test[0], refine=False).in_range == (
        tight.locate(test[0], refine=False).distance <= tight.threshold
    )
    # the robust block method tests the completed point the same way
    assert model.locate_robust(test[0]).in_range
    assert not tight.locate_robust(test[0]).in_range


def test_edge_threshold_saved_loaded_and_validated(tmp_path, scene):
    model, cal, _ = scene
    et = eigenspace.calibrate_edge_threshold_from_images(model, cal).threshold
    path = model.replace(edge_threshold=et).save(tmp_path / "m.npz")
    assert eigenspace.load(path).edge_threshold == et
    assert eigenspace.load(model.save(tmp_path / "none.npz")).edge_threshold is None
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(eigenspace.EigenspaceError, match="edge_threshold"):
            model.replace(edge_threshold=bad)
    # a corrupt header value is refused by the reader
    with np.load(path, allow_pickle=False) as npz:
        arrays = {n: npz[n] for n in npz.files}
    header = json.loads(str(arrays.pop("header")[()]))
    header["edge_threshold"] = -2.0
    header["header_checksum"] = _header_checksum(header)
    bad_path = tmp_path / "bad.npz"
    np.savez(bad_path, header=np.array(json.dumps(header)), **arrays)
    with pytest.raises(eigenspace.ModelFileError, match="edge_threshold"):
        eigenspace.load(bad_path)
