"""The 4-DOF (x, y, z, theta) tensor grid: learn and locate on synthetic ground truth.

The SCARA's scara4 case of ``bench dof`` learns its stages as 4-D tensor grids with
the B-spline manifold.  Here the same path runs without the simulator: windows of
a textured plane seen from 120 mm (``eigenspace.synthetic.plane_windows``, the exact
homography, supersampled), 8-bit with noise, under x, y, z and a roll about the
optical axis (the SCARA's theta), learned on a 5 x 5 x 3 x 5 grid.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import eigenspace
from app.experiments.dof_cases import CASES, stage_config
from eigenspace import synthetic as syn

_DOFS = ("x", "y", "z", "rz")
_HALF = np.array([1.0, 1.0, 6.0, 3.0])  # mm, mm, mm, deg
_GRID = (5, 5, 3, 5)


def _render(tex, q, seed):
    cam = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.25)
    return syn.to_sensor(
        syn.plane_windows(tex, q, 32, dofs=_DOFS, camera=cam, supersample=2),
        noise_sigma=2.0,
        seed=seed,
    )


@pytest.fixture(scope="module")
def grid_model():
    tex = syn.texture(512, seed=4, blur_px=2.0)
    axes = [np.linspace(-h, h, n) for h, n in zip(_HALF, _GRID, strict=True)]
    images = _render(tex, syn.grid(*axes), seed=1)
    model = eigenspace.fit(
        images, axes, dims=12, prefilter={"kind": "gaussian", "sigma_px": 1.0}, blocks=0
    )
    rng = np.random.default_rng(7)
    q = rng.uniform(-0.8, 0.8, (24, 4)) * _HALF
    return model, axes, q, _render(tex, q, seed=2)


def test_a_4dof_grid_recovers_off_grid_poses_within_a_fraction_of_a_step(grid_model):
    model, axes, q, test = grid_model
    assert model.layout == "grid" and model.m == 4 and model.grid_shape == _GRID
    est = np.array([model.locate(im).q for im in test])
    step = np.array([a[1] - a[0] for a in axes])
    err_steps = np.abs(est - q) / step
    # interpolation between grid samples: each axis well inside one learning step
    # (0.5 mm in x and y is 2 px; z's 6 mm step scales the view by 5 %)
    assert np.all(err_steps.mean(axis=0) < 0.12), err_steps.mean(axis=0)
    assert np.all(err_steps.max(axis=0) < 0.5), err_steps.max(axis=0)


def test_a_4dof_grid_on_the_grid_is_exact_and_round_trips(grid_model, tmp_path):
    model, axes, _, _ = grid_model
    pts = syn.grid(*axes)
    j = [0, 77, 187, 374]  # corners and the middle of the grid
    for i in j:
        loc = model.locate_point(model.grid_points[i])
        np.testing.assert_allclose(loc.q, pts[i], atol=1e-6 * _HALF.max())
    back = eigenspace.load(model.save(tmp_path / "m4.npz"))
    np.testing.assert_array_equal(back.grid_points, model.grid_points)
    assert back.grid_shape == _GRID


def test_the_scara4_case_learns_grid_stages_through_two_windows():
    case = CASES["scara4"]
    configs = [stage_config(case, st) for st in case.stages]
    for st, cfg in zip(case.stages, configs, strict=True):
        assert cfg.robot == "scara" and cfg.dofs == ("x", "y", "z", "theta")
        assert not cfg.scattered and st.grid is not None and cfg.grid == st.grid
        assert cfg.windows == 2 and cfg.window_centers_px == case.window_centers_px
    # each finer box lies inside the one before it, on every DOF
    for a, b in itertools.pairwise(configs):
        assert all(hb < ha for ha, hb in zip(a.half_range, b.half_range, strict=True))
    assert configs[0].half_range == pytest.approx(case.half_range)


def test_the_scara4_closed_loop_renders_at_the_finest_stages_supersampling():
    from app.experiments.dof_bench import closed_loop_model
    from app.experiments.learning import LoadedModel

    case = CASES["scara4"]
    configs = [stage_config(case, st) for st in case.stages]
    # the coarse stages keep the rig's default; the last one renders finer
    assert all(cfg.supersample is None for cfg in configs[:-1])
    assert configs[-1].supersample == case.stages[-1].supersample == 4
    loaded = [LoadedModel(f"model{k}", cfg, None) for k, cfg in enumerate(configs)]
    closed = closed_loop_model(loaded)
    assert closed.model == "model0" and closed.fine == ("model1", "model2", "model3")
    assert closed.config.supersample == 4
    assert closed.config.half_range == configs[0].half_range and configs[0].supersample is None
    # a cascade learned at one supersampling keeps it
    same = closed_loop_model(loaded[:-1])
    assert same.config == configs[0]


def test_the_scara4_coarse_stage_synthesises_samples_between_its_grids():
    case = CASES["scara4"]
    configs = [stage_config(case, st) for st in case.stages]
    assert configs[0].inbetween_factors == (2, 3, 2, 3)
    # the finer boxes' steps are a few pixels: their grids alone
    assert all(cfg.inbetween_factors == (1, 1, 1, 1) for cfg in configs[1:])
