"""Several windows (the paper's footnote 1): concatenated windows against one of the same pixels."""

import dataclasses

import numpy as np
import pytest
from scipy import ndimage

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.learnability import learnability

SIGMA = 3.0
ROLL_AXIS = np.array([-200.0, 0.0])  # px from the image centre: the camera sits off the roll axis


def _render(coeffs, scale, poses, centres, w, supersample=2):
    """Windows (side ``w``) at ``centres`` (px from the image centre) of a plane seen under
    (y px, theta deg): the camera turns about ``ROLL_AXIS`` and moves along y; the windows
    are stacked top to bottom, (M, n * w, w)."""
    s = coeffs.shape[0]
    n = w * supersample
    u = (np.arange(n) + 0.5) / supersample - w / 2.0
    yy, xx = np.meshgrid(u, u, indexing="ij")
    out = np.empty((len(poses), len(centres) * w, w))
    for k, (dy, th) in enumerate(poses):
        t = np.deg2rad(th)
        c, s_ = np.cos(t), np.sin(t)
        for i, (cx, cy) in enumerate(centres):
            px, py = xx + cx - ROLL_AXIS[0], yy + cy - ROLL_AXIS[1]
            tx = c * px - s_ * py + ROLL_AXIS[0]
            ty = s_ * px + c * py + ROLL_AXIS[1] + dy
            coords = np.stack([ty + s / 2 - 0.5, tx + s / 2 - 0.5])
            fine = ndimage.map_coordinates(coeffs, coords, order=3, mode="grid-wrap",
                                           prefilter=False)  # fmt: skip
            img = fine.reshape(w, supersample, w, supersample).mean(axis=(1, 3))
            out[k, i * w : (i + 1) * w] = 128.0 + scale * img
    return out


@pytest.fixture(scope="module")
def plane():
    tex = syn.texture(512, seed=4, blur_px=2.0)
    return ndimage.spline_filter(tex, order=3, mode="grid-wrap"), 40.0 / tex.std()


def _run(plane, centres, w):
    coeffs, scale = plane
    ay, at = np.linspace(-4.0, 4.0, 9), np.linspace(-1.5, 1.5, 9)  # px, deg
    clean = _render(coeffs, scale, syn.grid(ay, at), centres, w)
    learn = clean + np.random.default_rng(0).normal(0, SIGMA, clean.shape)
    rep = learnability(learn, (ay, at), lambda x: np.full(x.shape, SIGMA**2), dofs=("y", "theta"))
    model = eigenspace.fit(learn, (ay, at), dims=10, order=2)
    rng = np.random.default_rng(1)
    q = rng.uniform([-3.5, -1.3], [3.5, 1.3], (60, 2))
    test = _render(coeffs, scale, q, centres, w) + rng.normal(0, SIGMA, (60, len(centres) * w, w))
    err = np.abs(np.array([model.locate(t).q for t in test]) - q)
    return rep, err.mean(axis=0)


@pytest.mark.slow
def test_two_windows_beat_one_of_the_same_pixel_count(plane):
    one_rep, one = _run(plane, [(0.0, 0.0)], 48)
    two_rep, two = _run(plane, [(-70.0, 0.0), (70.0, 0.0)], 34)  # 2 x 34^2 ~ 48^2 pixels
    # one window: theta is told from y mostly by the shift it makes, so the information
    # of y and theta is nearly collinear; windows far apart see theta as different shifts
    f = one_rep.fisher
    assert abs(f[0, 1]) / np.sqrt(f[0, 0] * f[1, 1]) > 0.95
    assert two_rep.condition < 0.5 * one_rep.condition
    assert np.all(two_rep.predicted_std < 0.5 * one_rep.predicted_std)
    assert np.all(two < 0.5 * one), (one, two)  # measured: mean |error| per DOF


