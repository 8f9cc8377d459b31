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


def test_learn_and_position_with_a_window_that_follows_on_the_command_line(tmp_path, capsys) -> None:
    """The real renderer: a small x, y, rz model on the arm learned with ``--follow`` is
    learned on the larger renders, and ``position`` renders and locates them alike."""
    import json

    from app.experiments.learning import load_model

    model, out = tmp_path / "m.npz", tmp_path / "pos.json"
    code = main(
        ["learn", "--robot", "arm6", "--scene", "pcb", "--dofs", "x,y,rz",
         "--range", "2mm,2mm,3deg", "--sampling", "sobol", "--samples", "96", "--window", "64",
         "--follow", "16", "--dims", "8", "--workers", "1", "--threshold-images", "10",
         "--out", str(model), "--quiet", "--run-dir", str(tmp_path / "run")]
    )  # fmt: skip
    assert code == 0
    assert "the 64 px window following within 16 px" in capsys.readouterr().out
    loaded = load_model(model)
    assert loaded.model.input_shape == (96, 96) and loaded.model.image_shape == (64, 64)
    assert loaded.config.follow_margin_px == 16
    code = main(["position", "--model", str(model), "--trials", "4", "--json", str(out),
                 "--quiet", "--run-dir", str(tmp_path / "run2")])  # fmt: skip
    assert code == 0
    res = json.loads(out.read_text())
    # single shot from starts within the box: a fraction of it
    assert res["acted"] == 4 and res["translation_error_mm"]["mean"] < 0.5
