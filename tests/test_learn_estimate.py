"""``LearnConfig.estimate``: the option, its checks, and ``bench dof``'s reuse of a model file.

The learned model is a small scattered one of the synthetic plane written with the
config of a real learn (no simulator): what the bench reuses and how is the point.
"""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from app.cli import main
from app.experiments.config import ConfigError, LearnConfig, config_to_dict
from app.experiments.dof_bench import _reusable
from app.experiments.dof_cases import CASES, stage_config
from app.experiments.learning import METADATA_KEY, load_model
from eigenspace import synthetic as syn
from eigenspace.scattered import sobol_poses


def test_inverse_needs_scattered_poses() -> None:
    cfg = LearnConfig(scene="pcb", sampling="sobol", samples=64, estimate="inverse")
    assert cfg.estimate == "inverse"
    with pytest.raises(ConfigError, match="inverse only with sampling = sobol"):
        LearnConfig(scene="pcb", estimate="inverse")
    with pytest.raises(ConfigError, match="forward or inverse"):
        LearnConfig(scene="pcb", sampling="sobol", samples=64, estimate="sideways")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--estimate", "inverse"], "inverse only with sampling = sobol"),
        (["--sampling", "sobol", "--samples", "64", "--estimate", "up"], "estimate"),
    ],
)
def test_bad_estimate_on_the_command_line_is_one_line_and_exit_2(capsys, tmp_path, args, message):
    assert main(["learn", "--scene", "pcb", *args, "--out", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "m.npz").exists()


def test_the_arm_cascade_takes_the_inverse_estimate_on_its_small_boxes() -> None:
    case = CASES["arm6"]
    # the first move refines on its forward network; every shaped box after it takes q
    # from the inverse network
    assert stage_config(case, case.stages[0]).estimate == "forward"
    assert all(stage_config(case, st).estimate == "inverse" for st in case.stages[1:])


def _model_file(path, config: LearnConfig):
    tex = syn.texture(256, seed=1, blur_px=2.0)
    q = sobol_poses(64, [0.5, 0.5], seed=2)
    views = syn.plane_windows(tex, q, 24, dofs=("x", "y"), supersample=1)
    meta = {METADATA_KEY: config_to_dict(config), "dofs": list(config.dofs)}
    model = eigenspace.fit(syn.to_sensor(views, noise_sigma=1.0, seed=1), poses=q * 1e-3, dims=6,
                           metadata=meta)  # fmt: skip
    return model.save(path)


def test_a_file_differing_in_the_estimate_alone_is_reused_with_it_set(tmp_path) -> None:
    cfg = LearnConfig(scene="pcb", sampling="sobol", samples=64, half_range=(5e-4, 5e-4),
                      window_px=24, dims=6, workers=1)  # fmt: skip
    path = _model_file(tmp_path / "stage.npz", cfg)
    same = _reusable(path, cfg)
    assert same is not None and same.model.estimate == "forward"
    inv_cfg = LearnConfig(**{**cfg.__dict__, "estimate": "inverse"})
    hit = _reusable(path, inv_cfg)
    assert hit is not None and hit.model.estimate == "inverse" and hit.config.estimate == "inverse"
    # saved so: the trial workers load the file, not this object
    again = load_model(path)
    assert again.model.estimate == "inverse" and again.config.estimate == "inverse"
    np.testing.assert_array_equal(again.model.grid_points, same.model.grid_points)
    # anything else learned differently is not reused
    assert _reusable(path, LearnConfig(**{**cfg.__dict__, "dims": 5})) is None
    assert _reusable(tmp_path / "absent.npz", cfg) is None


def test_held_out_fraction_is_checked_and_spans_the_box() -> None:
    from app.experiments.learning import held_out_points

    with pytest.raises(ConfigError, match="held_out_fraction"):
        LearnConfig(scene="pcb", held_out_fraction=0.2)
    base = LearnConfig(scene="pcb", threshold_images=400, half_range=(0.01, 0.01))
    full = LearnConfig(**{**base.__dict__, "held_out_fraction": 1.0})
    assert np.abs(held_out_points(base)).max() <= 0.009
    assert np.abs(held_out_points(full)).max() > 0.0099


def test_the_box_tolerance_is_calibrated_only_on_views_up_to_the_faces(tmp_path) -> None:
    from app.experiments.learning import (
        BOX_TOLERANCE_MARGIN,
        calibrate_on_held_out,
        held_out_points,
    )
    from eigenspace.scattered_locate import box_overshoot

    tex = syn.texture(256, seed=1, blur_px=2.0)
    for frac in (0.9, 1.0):
        cfg = LearnConfig(scene="pcb", sampling="sobol", samples=64, half_range=(5e-4, 5e-4),
                          window_px=24, dims=6, workers=1, threshold_images=30,
                          held_out_fraction=frac)  # fmt: skip
        model = eigenspace.load(_model_file(tmp_path / f"m{frac}.npz", cfg))
        q = held_out_points(cfg) * 1e3  # the synthetic plane's poses are in mm
        views = syn.plane_windows(tex, q, 24, dofs=("x", "y"), supersample=1)
        held = syn.to_sensor(views, noise_sigma=1.0, seed=4)
        out = calibrate_on_held_out(model, held)
        largest = max(loc.distance for loc in out.replace(edge_threshold=None).locate_many(held))
        if frac < 1.0:
            assert out.box_tolerance == model.box_tolerance
            assert out.edge_threshold == pytest.approx(largest)
        else:
            assert out.edge_threshold == pytest.approx(1.5 * largest)
            worst = max(box_overshoot(model, f) for f in model.project_many(held))
            assert out.box_tolerance == pytest.approx(
                max(model.box_tolerance, BOX_TOLERANCE_MARGIN * worst)
            )


def test_a_clamped_estimate_is_acted_on_only_when_the_model_set_its_own_box_test() -> None:
    from types import SimpleNamespace

    from app.experiments.positioning import clamp_calibrated, in_learned_range
    from eigenspace.location import BOX_TOLERANCE_STEPS

    loc = SimpleNamespace(in_range=True, distance=0.01, q=np.array([0.005, 0.0]))
    half = np.array([0.005, 0.005])
    assert not in_learned_range(loc, half)
    assert in_learned_range(loc, half, clamped_ok=True)
    assert not in_learned_range(SimpleNamespace(**{**loc.__dict__, "in_range": False}), half,
                                clamped_ok=True)  # fmt: skip
    assert not clamp_calibrated(SimpleNamespace(box_tolerance=BOX_TOLERANCE_STEPS))
    assert clamp_calibrated(SimpleNamespace(box_tolerance=2 * BOX_TOLERANCE_STEPS))
