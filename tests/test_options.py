"""One declaration per option: flags, TOML keys and docs come from the config dataclasses."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import pytest

from app.experiments.config import LearnConfig, PositionConfig, SnapshotConfig, TrackConfig
from app.experiments.errors import ConfigError
from app.experiments.option_field import OPTION
from app.experiments.options import (
    add_options,
    options_from_args,
    options_of,
    parse_learn,
    parse_position,
    parse_snapshot,
    parse_track,
    read_options,
    render_docs,
)

DOCS = Path(__file__).resolve().parents[1] / "docs" / "options.md"


def test_committed_docs_match_the_declarations():
    assert DOCS.read_text() == render_docs(), (
        "docs/options.md is stale: python -m app.experiments.options --write docs/options.md"
    )


@pytest.mark.parametrize("cls", [LearnConfig, PositionConfig, TrackConfig, SnapshotConfig])
def test_every_declared_option_is_a_flag_a_key_and_a_docs_row(cls):
    parser = argparse.ArgumentParser()
    add_options(parser, cls)
    flags = {s for a in parser._actions for s in a.option_strings}
    text = render_docs()
    declared = [f for f in dataclasses.fields(cls) if OPTION in f.metadata]
    assert len(declared) == len(options_of(cls)) >= 6
    for s in options_of(cls):
        assert s.flag in flags
        assert f"| `{s.key}` |" in text and f"`{s.field}`" in text


@pytest.mark.parametrize(
    ("parse", "opts", "message"),
    [
        (parse_track, {"noise": "false"}, "noise='false' is invalid: true or false"),
        (parse_position, {"noise": "false"}, "noise='false' is invalid"),
        (parse_position, {"trials": "many"}, "trials='many' is invalid: an integer"),
        (parse_position, {"trials": 2.5}, "trials=2.5 is invalid: an integer"),
        (parse_track, {"kp": "big"}, "kp='big' is invalid: a number"),
        (parse_track, {"controller": "bang"}, "controller='bang' is invalid: one of pid"),
        (parse_track, {"speed": True}, "speed=True is invalid"),
        (parse_track, {"speed": "fast"}, "speed: cannot read 'fast'"),
        (parse_track, {"sped": "5cm/s"}, "unknown track option(s): sped"),
        (parse_position, {"closed_loop": "yes"}, "closed_loop='yes' is invalid"),
    ],
)
def test_bad_toml_values_name_the_key(parse, opts, message):
    with pytest.raises(ConfigError) as exc:
        parse(opts)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_cli_errors_name_the_flag():
    with pytest.raises(ConfigError, match="--max-iterations='x' is invalid"):
        parse_position({"max_iterations": "x"}, source="cli")


def test_units_keys_and_switches_reach_the_fields():
    t = parse_track({"speed": "5cm/s", "duration": "500ms", "rate": "60Hz", "lead": "20ms",
                     "measurement_noise": "0.1mm", "controller": "alpha-beta", "noise": False})  # fmt: skip
    assert math.isclose(t.speed_m_s, 0.05) and math.isclose(t.duration_s, 0.5)
    assert (t.frame_rate_hz, t.controller, t.noise) == (60.0, "alpha_beta", False)
    assert math.isclose(t.lead_s, 0.02) and math.isclose(t.measurement_noise_m, 1e-4)
    p = parse_position({"closed_loop": True, "tolerance": "1um", "tolerance_angle": "0.01deg"})
    assert p.mode == "closed_loop" and math.isclose(p.tolerance_m, 1e-6)
    assert math.isclose(p.tolerance_rad, math.radians(0.01))
    assert parse_position({"closed_loop": False}).mode == "single_shot"
    assert parse_position({"mode": "closed-loop"}).mode == "closed_loop"


def test_learn_options_over_the_scene_defaults():
    cfg = parse_learn({"scene": "socket", "range": "1cm,1cm,5deg", "grid": 5, "window": "64"})
    assert cfg.dofs == ("x", "y", "theta") and cfg.grid == (5, 5, 5) and cfg.window_px == 64
    assert math.isclose(cfg.half_range[2], math.radians(5))
    # other DOFs than the scene's: a range and grid for them
    z = parse_learn({"scene": "pcb", "dofs": "x,y,z"})
    assert z.dofs == ("x", "y", "z") and len(z.half_range) == len(z.grid) == 3
    with pytest.raises(ConfigError, match="window=True is invalid"):
        parse_learn({"window": True})


def test_command_line_flags_parse_to_the_same_options():
    parser = argparse.ArgumentParser()
    add_options(parser, PositionConfig)
    args = parser.parse_args(["--trials", "7", "--closed-loop", "--no-noise", "--robust"])
    o = options_from_args(args, PositionConfig)
    assert o == {"trials": "7", "closed_loop": True, "noise": False, "robust": True}
    cfg = parse_position(o, source="cli")
    assert (cfg.trials, cfg.mode, cfg.noise, cfg.robust) == (7, "closed_loop", False, True)
    assert options_from_args(parser.parse_args([]), PositionConfig) == {}
    assert read_options(PositionConfig, {}) == {}


def test_snapshot_options():
    cfg = parse_snapshot({"scene": "socket", "q": "2mm,-1mm,3deg", "turntable": "10deg"})
    assert cfg.q == pytest.approx((0.002, -0.001, math.radians(3)))
    assert cfg.turntable_angle_rad == pytest.approx(math.radians(10))
    with pytest.raises(ConfigError, match="--q: needs X,Y or X,Y,THETA"):
        parse_snapshot({"q": "1,2,3,4"}, source="cli")
    with pytest.raises(ConfigError, match="unknown snapshot option"):
        parse_snapshot({"angle": "3deg"})
