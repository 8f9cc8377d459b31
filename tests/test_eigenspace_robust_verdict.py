"""The block method's in-range verdict asks the ordinary locate
(:func:`eigenspace.robust.trust.robust_verdict`): for a model calibrated on held-out
images, an image the ordinary locate accepts is in range, and one of which no block
was rejected is judged by the ordinary locate alone."""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.robust import RobustOptions
from eigenspace.robust.faces import clamped


@pytest.fixture(scope="module")
def scene():
    spec = syn.texture_spectrum(128, seed=21, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 11)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 40), seed=22)
    model = eigenspace.fit(learn, [ax, ax], dims=10, density=81, blocks=4)
    rng = np.random.default_rng(23)
    cal = syn.to_sensor(syn.shifted_windows(spec, rng.uniform(-3.6, 3.6, (20, 2)), 40), seed=24)
    thr = eigenspace.calibrate_threshold_from_images(model, cal)
    rr = eigenspace.calibrate_residual_range_from_images(model, cal)
    calibrated = model.replace(
        threshold=thr.threshold,
        residual_range=rr.residual_range,
        edge_threshold=float(thr.distances.max()),
    )
    # clean views: one on the x = +4 face (its estimate clamps), two inside
    q_test = np.array([[4.0, 0.3], [0.2, -0.1], [-1.3, 2.2]])
    test = syn.to_sensor(syn.shifted_windows(spec, q_test, 40), seed=25)
    return model, calibrated, test


def test_a_view_the_ordinary_locate_accepts_is_in_range(scene):
    _, model, test = scene
    # nothing is trusted: a clean view's block residuals all exceed this
    untrusting = RobustOptions(max_block_residual=1e-9)
    for im in test:
        plain = model.locate(im)
        assert plain.in_range
        r = model.locate_robust(im, options=untrusting)
        assert not r.trusted
        assert r.in_range
        # the robust tests failed: the ordinary location is reported
        np.testing.assert_array_equal(r.q, plain.q)
        assert r.distance == plain.distance


def test_without_a_residual_range_the_robust_tests_alone_decide(scene):
    model, _, test = scene
    assert model.residual_range is None
    untrusting = RobustOptions(max_block_residual=1e-9)
    for im in test:
        assert model.locate(im).in_range
        assert not model.locate_robust(im, options=untrusting).in_range


def test_a_view_with_nothing_rejected_takes_the_ordinary_verdict(scene):
    _, model, test = scene
    view = test[1]
    r = model.locate_robust(view)
    assert r.rejected_fraction == 0.0 and r.in_range
    # a residual range just below the view's: the ordinary locate flags it, and the
    # robust one (which has no such test of its own) follows it, having rejected nothing
    plain = model.locate(view)
    tight = model.replace(residual_range=(0.0, 0.99 * plain.feature_residual))
    assert not tight.locate(view).in_range
    rt = tight.locate_robust(view)
    assert rt.rejected_fraction == 0.0 and rt.trusted
    assert not rt.in_range


def test_a_view_flagged_only_for_its_position_stays_out_of_range(scene):
    """The ordinary locate explains the view whole (d and residual in range) and flags
    it by the face test: the robust locate, which rejected blocks and completed them,
    does not overrule it."""
    _, model, test = scene
    view = test[0]  # on the x = +4 face
    # a cut that rejects about half the blocks of a clean view, and tests that keep it
    rejecting = RobustOptions(
        block_cutoff=1.01, block_floor=0.0, max_rejected=0.99, min_information=0.0
    )
    plain = model.locate(view)
    assert plain.in_range
    loose = model.replace(threshold=10 * model.threshold)
    r = loose.locate_robust(view, options=rejecting)
    assert r.rejected_fraction > 0.1 and r.trusted and r.in_range
    assert clamped(model, plain.q)
    tight = loose.replace(face_threshold=0.99 * plain.distance)
    assert not tight.locate(view).in_range
    rt = tight.locate_robust(view, options=rejecting)
    assert rt.trusted and rt.rejected_fraction > 0.1
    assert not rt.in_range
