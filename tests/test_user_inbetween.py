"""Samples between the learning grid's, synthesised from the learning images (--inbetween)."""

import numpy as np
import pytest
from scipy import ndimage

import eigenspace
from app.experiments.config import LearnConfig
from app.experiments.errors import ConfigError
from app.experiments.inbetween import RigidMotion, estimate_motion, refine_model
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


def _views(texture, qs):
    """Two W px windows of a plane seen under q (x, y [m], theta [rad]) with ``TRUE``'s motion."""
    coeffs, scale = texture
    vv, uu = np.mgrid[0:W, 0:W].astype(float)
    out = np.empty((len(qs), 2 * W, W))
    for i, q in enumerate(qs):
        g = TRUE.world(np.asarray(q))
        for k, (ou, ov) in enumerate(OFFSETS):
            pu, pv = uu + ou, vv + ov
            wu = g[0, 0] * pu + g[0, 1] * pv + g[0, 2]
            wv = g[1, 0] * pu + g[1, 1] * pv + g[1, 2]
            img = ndimage.map_coordinates(coeffs, [wv, wu], order=3, mode="grid-wrap",
                                          prefilter=False)  # fmt: skip
            out[i, k * W : (k + 1) * W] = 128.0 + scale * img
    return out


def test_the_views_rigid_motion_is_recovered_from_the_learning_images(texture):
    axes = grid_axes(CONFIG)
    images = _views(texture, syn.grid(*axes))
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
def test_a_finer_synthesised_grid_locates_views_between_the_samples_better(texture):
    axes = grid_axes(CONFIG)
    images = _views(texture, syn.grid(*axes))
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
