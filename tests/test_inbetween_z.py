"""--inbetween over x, y, z, theta: the quill's zoom and a shading that changes with z.

A plane seen straight down under the SCARA's four DOFs (``RigidMotion`` with a
zoom about the principal point), rendered exactly by the inverse map, two small
windows; the motion and the hand light's z-dependent fall-off are recovered from
the grid's views alone, and a finer synthesised grid locates views between the
samples better than the learning grid.
"""

import dataclasses

import numpy as np
import pytest
from plane_views import plane_windows
from scipy import ndimage

import eigenspace
from app.experiments.config import LearnConfig
from app.experiments.errors import ConfigError
from app.experiments.inbetween import (
    RigidMotion,
    estimate_motion,
    estimate_shading_field,
    refine_model,
    refined_axes,
)
from app.experiments.learning import grid_axes, learn_config_for_scene
from eigenspace import synthetic as syn

W = 48
# b = 1 / 0.12 m: the rig's working distance
TRUE = RigidMotion((56.0, 190.0), -1.0, np.array([[4000.0, 0.0], [0.0, -4000.0]]), 1 / 0.12)
# 88 px either side of the principal point: a step of z moves them by ~2.5 px
CENTRES = ((168.0, 192.0), (344.0, 192.0))
# the x, y, theta shading test's windows (farther from the roll axis a step of theta moves
# the view by more, and the shading is told apart from the texture less well)
NEAR_CENTRES = ((232.0, 192.0), (296.0, 192.0))
CONFIG = LearnConfig(
    scene="hole-slot", dofs=("x", "y", "z", "theta"),
    half_range=(0.002, 0.002, 0.004, np.radians(2.0)), grid=(5, 5, 3, 5), window_px=W,
    windows=2, window_centers_px=CENTRES, dims=8, prefilter=None,
)  # fmt: skip


def _offsets(centres):
    return [(u - W / 2, v - W / 2) for u, v in centres]


@pytest.fixture(scope="module")
def texture():
    tex = syn.texture(512, seed=7, blur_px=1.5)
    return ndimage.spline_filter(tex, order=3, mode="grid-wrap"), 40.0 / tex.std()


def _views(texture, qs, shade=None, centres=CENTRES):
    """Two W px windows of the plane under q (x, y, z [m], theta [rad]) with ``TRUE``'s motion."""
    out = plane_windows(texture, TRUE, _offsets(centres), W, qs)
    if shade is not None:
        for i, q in enumerate(qs):
            out[i] *= shade(float(q[2]), centres)
    return out


@pytest.fixture(scope="module")
def grid_views(texture):
    return _views(texture, syn.grid(*grid_axes(CONFIG)))


def test_the_world_map_zooms_about_the_principal_point():
    q = np.array([0.0, 0.0, 0.003, 0.0])
    g = TRUE.world(q)
    centre = np.array([256.0, 192.0, 1.0])
    np.testing.assert_allclose(g @ centre, centre, atol=1e-9)  # a pure zoom keeps it
    edge = g @ np.array([356.0, 192.0, 1.0])
    assert edge[0] - 256.0 == pytest.approx(100.0 * (1 + 0.003 / 0.12))
    # without z the map is the x, y, theta one
    q3 = np.array([0.001, -0.002, 0.03])
    np.testing.assert_allclose(TRUE.world(q3), TRUE.world(np.r_[q3[:2], 0.0, q3[2]]))


def test_the_quills_zoom_is_recovered_from_the_learning_images(grid_views):
    axes = grid_axes(CONFIG)
    mot = estimate_motion(CONFIG, grid_views, axes)
    assert mot.zoom_per_m == pytest.approx(TRUE.zoom_per_m, rel=0.05)
    step = np.array([a[1] - a[0] for a in axes])
    corners = np.array([[0, 0, 1], [W, 0, 1], [0, W, 1], [W, W, 1]], float).T
    worst = 0.0
    for q in syn.grid(*axes)[::11]:
        for off in _offsets(CENTRES):
            got = mot.source_map(q, q + step / 2, off) @ corners
            want = TRUE.source_map(q, q + step / 2, off) @ corners
            worst = max(worst, float(np.abs(got - want).max()))
    assert worst < 0.1, worst


