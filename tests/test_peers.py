"""Every baseline recovers a known displacement on an easy synthetic case.

The synthetic scene (:mod:`app.peers.synthetic`) is a broadband random
texture seen through a mirrored camera whose rotation axis is off the window
centre, so sign conventions and the rotation centre are exercised, not
assumed.
"""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from app.peers import (
    Calibration,
    ClosedLoopEstimator,
    ECCAlignment,
    EigenspaceEstimator,
    Estimator,
    PhaseCorrelation,
    PhotometricServo,
    TemplateMatcher,
    fit_calibration,
)
from app.peers.synthetic import SyntheticScene

HALF = (1.5e-3, 1.5e-3, np.deg2rad(8.0))  # +-15 px, +-8 deg
DOFS = ("x", "y", "theta")


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return SyntheticScene(size=64)


@pytest.fixture(scope="module")
def big_scene() -> SyntheticScene:
    """A 128 px window, the paper's size (ECC's default 4-level pyramid fits)."""
    return SyntheticScene(size=128)


@pytest.fixture(scope="module")
def learning(scene):
    return scene.learning_set(HALF, (7, 7, 5))


def _kw(scene):
    return {"dofs": DOFS, "calibration": scene.calibration, "half_range": HALF}


def test_calibration_warp_round_trip(scene):
    cal = scene.calibration
    for q in [(3e-4, -2e-4, 0.05), (-1e-3, 5e-4, -0.1), (0.0, 0.0, 0.0)]:
        np.testing.assert_allclose(cal.q_from_warp(cal.warp(*q)), q, atol=1e-12)


def test_calibration_rejects_non_orthogonal_axes():
    with pytest.raises(ValueError, match="orthogonal"):
        Calibration(1e-4, np.array([[2.0, 0.0], [0.0, 1.0]]), np.zeros(2))
    with pytest.raises(ValueError, match="metres_per_pixel"):
        Calibration(0.0, np.eye(2), np.zeros(2))


def test_fit_calibration_recovers_the_true_axes_and_centre(scene, learning):
    images, qs = learning
    ecc = ECCAlignment(scene.image(np.zeros(3)), **_kw(scene))
    small = np.all(np.abs(qs) <= np.asarray(HALF) / 2 + 1e-12, axis=1)
    warps = [ecc.warp(im)[0] for im in images[small]]
    cal = fit_calibration(warps, qs[small], metres_per_pixel=scene.calibration.metres_per_pixel)
    np.testing.assert_allclose(cal.P_image_world, scene.calibration.P_image_world, atol=1e-3)
    np.testing.assert_allclose(cal.centre_px, scene.calibration.centre_px, atol=0.3)


def test_template_matching_returns_the_nearest_grid_point(scene, learning):
    images, qs = learning
    tm = TemplateMatcher(images, qs, dofs=DOFS)
    assert isinstance(tm, Estimator)
    j = 57
    est = tm.estimate(scene.image(qs[j] + np.array([1e-5, -1e-5, 0.002])))
    assert est.ok and est.info["index"] == j
    np.testing.assert_allclose(est.q, qs[j])


def test_template_matching_rejects_a_wrong_image_size(learning):
    images, qs = learning
    tm = TemplateMatcher(images, qs, dofs=DOFS)
    with pytest.raises(ValueError, match="shape"):
        tm.estimate(np.zeros((32, 32)))


def test_phase_correlation_recovers_a_subpixel_translation(scene):
    pc = PhaseCorrelation(scene.image(np.zeros(3)), **_kw(scene))
    for q in [(3.3e-4, -5.7e-4), (-1.04e-3, 0.62e-3)]:  # 3.3 / 5.7 / 10.4 / 6.2 px
        est = pc.estimate(scene.image(np.array([*q, 0.0])))
        assert est.ok
        np.testing.assert_allclose(est.q[:2], q, atol=0.3e-4)  # 0.3 px
        assert np.isnan(est.q[2])  # translation only


def test_phase_correlation_flags_an_estimate_outside_the_range(scene):
    pc = PhaseCorrelation(scene.image(np.zeros(3)), **_kw(scene))
    est = pc.estimate(scene.image(np.array([2.2e-3, 0.0, 0.0])))
    assert not est.ok and "range" in est.info["reason"]


def test_ecc_recovers_translation_and_rotation(scene, big_scene):
    cases = [
        (scene, (3.3e-4, -5.7e-4, np.deg2rad(2.5))),
        (big_scene, (-1.2e-3, 0.9e-3, np.deg2rad(-6.0))),
    ]
    for sc, q in cases:
        ecc = ECCAlignment(sc.image(np.zeros(3)), **_kw(sc))
        est = ecc.estimate(sc.image(np.array(q)))
        assert est.ok, est.info
        np.testing.assert_allclose(est.q[:2], q[:2], atol=0.1e-4)  # 0.1 px
        assert abs(est.q[2] - q[2]) < np.deg2rad(0.1)


def test_ecc_failure_is_a_flagged_nan_not_an_exception(scene):
    ecc = ECCAlignment(scene.image(np.zeros(3)), **_kw(scene))
    noise = np.random.default_rng(1).uniform(0, 1, (64, 64))
    est = ecc.estimate(noise)
    assert not est.ok


class _Hand:
    """The synthetic robot: keeps the true pose, renders after each move."""

    def __init__(self, scene, q0):
        self.scene, self.q = scene, np.asarray(q0, dtype=float)

    def move(self, dq):
        self.q = self.q + dq
        return self.scene.image(self.q)


@pytest.mark.parametrize("jacobian", ["learning", "gradient"])
def test_photometric_servo_converges_from_a_small_displacement(scene, learning, jacobian):
    images, qs = learning
    ps = PhotometricServo(images, qs, scene.image(np.zeros(3)), jacobian=jacobian, **_kw(scene))
    assert isinstance(ps, ClosedLoopEstimator)
    q0 = np.array([2.5e-4, -1.5e-4, np.deg2rad(1.0)])
    hand = _Hand(scene, q0)
    est = ps.servo(scene.image(q0), hand.move)
    assert est.ok, est.info
    assert est.info["iterations"] >= 2
    np.testing.assert_allclose(est.q, q0, atol=2e-5)  # estimate = minus the moves
    assert np.all(np.abs(hand.q) < [2e-5, 2e-5, 1e-3])  # the hand is back at q = 0


def test_photometric_servo_needs_learning_images_near_zero(scene):
    images, qs = scene.learning_set(HALF, (3, 3, 1))  # theta never varied
    with pytest.raises(ValueError, match="interaction matrix"):
        PhotometricServo(images, qs, scene.image(np.zeros(3)), **_kw(scene))


def test_eigenspace_adapter_locates_between_grid_points():
    smooth = SyntheticScene(size=48, cutoff_cycles_per_px=0.1)  # grid step 2 px < texture scale
    images, qs = smooth.learning_set((1e-3, 1e-3, 0.0), (11, 11, 1))
    axes = [np.unique(qs[:, k]) for k in range(2)]
    model = eigenspace.fit(images, axes, dims=10, density=41)
    est_ = EigenspaceEstimator(model, dofs=("x", "y"))
    assert isinstance(est_, Estimator)
    q = np.array([2.7e-4, -4.1e-4])
    est = est_.estimate(smooth.image(np.array([*q, 0.0])))
    assert est.ok, est.info
    np.testing.assert_allclose(est.q, q, atol=0.3e-4)  # well inside the 0.2 mm grid step
