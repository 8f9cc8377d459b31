"""Unit parsing of CLI / TOML quantities, and config validation."""

import math

import pytest

from app.experiments.config import (
    LearnConfig,
    PositionConfig,
    TrackConfig,
    config_from_dict,
    config_to_dict,
)
from app.experiments.errors import ConfigError
from app.experiments.units import (
    parse_angle_rad,
    parse_dof_values,
    parse_duration_s,
    parse_int_list,
    parse_length_m,
    parse_rate_hz,
    parse_speed_m_s,
)


@pytest.mark.parametrize(
    ("text", "metres"),
    [("10mm", 0.01), ("1.5cm", 0.015), ("0.01m", 0.01), ("0.01", 0.01), (" 2 mm ", 0.002),
     ("-3mm", -0.003), ("1e-3m", 1e-3), ("250um", 2.5e-4), (0.02, 0.02)],
)  # fmt: skip
def test_lengths(text, metres):
    assert parse_length_m(text) == pytest.approx(metres, rel=1e-12)


@pytest.mark.parametrize(
    ("text", "rad"),
    [
        ("3deg", math.radians(3)),
        ("10", math.radians(10)),
        ("0.1rad", 0.1),
        ("-5 deg", math.radians(-5)),
    ],
)
def test_angles(text, rad):
    assert parse_angle_rad(text) == pytest.approx(rad, rel=1e-12)


def test_speed_duration_rate():
    assert parse_speed_m_s("5cm/s") == pytest.approx(0.05)
    assert parse_speed_m_s("50mm/s") == pytest.approx(0.05)
    assert parse_speed_m_s("0.05") == pytest.approx(0.05)
    assert parse_duration_s("10s") == 10.0
    assert parse_duration_s("500ms") == pytest.approx(0.5)
    assert parse_rate_hz("30Hz") == 30.0
    assert parse_rate_hz("30hz") == 30.0


@pytest.mark.parametrize(
    ("fn", "text", "match"),
    [
        (parse_length_m, "10deg", "unknown unit 'deg'"),
        (parse_length_m, "ten mm", "cannot read"),
        (parse_length_m, "", "cannot read"),
        (parse_angle_rad, "3mm", "unknown unit 'mm'"),
        (parse_speed_m_s, "5cm", "unknown unit 'cm'"),
        (parse_duration_s, "10Hz", "unknown unit"),
        (parse_length_m, "infmm", "cannot read"),
    ],
)
def test_bad_units_name_the_problem(fn, text, match):
    with pytest.raises(ValueError, match=match):
        fn(text)


def test_dof_values_mix_lengths_and_angles():
    v = parse_dof_values("1cm,10mm,10deg", ("x", "y", "theta"))
    assert v == pytest.approx((0.01, 0.01, math.radians(10)))
    assert parse_dof_values("10mm", ("x", "y")) == pytest.approx((0.01, 0.01))
    with pytest.raises(ValueError, match="expected 3 comma-separated values"):
        parse_dof_values("10mm,10mm", ("x", "y", "theta"))
    with pytest.raises(ValueError, match="unknown unit 'deg'"):
        parse_dof_values("10deg,10mm", ("x", "y"))


def test_int_lists():
    assert parse_int_list("21,21", 2, name="grid") == (21, 21)
    assert parse_int_list("11", 3, name="grid") == (11, 11, 11)
    with pytest.raises(ValueError, match="grid needs 2 values"):
        parse_int_list("3,4,5", 2, name="grid")
    with pytest.raises(ValueError, match="integers"):
        parse_int_list("a,b", 2, name="grid")


