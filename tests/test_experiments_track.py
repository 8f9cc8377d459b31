"""Tracking: angle differences wrapped across +-180 deg, the speed's point, the noise seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

import rig
from app.experiments import tracking as track_mod
from app.experiments.config import LearnConfig, TrackConfig
from app.experiments.control import PID, Kalman, pose_difference
from app.experiments.learning import rig_config
from app.experiments.tracking import TrackResult, desired_from_relative, turntable_radius_m
from rig.frames import angle_difference_rad, wrap_angle_rad

DEG = math.pi / 180


@pytest.mark.parametrize(
    ("a_deg", "b_deg", "diff_deg"),
    [(179, -179, -2), (-179, 179, 2), (10, 370, 0), (540, 0, -180), (190, -170, 0), (5, 3, 2)],
)
def test_angle_difference_across_the_wrap(a_deg, b_deg, diff_deg):
    d = float(angle_difference_rad(a_deg * DEG, b_deg * DEG))
    assert d == pytest.approx(diff_deg * DEG, abs=1e-12)
    assert -math.pi <= d < math.pi


def test_wrap_is_elementwise_and_keeps_the_angle():
    a = np.linspace(-20.0, 20.0, 401)
    w = wrap_angle_rad(a)
    assert w.shape == a.shape and np.all((w >= -math.pi) & (w < math.pi))
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))


def test_pose_difference_wraps_theta_only():
    d = pose_difference([0.3, 0.1, 179 * DEG], [0.1, 0.3, -179 * DEG])
    assert d == pytest.approx([0.2, -0.2, -2 * DEG])
    many = pose_difference(np.array([[0, 0, math.pi - 0.01]] * 4), np.array([[0, 0, -math.pi]] * 4))
    assert many.shape == (4, 3) and many[:, 2] == pytest.approx(-0.01)


def test_laws_follow_a_theta_that_crosses_180_deg():
    # the measured theta is read from wrapped joints: it jumps from +180 to -180 deg
    omega, dt = 20 * DEG, 1 / 30
    for law in (Kalman(q=1e-3, r=1e-8), PID()):
        law.reset(np.zeros(3))
        refs = []
        for k in range(120):
            t = k * dt
            true = 170 * DEG + omega * t  # passes 180 deg at t = 0.5 s
            z = np.array([0.0, 0.0, float(wrap_angle_rad(true))])
            hand = np.array([0.0, 0.0, float(wrap_angle_rad(true - 0.5 * DEG))])
            refs.append((true, law.update(t, z, hand, t + dt)[2]))
        err = [abs(float(angle_difference_rad(r, true))) for true, r in refs[30:]]
        assert max(err) < 2 * DEG, (type(law).__name__, max(err))


def test_desired_from_relative_wraps_theta():
    d = desired_from_relative(np.array([0.0, 0.0, -179 * DEG]), np.array([0.0, 0.0, 2 * DEG]))
    assert d[2] == pytest.approx(179 * DEG)


def _result(desired_theta: np.ndarray, actual_theta: np.ndarray) -> TrackResult:
    n = desired_theta.size
    z = np.zeros(n)
    pose = lambda th: np.stack([z, z, th], axis=1)  # noqa: E731
    return TrackResult(
        config=TrackConfig(duration_s=n / 30, settle_s=0.0), learn_config=LearnConfig(),
        t_s=np.arange(n) / 30, desired=pose(desired_theta), actual=pose(actual_theta),
        reference=pose(desired_theta), estimate=pose(desired_theta), distance=z,
        lost=np.zeros(n, bool), error_m=z, render_s=z + 0.01, locate_s=z, control_s=z,
        lost_threshold=1.0, speed_rad_s=0.1, speed_radius_m=0.12,
    )  # fmt: skip


def test_rms_theta_error_across_the_wrap():
    # the table turns 0 -> 270 deg (unwrapped); the joints read it wrapped, 0.2 deg behind
    desired = np.linspace(0, 270 * DEG, 300)
    actual = wrap_angle_rad(desired - 0.2 * DEG)
    js = _result(desired, actual).to_json(series=False)
    assert js["rms_theta_error_deg"] == pytest.approx(0.2, abs=1e-9)
    assert js["speed_radius_mm"] == pytest.approx(120.0)
    assert "socket" in js["speed_point"]


def test_speed_is_the_socket_centres():
    world = rig.World(rig.RigConfig(scene="socket", window_px=32, noise=False))
    try:
        r = turntable_radius_m(world)
        # the README's (and the scene's) 0.12 m: 90 deg of table = 19 cm of travel
        assert r == pytest.approx(rig.scenes.SOCKET_RADIUS, abs=1e-9)
        assert r * math.pi / 2 == pytest.approx(0.188, abs=1e-3)
        # the hand's desired pose is nearer the axis: it moves slower than the set speed
        world.set_turntable_angle(math.pi / 2)
        chord = float(np.linalg.norm(world.target_q()[:2]))
        assert chord / math.sqrt(2) < r
    finally:
        world.close()


def test_track_seed_seeds_the_sensor_noise(monkeypatch):
    learn = LearnConfig(scene="socket", dofs=("x", "y"), grid=(3, 3), dims=2, seed=4)
    assert rig_config(learn, noise_seed=9).noise_seed == 9
    assert rig_config(learn).noise_seed is None and rig_config(learn, noise_seed=9).seed == 4
    seen = []

    class Stop(Exception):
        pass

    def world(cfg):
        seen.append(cfg)
        raise Stop

    monkeypatch.setattr(track_mod.rig, "World", world)
    loaded = track_mod.LoadedModel(model=_FakeModel(), config=learn, path=None)
    for seed in (None, 7):
        with pytest.raises(Stop):
            track_mod.track(loaded, TrackConfig(seed=seed))
    assert [c.noise_seed for c in seen] == [None, 7] and {c.seed for c in seen} == {4}
    with pytest.raises(ValueError, match="seed"):
        TrackConfig(seed=-1)


class _FakeModel:
    threshold = 1.0

    def warm_up(self):
        return self
