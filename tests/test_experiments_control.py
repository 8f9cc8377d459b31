"""Control laws on synthetic signals: lag of PID, lag removal by the predictive laws."""

import numpy as np
import pytest

from app.experiments.config import TrackConfig
from app.experiments.control import PID, AlphaBeta, Kalman, make_controller

DT = 1 / 30
DELAY = 1


def _run(law, signal, n=300, noise=0.0, seed=0):
    """Feed measurements of signal(t) captured DELAY frames earlier; return ref - signal(now)."""
    rng = np.random.default_rng(seed)
    law.reset(signal(0.0))
    hand = signal(0.0)
    errs = []
    for k in range(DELAY, n):
        t_cap, t_now = (k - DELAY) * DT, k * DT
        z = signal(t_cap) + noise * rng.standard_normal(3)
        ref = law.update(t_cap, z, hand, t_now)
        hand = ref  # ideal joints
        errs.append(ref - signal(t_now))
    return np.array(errs)


def ramp(t):
    return np.array([0.05 * t, -0.02 * t, 0.1 * t])


def circle(t, r=0.12, w=0.05 / 0.12):
    return np.array([r * np.cos(w * t) - r, r * np.sin(w * t), w * t])


def test_pid_lags_a_ramp_by_the_delay():
    err = _run(PID(), ramp)
    # "go where it was seen": error = -v * delay, constant
    np.testing.assert_allclose(err[-1], -np.array([0.05, -0.02, 0.1]) * DELAY * DT, atol=1e-12)


def test_pid_integral_removes_the_ramp_lag():
    err = _run(PID(kp=1.0, ki=0.2, kd=0.0), ramp, n=600)
    assert np.max(np.abs(err[-50:])) < 1e-5


@pytest.mark.parametrize("law", [AlphaBeta(), Kalman(q=1e-3, r=4e-10)])
def test_predictive_laws_remove_the_lag_on_a_ramp(law):
    err = _run(law, ramp)
    assert np.max(np.abs(err[-100:])) < 1e-9


@pytest.mark.parametrize("law", [AlphaBeta(), Kalman(q=1e-3, r=4e-10)])
def test_predictive_laws_follow_the_turntable_circle(law):
    err = _run(law, circle, n=600)
    lag = np.abs(_run(PID(), circle, n=600)[-200:, :2]).max()
    assert np.abs(err[-200:, :2]).max() < 1e-4 < 1e-3 < lag  # < 0.1 mm; PID lags ~1.7 mm


def test_kalman_smooths_noise_better_than_raw():
    noise = 2e-5
    err = _run(Kalman(q=1e-8, r=noise**2), ramp, n=900, noise=noise)
    assert np.sqrt(np.mean(err[-600:, 0] ** 2)) < 0.7 * noise


def _aimed_ahead(law, signal, n, noise=0.0, seed=0):
    """As tracking.track: the image of frame k - 1 acts at frame k and aims at frame k + 1."""
    rng = np.random.default_rng(seed)
    law.reset(signal(0.0))
    errs = []
    for k in range(DELAY, n):
        t_cap, t_now = (k - DELAY) * DT, k * DT
        z = signal(t_cap) + noise * rng.standard_normal(3)
        errs.append(law.update(t_cap, z, signal(t_cap), t_now + DT) - signal(t_now + DT))
    return np.array(errs)[60:]  # after the start-up


def test_default_law_does_not_amplify_estimate_noise():
    # a wide-band law with the two-frame prediction turns white estimate noise into a
    # larger jitter that alternates in sign frame to frame (q = 1e-3: 2.5x, lag-1
    # correlation -0.17), and a coarse model's estimates worsen off its grid node
    sigma = TrackConfig().measurement_noise_m
    err = _aimed_ahead(make_controller(TrackConfig()), lambda t: np.zeros(3), 3000, sigma)
    gain = err[:, :2].std(0) / sigma
    lag1 = [np.corrcoef(e[1:], e[:-1])[0, 1] for e in err[:, :2].T]
    assert np.all(gain < 1.3) and np.all(np.array(lag1) > 0.2), (gain, lag1)
    # ... while it still follows the tracking bench's circle (the desired pose 73 mm
    # from the axis at 30 mm/s) within the lag of a constant-velocity model
    lag = _aimed_ahead(make_controller(TrackConfig()), lambda t: circle(t, 0.073, 0.03 / 0.073), 600)
    assert np.hypot(lag[:, 0], lag[:, 1]).max() < 0.15e-3


def test_hold_keeps_last_reference():
    law = AlphaBeta()
    law.reset(np.zeros(3))
    law.update(0.0, np.array([1e-3, 0, 0]), np.zeros(3), DT)
    r = law.update(DT, np.array([2e-3, 0, 0]), np.zeros(3), 2 * DT)
    np.testing.assert_array_equal(law.hold(10.0), r)


def test_out_of_order_measurement_is_an_error():
    law = AlphaBeta()
    law.reset(np.zeros(3))
    law.update(1.0, np.zeros(3), np.zeros(3), 1.1)
    with pytest.raises(ValueError, match="time order"):
        law.update(0.5, np.zeros(3), np.zeros(3), 1.2)


def test_make_controller_picks_the_configured_law():
    assert isinstance(make_controller(TrackConfig(controller="pid")), PID)
    assert isinstance(make_controller(TrackConfig(controller="alpha_beta")), AlphaBeta)
    assert isinstance(make_controller(TrackConfig(controller="kalman")), Kalman)