def test_a_registration_stuck_at_the_identity_does_not_pull_the_motion(grid_views, monkeypatch):
    """ECC started from the identity may settle there where a step moves the view by 10 px
    or more (a roll step at the box's corner through the far window): one such pair must
    not bend the fitted motion (a least-squares fit on it: roll 0.69 per rad on the rig)."""
    import app.experiments.inbetween as ib

    real = ib._ecc
    calls = {"n": 0}

    def stuck(template, moved, *, scale=False, start=None):
        if start is None:
            calls["n"] += 1
            # the roll pair at the grid's first corner, through the second window
            if calls["n"] == 2 * 8 + 3 * 2 + 1 + 1:
                return np.eye(2, 3)
            return real(template, moved, scale=scale)
        return real(template, moved, scale=scale, start=start)

    monkeypatch.setattr(ib, "_ecc", stuck)
    axes = grid_axes(CONFIG)
    mot = estimate_motion(CONFIG, grid_views, axes)
    assert calls["n"] >= 24
    assert mot.roll_sense == pytest.approx(-1.0, abs=0.02)
    np.testing.assert_allclose(mot.translation_px_m, TRUE.translation_px_m, atol=40.0)
    assert mot.zoom_per_m == pytest.approx(TRUE.zoom_per_m, rel=0.05)


def test_registrations_that_fail_from_the_fits_prediction_are_a_clear_error(
    grid_views, monkeypatch
):
    # the second pass registers every pair again from the first fit's prediction; if
    # too few of those converge, the fit has nothing to stand on: a ConfigError, as in
    # the first pass, not an error from inside the least-squares solver
    import app.experiments.inbetween as ib

    real = ib._ecc

    def fails_from_a_start(template, moved, *, scale=False, start=None):
        return real(template, moved, scale=scale) if start is None else None

    monkeypatch.setattr(ib, "_ecc", fails_from_a_start)
    with pytest.raises(ConfigError, match="could not be registered"):
        estimate_motion(CONFIG, grid_views, grid_axes(CONFIG))


def _shade(z, centres):
    """A fall-off fixed to the sensor whose tilt changes with the quill (log-linear in z)."""
    out = []
    for ou, ov in _offsets(centres):
        vv, uu = np.mgrid[0:W, 0:W].astype(float)
        u, v = (uu + ou - 256.0) / 256.0, (vv + ov - 192.0) / 256.0
        out.append(np.exp(-0.3 * u - 0.2 * v**2 + (z / 0.004) * (0.08 * u + 0.05 * v)))
    return np.concatenate(out, axis=0)


def test_a_shading_that_changes_with_z_is_recovered(texture):
    # steps of 8 px, as in the x, y, theta shading test
    config = dataclasses.replace(
        CONFIG, half_range=(0.004, 0.004, 0.004, np.radians(4.0)), window_centers_px=NEAR_CENTRES
    )
    axes = grid_axes(config)
    qs = syn.grid(*axes)
    gain = 2.0 ** (np.random.default_rng(1).integers(-1, 2, len(qs)) / 3.0)
    views = _views(texture, qs, _shade, NEAR_CENTRES) * gain[:, None, None]
    field = estimate_shading_field(config, views, axes, TRUE)
    for z in (-0.004, 0.0, 0.004):
        want = _shade(z, NEAR_CENTRES)
        got = field.at(z)
        ratio = got / want
        # up to a constant (the images' gain is arbitrary): within 0.5 % of a shading
        # that varies by ~30 % over the windows and by ~15 % between the z extremes
        assert np.abs(ratio / np.exp(np.log(ratio).mean()) - 1).max() < 0.005, z


@pytest.mark.slow
def test_a_finer_synthesised_4dof_grid_locates_views_between_the_samples_better(
    texture, grid_views
):
    axes = grid_axes(CONFIG)
    model = eigenspace.fit(grid_views, axes, dims=CONFIG.dims, order=2)
    fine = refine_model(model, CONFIG, grid_views, factor=(2, 2, 1, 2))
    assert fine.grid_shape == (9, 9, 3, 9)
    assert [len(a) for a in refined_axes(axes, (2, 2, 1, 2))] == [9, 9, 3, 9]
    rng = np.random.default_rng(3)
    half = np.asarray(CONFIG.half_range) * 0.9
    q = rng.uniform(-half, half, (40, 4))
    test = _views(texture, q)
    scale = np.array([1e3, 1e3, 1e3, np.degrees(1.0)])  # mm, mm, mm, deg
    err = {
        name: np.abs(np.array([m.locate(t).q for t in test]) - q) * scale
        for name, m in (("plain", model), ("fine", fine))
    }
    assert err["fine"].mean() < 0.5 * err["plain"].mean(), {k: v.mean(0) for k, v in err.items()}


def test_inbetween_takes_x_y_z_theta_grids_and_not_others():
    cfg = learn_config_for_scene("pcb", dofs=("x", "y", "z", "theta"), grid=(3, 3, 3, 3),
                                 half_range=(0.01, 0.01, 0.005, 0.1), inbetween=2)  # fmt: skip
    assert cfg.inbetween == 2
    with pytest.raises(ConfigError, match="inbetween"):
        learn_config_for_scene("pcb", dofs=("x", "y", "z"), grid=(3, 3, 3),
                               half_range=(0.01, 0.01, 0.005), inbetween=2)  # fmt: skip
    with pytest.raises(ConfigError, match="factor"):
        refined_axes(grid_axes(CONFIG), (2, 2))