def test_configs_round_trip_through_dicts():
    for c in (
        LearnConfig(scene="hole-slot", dofs=("x", "y", "theta"), half_range=(0.01, 0.01, 0.1),
                    grid=(5, 5, 5), dims=5),
        PositionConfig(trials=10, mode="closed_loop"),
        TrackConfig(speed_m_s=0.01, controller="kalman"),
    ):  # fmt: skip
        assert config_from_dict(config_to_dict(c)) == c


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dofs": ("x", "q"), "half_range": (0.01, 0.01)}, "dofs"),
        ({"dofs": ("y", "x")}, "order"),
        ({"grid": (2, 21)}, "grid"),
        ({"half_range": (0.01,)}, "half_range"),
        ({"half_range": (0.5, 0.01)}, "half_range"),
        ({"dims": 0}, "dims"),
        ({"grid": (3, 3), "dims": 9}, "fewer than the 9"),
        ({"window_px": 4}, "window_px"),
        ({"prefilter": "median"}, "prefilter"),
    ],
)
def test_learn_config_rejects_bad_fields(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        LearnConfig(**kwargs)


def test_position_and_track_configs_reject_bad_fields():
    with pytest.raises(ConfigError, match="mode"):
        PositionConfig(mode="twice")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="trials"):
        PositionConfig(trials=0)
    with pytest.raises(ConfigError, match="delay_frames"):
        TrackConfig(delay_frames=0)
    with pytest.raises(ConfigError, match="controller"):
        TrackConfig(controller="bang_bang")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="no field"):
        config_from_dict({"type": "TrackConfig", "speed": 1})


def test_configs_are_frozen():
    c = TrackConfig()
    with pytest.raises(AttributeError):
        c.speed_m_s = 1.0  # type: ignore[misc]
    assert TrackConfig(duration_s=2.0, frame_rate_hz=30).n_frames == 60
    assert TrackConfig(duration_s=1.0, settle_s=1.0).effective_settle_s == 0.5


def test_scene_default_prefilter_and_the_way_out():
    from app.experiments.learning import learn_config_for_scene
    from app.experiments.options import parse_learn

    for scene in ("pcb", "hole-slot", "socket"):
        cfg = learn_config_for_scene(scene)
        assert (cfg.prefilter, cfg.prefilter_sigma_px) == ("gaussian", 1.0)
    assert learn_config_for_scene("pcb", prefilter="none").prefilter is None
    assert learn_config_for_scene("pcb").threshold_images == 30  # held-out threshold renders
    assert parse_learn({"scene": "pcb", "threshold_images": 0}).threshold_images == 0
    with pytest.raises(ConfigError, match="threshold_images"):
        parse_learn({"scene": "pcb", "threshold_images": 3})
    assert learn_config_for_scene("pcb", prefilter=None).prefilter == "gaussian"  # None = default
    assert parse_learn({"scene": "pcb"}).prefilter == "gaussian"
    assert parse_learn({"scene": "pcb", "prefilter": "none"}).prefilter is None
    assert parse_learn({"scene": "pcb", "prefilter": "None"}).prefilter is None
    hp = parse_learn({"scene": "pcb", "prefilter": "highpass:4"})
    assert (hp.prefilter, hp.prefilter_sigma_px) == ("highpass", 4.0)
    with pytest.raises(ConfigError, match="prefilter"):
        parse_learn({"scene": "pcb", "prefilter": "gaussian:wide"})
    with pytest.raises(ConfigError, match="prefilter"):
        parse_learn({"scene": "pcb", "prefilter": "median"})


def test_scene_default_auto_exposure_reaches_the_rig():
    from app.experiments.config import LearnConfig
    from app.experiments.learning import learn_config_for_scene, rig_config
    from app.experiments.options import parse_learn

    assert learn_config_for_scene("socket").auto_exposure  # the scene default (docs/robustness.md)
    on = parse_learn({"scene": "socket", "auto_exposure": True})
    assert on.auto_exposure and rig_config(on).auto_exposure
    off = parse_learn({"scene": "socket", "auto_exposure": False})
    assert not off.auto_exposure and not rig_config(off).auto_exposure
    assert not LearnConfig().auto_exposure  # the paper's fixed exposure; old model files
