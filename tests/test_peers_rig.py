"""The baselines' calibration against the real rig: signs and centre from ground truth."""

from __future__ import annotations

import numpy as np
import pytest

import rig
from app.peers import ECCAlignment, PhaseCorrelation
from app.peers.bench import calibration_from_world


@pytest.fixture(scope="module")
def pcb():
    with rig.World(rig.RigConfig(scene="pcb", window_px=128)) as world:
        yield world


def test_calibration_of_the_rig_is_a_scaled_rigid_map(pcb):
    cal = calibration_from_world(pcb, 128)
    assert cal.metres_per_pixel == pytest.approx(pcb.metres_per_pixel())
    # a camera looking down mirrors the world plane
    assert cal.det == -1.0
    np.testing.assert_allclose(pcb.hand_q(), 0.0, atol=1e-9)  # left at q = 0


def test_phase_correlation_on_the_rig_recovers_a_known_translation(pcb):
    cal = calibration_from_world(pcb, 128)
    desired = pcb.window()
    pc = PhaseCorrelation(desired, dofs=("x", "y"), calibration=cal, half_range=(0.01, 0.01))
    q = np.array([2.3e-3, -1.4e-3])
    pcb.move_to(np.array([*q, 0.0, 0.0]))
    est = pc.estimate(pcb.window())
    pcb.move_to(np.zeros(4))
    assert est.ok
    np.testing.assert_allclose(est.q, q, atol=0.1e-3)


def test_ecc_on_the_rig_recovers_translation_and_rotation(pcb):
    cal = calibration_from_world(pcb, 128)
    desired = pcb.window()
    half = (0.01, 0.01, np.radians(10))
    ecc = ECCAlignment(desired, dofs=("x", "y", "theta"), calibration=cal, half_range=half)
    q = np.array(
        [1.2e-3, 0.8e-3, np.radians(2.0)]
    )  # theta about the tool axis, 5 cm off the window
    pcb.move_to(np.array([q[0], q[1], 0.0, q[2]]))
    est = ecc.estimate(pcb.window())
    pcb.move_to(np.zeros(4))
    assert est.ok, est.info
    np.testing.assert_allclose(est.q[:2], q[:2], atol=0.15e-3)
    assert abs(est.q[2] - q[2]) < np.radians(0.2)
