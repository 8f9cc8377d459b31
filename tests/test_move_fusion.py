"""The closed loop's fusion of successive estimates (app.experiments.move_fusion)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from app.experiments.config import ConfigError, PositionConfig
from app.experiments.move_fusion import (
    ERROR_COV_KEY,
    STAGE_FUSION_RATIO,
    MoveFusion,
    error_cov_of,
    fuse_stages,
)
from app.experiments.positioning import MOVE_GAIN_KEY, run_trial

SIGMA = 1e-5  # the fake stage's error per DOF [m]


def _stage(cov: np.ndarray | None, gain: np.ndarray | None = None) -> SimpleNamespace:
    meta: dict = {}
    if cov is not None:
        meta[ERROR_COV_KEY] = np.asarray(cov).tolist()
    if gain is not None:
        meta[MOVE_GAIN_KEY] = np.asarray(gain).tolist()
    return SimpleNamespace(metadata=meta)


def test_two_equal_estimates_average_and_the_covariance_halves() -> None:
    r = np.diag([4.0, 1.0])
    f = MoveFusion(2)
    z1 = np.array([1.0, -1.0])
    np.testing.assert_array_equal(f.update(z1, _stage(r)), z1)  # no prior: as located
    f.moved()
    z2 = np.array([0.5, 0.25])
    np.testing.assert_allclose(f.update(z2, _stage(r)), z2 / 2)
    assert f.fused == 1
    f.moved()
    np.testing.assert_allclose(f.update(np.ones(2), _stage(r)), np.ones(2) / 3)  # 1/k gain


def test_a_stage_without_covariance_or_with_a_move_gain_starts_afresh() -> None:
    r = np.eye(2)
    assert error_cov_of(_stage(None)) is None
    assert error_cov_of(_stage(r, gain=np.eye(2))) is None
    for fresh in (_stage(None), _stage(r, gain=np.eye(2))):
        f = MoveFusion(2)
        f.update(np.zeros(2), _stage(r))
        f.moved()
        z = np.array([0.3, 0.1])
        np.testing.assert_array_equal(f.update(z, fresh), z)
        f.moved()
        np.testing.assert_array_equal(f.update(z, _stage(r)), z)  # nor a prior after it
        assert f.fused == 0


def test_no_move_no_prior_and_a_contradicted_estimate_is_not_fused() -> None:
    r = np.eye(3)
    f = MoveFusion(3)
    f.update(np.zeros(3), _stage(r))
    z = np.array([0.2, 0.0, 0.0])
    np.testing.assert_array_equal(f.update(z, _stage(r)), z)  # moved() was not called
    f.moved()
    far = np.array([30.0, 0.0, 0.0])  # 21 sigma of P + R away: the prior is not trusted
    np.testing.assert_array_equal(f.update(far, _stage(r)), far)
    assert f.fused == 0


class _Robot:
    """Moves exactly; its 'image' is the pose itself."""

    def __init__(self) -> None:
        self.q = np.zeros(4)

    def move_to(self, q: np.ndarray) -> None:
        self.q = np.asarray(q, float).copy()

    def hand_q(self, dofs) -> np.ndarray:
        return self.q[: len(dofs)].copy()

    def window(self) -> np.ndarray:
        return self.q[:2].copy()


class _Model:
    """Locates with an error that is a fixed random function of the pose (as a render's),
    and of ``salt`` (models learned apart err apart); its box is +-1 mm."""

    def __init__(self, salt: int = 0) -> None:
        self.metadata = {ERROR_COV_KEY: (SIGMA**2 * np.eye(2)).tolist()}
        self.salt = salt
        self.manifold = SimpleNamespace(lower=np.full(2, -1e-3), upper=np.full(2, 1e-3))

    def locate(self, image: np.ndarray) -> SimpleNamespace:
        key = [int(v) for v in np.round(np.asarray(image) * 1e9)]
        seed = [abs(k) for k in key] + [k < 0 for k in key] + [self.salt]
        e = np.random.default_rng(seed).normal(0, SIGMA, 2)
        return SimpleNamespace(q=np.asarray(image) + e, distance=0.0, in_range=True)


def _final_rms(fuse: bool, trials: int = 150) -> float:
    learn = SimpleNamespace(dofs=("x", "y"), half_range=(1e-3, 1e-3))
    # starts in 90 % of the box: 10 sigma inside it, no estimate beyond its faces
    cfg = PositionConfig(trials=trials, mode="closed_loop", max_iterations=5, tolerance_m=0.0,
                         tolerance_rad=0.0, fuse_moves=fuse, workers=1,
                         range_fraction=0.9)  # fmt: skip
    ends = [run_trial(_Robot(), _Model(), learn, cfg, i).q_end[:2] for i in range(trials)]
    return float(np.sqrt(np.mean(np.square(ends))))


def test_fused_moves_average_the_error_of_independent_locates() -> None:
    plain, fused = _final_rms(False), _final_rms(True)
    assert 0.8 * SIGMA < plain < 1.2 * SIGMA  # each move leaves the last locate's error
    assert fused < 0.6 * SIGMA  # five locates averaged: 1 / sqrt(5) = 0.45 of it


def test_stage_fusion_weighs_each_stage_by_its_covariance() -> None:
    a, b = _stage(np.diag([4.0, 1.0])), _stage(np.eye(2))
    qa, qb = np.array([1.0, 1.0]), np.array([0.0, -1.0])
    # (sum R^-1)^-1 sum R^-1 q: x (1/4 + 0) / (1/4 + 1) = 0.2; y (1 - 1) / 2 = 0
    np.testing.assert_allclose(fuse_stages([(qa, a), (qb, b)]), [0.2, 0.0])
    # a stage whose error is far larger than the decider's is left out
    far = _stage(np.eye(2) * 1.01 * STAGE_FUSION_RATIO)
    np.testing.assert_array_equal(fuse_stages([(qa, far), (qb, b)]), qb)
    # without the decider's covariance, or alone, the decider's q
    np.testing.assert_array_equal(fuse_stages([(qa, a), (qb, _stage(None))]), qb)
    np.testing.assert_array_equal(fuse_stages([(qb, b)]), qb)
    # a stage without one is skipped, the others fused
    np.testing.assert_allclose(fuse_stages([(qa, _stage(None)), (qa, a), (qb, b)]), [0.2, 0.0])


def _cascade_rms(fuse: bool, trials: int = 150) -> float:
    learn = SimpleNamespace(dofs=("x", "y"), half_range=(1e-3, 1e-3))
    cfg = PositionConfig(trials=trials, mode="closed_loop", max_iterations=3, tolerance_m=0.0,
                         tolerance_rad=0.0, fuse_stages=fuse, workers=1,
                         range_fraction=0.9)  # fmt: skip
    coarse, stages = _Model(0), [_Model(1), _Model(2)]
    ends = [run_trial(_Robot(), coarse, learn, cfg, i, fine_model=stages).q_end[:2]
            for i in range(trials)]  # fmt: skip
    return float(np.sqrt(np.mean(np.square(ends))))


def test_fused_stages_average_the_errors_of_the_stages_on_one_image() -> None:
    plain, fused = _cascade_rms(False), _cascade_rms(True)
    assert 0.8 * SIGMA < plain < 1.2 * SIGMA  # the finest stage's error
    assert fused < 0.85 * SIGMA  # two independent stages averaged: 1 / sqrt(2) = 0.71


def test_fuse_moves_must_be_a_bool() -> None:
    with pytest.raises(ConfigError, match="fuse_moves"):
        PositionConfig(fuse_moves="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="fuse_stages"):
        PositionConfig(fuse_stages=1)  # type: ignore[arg-type]