# ---------------------------------------------------------------- on the rig
def test_rig_stacks_the_windows_each_as_rendered_alone():
    import rig

    centres = ((160.0, 192.0), (352.0, 120.0))
    with rig.World(rig.RigConfig(scene="pcb", window_px=48, window_centers_px=centres)) as w:
        w.move_to([0.001, -0.002, 0.0, 0.0])
        both = w.window()
        boxes = w.capture().window_boxes
    assert both.shape == (96, 48)
    for i, c in enumerate(centres):
        with rig.World(rig.RigConfig(scene="pcb", window_px=48, window_centers_px=(c,))) as w1:
            w1.move_to([0.001, -0.002, 0.0, 0.0])
            one = w1.window()
        # the same pixels up to the sensor noise (seeded by the pose, drawn over the stack)
        assert np.abs(both[48 * i : 48 * (i + 1)].astype(float) - one).mean() < 2.0
    assert [b[:2] for b in boxes] == [(68.0, 84.0), (164.0, 48.0)]  # half-scale full image
    with pytest.raises(ValueError, match="does not fit"):
        rig.RigConfig(window_px=128, window_centers_px=((10.0, 10.0),))


def test_window_at_option_and_a_two_window_model_positions(tmp_path):
    from app import experiments as ex
    from app.experiments.config import PositionConfig
    from app.experiments.options import parse_learn

    cfg = parse_learn({"scene": "pcb", "dofs": "x,y", "range": "1mm,1mm", "grid": "5,5",
                       "window": 48, "dims": 6, "window_at": "160,192;352,120", "workers": 1},
                      source="cli")  # fmt: skip
    assert cfg.window_centers_px == ((160.0, 192.0), (352.0, 120.0)) and cfg.windows == 2
    with pytest.raises(ValueError, match="window_at"):
        parse_learn({"window_at": "160;x"}, source="cli")
    res = ex.learn(cfg, out=tmp_path / "two.npz")
    loaded = ex.load_model(res.path)
    assert loaded.config.window_centers_px == cfg.window_centers_px  # survives the model file
    js = ex.position(loaded, PositionConfig(trials=4, workers=1, seed=2)).to_json()
    assert js["acted"] >= 3 and js["translation_error_mm"]["mean"] < 0.1


def test_window_sums_and_the_pairs_that_fit_apart():
    from app.experiments.windows import _box_sums, _fit_apart, candidate_centres

    assert len(candidate_centres(128)) == 12  # 4 x 3 tiles of the 512 x 384 sensor
    assert candidate_centres(96)[0] == (16.0 + 48.0, 48.0)  # 5 x 4 tiles, centred
    rng = np.random.default_rng(0)
    a = rng.normal(size=(40, 50, 2))
    corners = np.array([[0, 0], [3, 7], [50 - 9, 40 - 9]])
    got = _box_sums(a, corners, 9)
    want = [a[v : v + 9, u : u + 9].sum((0, 1)) for u, v in corners]
    np.testing.assert_allclose(got, want, atol=1e-9)
    # a middle window overlapping both others must not hide the pair that fits apart
    assert _fit_apart([(200.0, 100.0), (140.0, 100.0), (270.0, 100.0)], 128, 2)
    assert not _fit_apart([(200.0, 100.0), (140.0, 100.0), (260.0, 100.0)], 128, 2)


@pytest.mark.slow
def test_windows_n_stay_on_the_top_face_over_the_box():
    import itertools

    import rig
    from app.experiments.config import LearnConfig
    from app.experiments.learning import rig_config, to_full_q
    from app.experiments.windows import candidate_centres, choose_windows

    cfg = LearnConfig(scene="hole-slot", dofs=("x", "y", "theta"),
                      half_range=(0.01, 0.01, np.radians(10.0)), grid=(5, 5, 5), window_px=128,
                      dims=6, windows=2)  # fmt: skip
    tiles = candidate_centres(128)
    rc = dataclasses.replace(rig_config(cfg, noise=False), window_centers_px=tuple(tiles))
    on_face = np.ones(len(tiles), bool)
    with rig.World(rc) as world:
        for signs in [(0, 0, 0), *itertools.product((-1, 1), repeat=3)]:
            world.move_to(to_full_q(np.array(signs) * np.array(cfg.half_range), cfg.dofs))
            on_face &= world.windows_on_object()
    # only the two middle tiles see the block's top face alone over the whole box
    assert [t for t, ok in zip(tiles, on_face, strict=True) if ok] == [(192.0, 192.0),
                                                                       (320.0, 192.0)]  # fmt: skip
    assert set(choose_windows(cfg, 2)) == {(192.0, 192.0), (320.0, 192.0)}
    with pytest.raises(ValueError, match="windows=3"):
        choose_windows(cfg, 3)  # and at q = 0 no third tile sees the face alone either
