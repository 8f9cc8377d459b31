"""Samples between the learning grid's, synthesised from the learning images (--inbetween)."""

import dataclasses

import numpy as np
import pytest
from plane_views import plane_windows
from scipy import ndimage

import eigenspace
from app.experiments.config import LearnConfig
from app.experiments.errors import ConfigError
from app.experiments.inbetween import RigidMotion, estimate_motion, estimate_shading, refine_model
from app.experiments.learning import grid_axes, learn_config_for_scene
from eigenspace import synthetic as syn

W = 48
TRUE = RigidMotion((56.0, 190.0), -1.0, np.array([[4000.0, 0.0], [0.0, -4000.0]]))
CONFIG = LearnConfig(
    scene="hole-slot", dofs=("x", "y", "theta"), half_range=(0.002, 0.002, np.radians(2.0)),
    grid=(5, 5, 5), window_px=W, windows=2, window_centers_px=((232.0, 192.0), (296.0, 192.0)),
    dims=8, prefilter=None,
)  # fmt: skip
OFFSETS = [(232.0 - W / 2, 192.0 - W / 2), (296.0 - W / 2, 192.0 - W / 2)]


@pytest.fixture(scope="module")
def texture():
    tex = syn.texture(512, seed=7, blur_px=1.5)
    return ndimage.spline_filter(tex, order=3, mode="grid-wrap"), 40.0 / tex.std()


@pytest.fixture(scope="module")
def grid_views(texture):
    """The views at the learning grid's samples, C order."""
    return _views(texture, syn.grid(*grid_axes(CONFIG)))


def _views(texture, qs):
    """Two W px windows of a plane seen under q (x, y [m], theta [rad]) with ``TRUE``'s motion."""
    return plane_windows(texture, TRUE, OFFSETS, W, qs)


def test_the_views_rigid_motion_is_recovered_from_the_learning_images(grid_views):
    axes = grid_axes(CONFIG)
    images = grid_views
    mot = estimate_motion(CONFIG, images, axes)
    assert mot.roll_sense == pytest.approx(-1.0, abs=0.05)
    np.testing.assert_allclose(mot.translation_px_m, TRUE.translation_px_m, atol=60.0)
    # what the synthesis uses: where a window pixel comes from, half a step away in
    # every DOF, anywhere in the box (the axis and the sense trade off along the lever)
    step = np.array([a[1] - a[0] for a in axes])
    corners = np.array([[0, 0, 1], [W, 0, 1], [0, W, 1], [W, W, 1]], float).T
    worst = 0.0
    for q in syn.grid(*axes)[::7]:
        for off in OFFSETS:
            got = mot.source_map(q, q + step / 2, off) @ corners
            want = TRUE.source_map(q, q + step / 2, off) @ corners
            worst = max(worst, float(np.abs(got - want).max()))
    assert worst < 0.1, worst


@pytest.mark.slow
def test_a_finer_synthesised_grid_locates_views_between_the_samples_better(texture, grid_views):
    axes = grid_axes(CONFIG)
    images = grid_views
    model = eigenspace.fit(images, axes, dims=CONFIG.dims, order=2)
    fine = refine_model(model, CONFIG, images, factor=2)
    assert fine.grid_shape == (9, 9, 9)
    # the rendered samples keep their projections (every second point of the finer grid)
    np.testing.assert_allclose(
        fine.grid_points.reshape(9, 9, 9, -1)[::2, ::2, ::2].reshape(-1, CONFIG.dims),
        model.grid_points, atol=1e-12,
    )  # fmt: skip
    rng = np.random.default_rng(3)
    half = np.asarray(CONFIG.half_range) * 0.9
    q = rng.uniform(-half, half, (40, 3))
    test = _views(texture, q)
    scale = np.array([1e3, 1e3, np.degrees(1.0)])  # mm, mm, deg
    err = {
        name: np.abs(np.array([m.locate(t).q for t in test]) - q) * scale
        for name, m in (("plain", model), ("fine", fine))
    }
    assert err["fine"].mean() < 0.4 * err["plain"].mean(), {k: v.mean(0) for k, v in err.items()}


def test_inbetween_needs_an_x_y_theta_grid():
    with pytest.raises(ConfigError, match="inbetween"):
        learn_config_for_scene("pcb", inbetween=2)
    with pytest.raises(ConfigError, match="inbetween"):
        learn_config_for_scene("hole-slot", inbetween=9)


def _shading(offsets, w):
    """A hand light's fall-off fixed to the sensor (0.75-0.93 over the windows)."""
    out = []
    for ou, ov in offsets:
        vv, uu = np.mgrid[0:w, 0:w].astype(float)
        out.append(1.0 / (1.0 + ((uu + ou - 100.0) ** 2 + (vv + ov - 150.0) ** 2) / 400.0**2))
    return np.concatenate(out, axis=0)


def test_the_sensor_fixed_shading_is_recovered_from_the_learning_images(texture):
    # learning steps of 8 px and 2 deg, as the hole-slot's (with 4 px steps the pairs
    # tell the shading's gradient apart from the texture's too weakly)
    config = dataclasses.replace(CONFIG, half_range=(0.004, 0.004, np.radians(4.0)))
    axes = grid_axes(config)
    qs = syn.grid(*axes)
    shade = _shading(OFFSETS, W)
    # exposure steps of a third of a stop between samples, as the rig's metering gives
    gain = 2.0 ** (np.random.default_rng(1).integers(-1, 2, len(qs)) / 3.0)
    views = _views(texture, qs) * gain[:, None, None]
    got = estimate_shading(config, views * shade, axes, TRUE)
    want = shade / np.exp(np.log(shade).mean())
    # within 0.5 % of a shading that varies by 21 % over the windows
    assert np.abs(got / want - 1.0).max() < 0.005, np.abs(got / want - 1.0).max()
    # without a shading, hardly any is made up
    flat = estimate_shading(config, views, axes, TRUE)
    assert np.abs(flat - 1.0).max() < 0.005, np.abs(flat - 1.0).max()
