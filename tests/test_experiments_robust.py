"""Robust mode of the engine: an occluder pasted into every window (positioning, tracking)."""

import numpy as np
import pytest

import rig
from app import experiments as ex
from app.experiments.config import LearnConfig, PositionConfig, TrackConfig, config_to_dict
from app.experiments.errors import ConfigError
from app.experiments.options import parse_position, parse_track

# as tests/test_experiments_engine.py: +-1 mm at 0.25 mm steps in a 64 px window
PCB = LearnConfig(scene="pcb", dofs=("x", "y"), half_range=(0.001, 0.001), grid=(9, 9),
                  window_px=64, dims=8, workers=1)  # fmt: skip
SIDE = 20  # 20 x 20 of 64 x 64 px: ~10% of the window


@pytest.fixture(scope="module")
def pcb_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("models") / "pcb.npz"
    ex.learn(PCB, out=path)
    return ex.load_model(path)


@pytest.fixture
def occluded(monkeypatch):
    """Every window gets a bright (saturated) square pasted over ~10% of it."""
    plain = rig.World.window

    def window(self):
        img = np.array(plain(self), copy=True)
        img[6 : 6 + SIDE, 30 : 30 + SIDE] = 255
        return img

    monkeypatch.setattr(rig.World, "window", window)


def test_robust_is_validated_and_recorded():
    assert PositionConfig().robust is False and TrackConfig().robust is False
    assert config_to_dict(PositionConfig(robust=True))["robust"] is True
    assert parse_position({"robust": True}).robust is True
    assert parse_track({"robust": True}).robust is True
    with pytest.raises(ConfigError, match="robust"):
        PositionConfig(robust="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="robust"):
        parse_track({"robust": "false"})  # a string is not a switch


def test_robust_positioning_recovers_the_displacement_under_occlusion(pcb_model, occluded):
    cfg = dict(trials=8, workers=1, seed=3, range_fraction=0.8)
    plain = ex.position(pcb_model, PositionConfig(**cfg))
    robust = ex.position(pcb_model, PositionConfig(**cfg, robust=True))
    js = robust.to_json()
    assert js["robust"] is True and js["config"]["robust"] is True
    # the plain locate is thrown off by the patch: flagged out of range or wrong
    plain_bad = [r.out_of_range or r.translation_error_m > 1e-4 for r in plain.records]
    assert sum(plain_bad) >= 6, [(r.out_of_range, r.translation_error_m) for r in plain.records]
    # the robust one rejects the patch and positions to within a fraction of the grid step
    assert robust.out_of_range <= 1
    assert np.median(robust.translation_errors_mm) < 0.05
    assert np.percentile(robust.translation_errors_mm, 95) < 0.1
    rej = js["rejected_fraction"]
    assert 0.05 < rej["mean"] < 0.4, rej  # about the patch's 10% (blocks round it up)
    for r in robust.records:
        assert len(r.rejected_fractions) == len(r.locate_s)
        # each step event carries the fraction of its own locate call
        assert [s.rejected_fraction for s in r.steps] == list(r.rejected_fractions)
    for r, e in zip(robust.records, js["errors"], strict=True):
        assert e["rejected_fraction"] == r.rejected_fractions[0]


def test_untrusted_robust_result_is_not_acted_on(pcb_model, monkeypatch):
    # half the window covered: more than the robust locate may reject, so it is untrusted
    plain = rig.World.window

    def window(self):
        img = np.array(plain(self), copy=True)
        img[:, :36] = 255
        return img

    monkeypatch.setattr(rig.World, "window", window)
    cfg = PositionConfig(trials=1, workers=1, robust=True)
    q0 = np.array([0.0004, -0.0003, 0.0, 0.0])
    with rig.World(ex.learning.rig_config(pcb_model.config)) as world:
        rec = ex.run_trial(world, pcb_model.model, pcb_model.config, cfg, 0, q_start=q0)
        loc = pcb_model.model.locate_robust(world.window())
    assert not (loc.trusted and loc.in_range)
    assert rec.out_of_range and rec.iterations == 0
    np.testing.assert_allclose(rec.q_end, q0, atol=1e-9)  # the robot did not move


def test_plain_positioning_is_unchanged_by_the_default(pcb_model):
    pr = ex.position(pcb_model, PositionConfig(trials=3, workers=1, seed=1))
    js = pr.to_json()
    assert js["robust"] is False and "rejected_fraction" not in js
    assert all(r.rejected_fractions == () for r in pr.records)
    assert all(s.rejected_fraction is None for r in pr.records for s in r.steps)
    assert all("rejected_fraction" not in e for e in js["errors"])
