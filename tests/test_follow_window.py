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


def test_a_recorded_set_learns_a_window_that_follows_and_locate_finds_it(tmp_path, capsys) -> None:
    """Images on disk (a synthetic plane, 112 px, scattered poses in poses.csv): ``learn
    --images --follow`` learns the 64 px window within 24 px, ``locate`` takes the images."""
    import json

    import numpy as np

    import eigenspace
    from app.experiments.recorded import SetWriter
    from eigenspace import synthetic as syn

    half = np.array([2.0, 2.0, 4.0])  # x, y [mm], rz [deg]
    q = eigenspace.sobol_poses(256, half, seed=0)
    test = np.array([[1.2, -0.7, 2.5], [-1.5, 1.1, -3.0]])
    views = syn.plane_windows(syn.texture(256, seed=3), np.vstack([q, test]), 112,
                              dofs=("x", "y", "rz"), supersample=2, order=1)  # fmt: skip
    images = syn.to_sensor(views, seed=2).astype(np.uint8)
    si = np.array([1e-3, 1e-3, np.pi / 180])
    with SetWriter(tmp_path / "set", ("x", "y", "theta")) as w:
        for img, p in zip(images[: len(q)], q, strict=True):
            w.add(img, p * si)
        files = [str(tmp_path / "set" / w.add(img, p * si, name=f"test_{k}.png"))
                 for k, (img, p) in enumerate(zip(images[len(q):], test, strict=True))]  # fmt: skip
    model = tmp_path / "m.npz"
    assert main(["learn", "--images", str(tmp_path / "set"), "--window", "64", "--follow", "24",
                 "--dims", "12", "--prefilter", "gaussian:2", "--out", str(model),
                 "--run-dir", str(tmp_path / "run")]) == 0  # fmt: skip
    capsys.readouterr()
    out = tmp_path / "loc.json"
    assert main(["locate", "--model", str(model), *files, "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["results"]
    for r, p in zip(rows, test, strict=True):
        assert abs(r["q"]["x_mm"] - p[0]) < 0.05 and abs(r["q"]["y_mm"] - p[1]) < 0.05, r
    # a negative margin: one line, exit 2
    assert main(["learn", "--images", str(tmp_path / "set"), "--follow", "-3",
                 "--out", str(tmp_path / "bad.npz"), "--run-dir", str(tmp_path / "run2")]) == 2  # fmt: skip
    assert "--follow -3" in capsys.readouterr().err


def test_a_cascade_after_a_window_that_follows_sees_the_centre_of_its_render(tmp_path) -> None:
    """The real renderer: a coarse model whose window follows, then a fixed-window stage
    over a smaller box; the camera renders the larger image and the stage locates its
    centre (positioning.centred_for), where its own window was learned."""
    import numpy as np

    from app.experiments.config import PositionConfig
    from app.experiments.learning import LoadedModel, learn
    from app.experiments.positioning import centred_for, position

    def learned(**kw):
        cfg = learn_config_for_scene(
            "pcb", dofs=("x", "y"), sampling="sobol", samples=64, grid=(3, 3), window_px=32,
            dims=6, workers=1, threshold_images=10, **kw,
        )  # fmt: skip
        res = learn(cfg)
        return LoadedModel(res.model, res.config, None)

    coarse = learned(half_range=(0.002, 0.002), follow_margin_px=8)
    fine = learned(half_range=(0.0005, 0.0005))
    big = np.zeros((48, 48))
    assert centred_for(fine.model, big).shape == (32, 32)
    assert centred_for(coarse.model, big) is big
    cascade = coarse.with_stages([fine])
    assert cascade.config.render_window_px == 48  # the camera renders the coarse model's
    res = position(cascade, PositionConfig(mode="closed_loop", trials=3, seed=1, workers=1,
                                           max_iterations=3))  # fmt: skip
    assert res.out_of_range == 0 and len(res.acted) == 3
    assert res.translation_errors_mm.mean() < 0.1


def test_held_out_renders_the_registration_lost_stop_the_learning() -> None:
    """Their d would set the out-of-range threshold so high that every view passed."""
    import numpy as np

    import eigenspace
    from app.experiments.learning import _check_registered
    from eigenspace import synthetic as syn

    q = eigenspace.sobol_poses(64, [1.0, 1.0], seed=0)
    views = syn.plane_windows(syn.texture(128, seed=1), q, 48, dofs=("x", "y"), supersample=1)
    model = eigenspace.fit(views, poses=q, dims=6, registration=eigenspace.Registration(32))
    seen = model.locate(views[5]).distance
    lost = model.locate(np.full((48, 48), 50.0)).distance
    _check_registered(model, np.array([seen]), "held-out")  # nothing lost: no error
    with pytest.raises(ConfigError, match=r"1 of the 2 held-out renders .* cannot be registered"):
        _check_registered(model, np.array([seen, lost]), "held-out")
