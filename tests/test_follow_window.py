"""``LearnConfig.follow_margin_px``: the window that follows the object, as configured."""

from __future__ import annotations

import pytest

from app.cli import main
from app.experiments.errors import ConfigError
from app.experiments.learning import learn_config_for_scene, rig_config


def _sobol(**kw):
    return learn_config_for_scene(
        "pcb", robot="arm6", dofs=("x", "y", "rz"), half_range=(0.002, 0.002, 0.03),
        sampling="sobol", samples=64, grid=(3, 3, 3), window_px=128, **kw,
    )  # fmt: skip


def test_the_camera_renders_the_window_plus_the_margin() -> None:
    cfg = _sobol(follow_margin_px=40)
    assert cfg.render_window_px == 208 and rig_config(cfg).window_px == 208
    assert rig_config(_sobol()).window_px == 128


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"follow_margin_px": 200}, "inside the 384 px sensor height"),
        ({"follow_margin_px": -4}, "follow_margin_px=-4"),
        ({"follow_margin_px": 16, "windows": 2}, "one centred window"),
    ],
)
def test_a_margin_the_window_cannot_follow_in_is_refused(kw, message) -> None:
    with pytest.raises(ConfigError, match=message):
        _sobol(**kw)


def test_a_grid_cannot_follow(capsys) -> None:
    with pytest.raises(ConfigError, match="sobol"):
        learn_config_for_scene("pcb", follow_margin_px=16)
    assert main(["learn", "--scene", "pcb", "--follow", "16", "--out", "/nonexistent/m.npz"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "follow_margin_px=16 is invalid" in err[0]
