"""eigenspace.robust: occlusion-tolerant projection and held-out threshold calibration.

Ground truth from ``eigenspace.synthetic``: exact Fourier shifts of a
band-limited texture, 8-bit with sigma = 2 grey-level noise; the occluder is
a square patch of *another* texture of the same statistics pasted at a random
place (the hardest kind: same brightness and contrast as the object).
"""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.robust import (
    UNCALIBRATED_MIN_RESIDUAL,
    RobustOptions,
    calibrate_threshold_from_images,
    locate_robust,
)

W = 64


@pytest.fixture(scope="module")
def setup():
    spec = syn.texture_spectrum(128, seed=3, blur_px=1.5)
    ax = np.linspace(-5.0, 5.0, 11)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), W), noise_sigma=2, seed=1)
    model = eigenspace.fit(learn, [ax, ax], dims=12, density=101)
    q = np.random.default_rng(11).uniform(-5.0, 5.0, (30, 2))
    test = syn.to_sensor(syn.shifted_windows(spec, q, W), noise_sigma=2, seed=2)
    other = syn.to_sensor(
        syn.shifted_windows(syn.texture_spectrum(128, seed=99), np.zeros((1, 2)), W),
        noise_sigma=2,
        seed=3,
    )[0]
    return model, q, test, other


def occlude(img, other, frac, rng):
    """Paste a square of ``other`` covering ``frac`` of the window; return (image, mask)."""
    s = round(np.sqrt(frac * img.size))
    y, x = rng.integers(0, img.shape[0] - s + 1), rng.integers(0, img.shape[1] - s + 1)
    out = img.copy()
    out[y : y + s, x : x + s] = other[y : y + s, x : x + s]
    mask = np.zeros(img.shape, bool)
    mask[y : y + s, x : x + s] = True
    return out, mask


def errors(model, q, images, robust, method="auto"):
    if robust:
        opt = RobustOptions(method=method)
        est = [model.locate_robust(im, options=opt).q for im in images]
    else:
        est = [model.locate(im).q for im in images]
    return np.linalg.norm(np.array(est) - q, axis=1)


def test_clean_images_match_the_ordinary_projection(setup):
    model, q, test, _ = setup
    e_plain = errors(model, q, test, robust=False)
    e_rob = errors(model, q, test, robust=True)
    assert np.mean(e_plain) < 0.03
    # no occluder: the robust estimate is as good as eq. (14) (few pixels rejected)
    assert np.mean(e_rob) <= 1.15 * np.mean(e_plain)
    fr = [model.locate_robust(im).rejected_fraction for im in test]
    assert max(fr) < 0.08


@pytest.mark.parametrize("method", ["blocks", "pixels"])
@pytest.mark.parametrize("frac", [0.05, 0.10, 0.20])
def test_occlusion_error_stays_within_3x_of_clean(setup, frac, method):
    model, q, test, other = setup
    rng = np.random.default_rng(5)
    occ = [occlude(im, other, frac, rng) for im in test]
    images = [o for o, _ in occ]
    opt = RobustOptions(method=method)
    clean = np.mean(errors(model, q, test, robust=False))
    plain = np.mean(errors(model, q, images, robust=False))
    robust = np.mean(errors(model, q, images, robust=True, method=method))
    assert robust <= 3.0 * clean, (frac, clean, plain, robust)
    assert robust < 0.6 * plain, (frac, plain, robust)  # and clearly better than eq. (14)
    # the occluder is found: most of its pixels are rejected, few others are
    recall, spill = [], []
    for im, mask in occ:
        rej = model.locate_robust(im, options=opt).rejected
        recall.append(rej[mask].mean())
        spill.append(rej[~mask].mean())
    assert np.mean(recall) > 0.8, np.mean(recall)
    # blocks reject whole 8 x 8 px blocks, so the patch's partly covered border blocks too
    assert np.mean(spill) < (0.15 if method == "blocks" else 0.06), np.mean(spill)


@pytest.mark.parametrize("method", ["blocks", "pixels"])
def test_too_much_occlusion_is_not_trusted(setup, method):
    model, _, test, other = setup
    rng = np.random.default_rng(8)
    opt = RobustOptions(method=method)
    # 25%: found and rejected, still trusted and in range
    img, _ = occlude(test[0], other, 0.25, rng)
    res = model.locate_robust(img, options=opt)
    assert res.method == method
    assert res.trusted and res.in_range and res.rejected_fraction > 0.2
    # most of the window foreign: not trusted, not in range
    img, _ = occlude(test[0], other, 0.8, rng)
    res = model.locate_robust(img, options=opt)
    assert not res.trusted and not res.in_range
    # a tight rejected-fraction limit flags the 25% case
    img, _ = occlude(test[0], other, 0.25, rng)
    res = model.locate_robust(img, options=RobustOptions(method=method, max_rejected=0.15))
    assert not res.trusted and not res.in_range
    ok = model.locate_robust(test[0], options=opt)
    assert ok.trusted and ok.in_range
    assert ok.rejected.shape == (W, W) and ok.rejected.dtype == np.bool_


def test_pixel_method_flags_a_residual_far_above_the_models(setup):
    """Beyond half the window the median residual is the occluder's: nothing looks
    like an outlier, but the residual scale is far above the learning images'."""
    model, _, test, other = setup
    img, _ = occlude(test[0], other, 0.8, np.random.default_rng(8))
    res = model.locate_robust(img, options=RobustOptions(method="pixels"))
    assert res.sigma_ratio > 2.0 and not res.trusted
    assert model.locate_robust(test[0], options=RobustOptions(method="pixels")).sigma_ratio < 1.5


def test_another_object_is_not_trusted_by_the_block_method(setup):
    model = setup[0]
    spec = syn.texture_spectrum(128, seed=321)
    img = syn.to_sensor(syn.shifted_windows(spec, np.zeros((1, 2)), W), seed=9)[0]
    res = model.locate_robust(img)
    assert res.method == "blocks" and not res.in_range
    assert res.sigma_ratio > 5 * model.locate_robust(setup[2][0]).sigma_ratio


@pytest.mark.parametrize("method", ["blocks", "pixels"])
def test_robust_projection_is_invariant_to_brightness(setup, method):
    """The fitted brightness absorbs the gain (the robust counterpart of eq. 3)."""
    model, _, test, other = setup
    img, _ = occlude(test[3], other, 0.1, np.random.default_rng(1))
    opt = RobustOptions(method=method)
    a = model.locate_robust(img.astype(float), options=opt)
    b = model.locate_robust(img.astype(float) * 3.7, options=opt)
    np.testing.assert_allclose(a.q, b.q, atol=1e-7)
    assert np.array_equal(a.rejected, b.rejected)
    assert b.scale == pytest.approx(a.scale)  # of the peak-normalised image


def test_hypotheses_option_and_determinism(setup):
    model, q, test, other = setup
    img, _ = occlude(test[1], other, 0.25, np.random.default_rng(2))
    opt = RobustOptions(method="pixels", hypotheses=8, clean_fraction=0.0, seed=4)
    r1 = locate_robust(model, img, options=opt)
    r2 = locate_robust(model, img, options=opt)
    assert np.array_equal(r1.q, r2.q)
    assert np.linalg.norm(r1.q - q[1]) < 0.2


@pytest.mark.parametrize(
    "kwargs",
    [
        {"cutoff": 0.5},
        {"max_rejected": 1.0},
        {"max_sigma_ratio": 0.0},
        {"hypotheses": -1},
        {"subset": 1},
        {"max_iter": 0},
        {"tol": float("nan")},
        {"spatial": -1},
        {"local_cutoff": 1.0},
        {"method": "magic"},
        {"block_cutoff": 1.0},
        {"candidates": 0},
        {"max_block_residual": 0.0},
    ],
)
def test_bad_options_are_rejected(kwargs):
    with pytest.raises(eigenspace.EigenspaceError, match="RobustOptions"):
        RobustOptions(**kwargs)


@pytest.mark.parametrize("method", ["blocks", "pixels"])
def test_bad_images_raise_the_ordinary_errors(setup, method):
    model = setup[0]
    opt = RobustOptions(method=method)
    with pytest.raises(eigenspace.ImageError, match="zero energy"):
        model.locate_robust(np.zeros((W, W)), options=opt)
    with pytest.raises(eigenspace.ImageError, match="NaN"):
        model.locate_robust(np.full((W, W), np.nan), options=opt)
    with pytest.raises(eigenspace.ImageError, match="does not match"):
        model.locate_robust(np.ones((W + 1, W)), options=opt)
    with pytest.raises(eigenspace.ImageError, match="dtype"):
        model.locate_robust(np.ones((W, W), dtype=bool), options=opt)


def test_blocks_need_a_model_with_block_projections(setup):
    model = setup[0].replace(block_points=None)
    with pytest.raises(eigenspace.EigenspaceError, match="block projections"):
        model.locate_robust(setup[2][0], options=RobustOptions(method="blocks"))
    assert model.locate_robust(setup[2][0]).method == "pixels"  # auto falls back


def test_threshold_from_held_out_images_separates_another_object(setup):
    model, _, test, _ = setup
    cal = calibrate_threshold_from_images(model, test[:20], quantile=1.0, margin=1.5)
    assert cal.threshold == pytest.approx(1.5 * cal.distances.max())
    assert cal.heuristic == model.threshold
    m2 = model.replace(threshold=cal.threshold)
    # held-in images of the same distribution: in range
    assert all(m2.locate(im).in_range for im in test[20:])
    # other textures anywhere: out of range
    for seed in range(5):
        spec = syn.texture_spectrum(128, seed=200 + seed)
        img = syn.to_sensor(syn.shifted_windows(spec, np.zeros((1, 2)), W), seed=seed)[0]
        assert not m2.locate(img).in_range
    with pytest.raises(eigenspace.EigenspaceError, match="at least 10"):
        calibrate_threshold_from_images(model, test[:5])
    with pytest.raises(eigenspace.EigenspaceError, match="margin"):
        calibrate_threshold_from_images(model, test, margin=0.5)
    with pytest.raises(eigenspace.EigenspaceError, match="quantile"):
        calibrate_threshold_from_images(model, test, quantile=0.0)


def test_block_projections_survive_save_and_load(setup, tmp_path):
    model, _, test, other = setup
    path = model.save(tmp_path / "m.npz")
    loaded = eigenspace.load(path)
    assert loaded.block_points is not None and loaded.residual_rms is not None
    np.testing.assert_array_equal(loaded.block_points, model.block_points)
    img, _ = occlude(test[4], other, 0.1, np.random.default_rng(3))
    a, b = model.locate_robust(img), loaded.locate_robust(img)
    np.testing.assert_array_equal(a.q, b.q)
    assert np.array_equal(a.rejected, b.rejected)
    # the block shares sum to the ordinary projection (eq. 14 is linear in the pixels)
    e = model.eigenvectors.reshape(model.dims, -1)
    x = model.grid_points[7] + e @ model.mean
    np.testing.assert_allclose(model.block_points[7].sum(axis=0), x, atol=1e-5)


def _directions(n, lo, hi, half, rng):
    """(n, 2) shifts whose largest |q_j| / half is uniform in [lo, hi] (random direction)."""
    u = rng.uniform(-1.0, 1.0, (n, 2))
    u /= np.max(np.abs(u), axis=1, keepdims=True)
    return u * rng.uniform(lo, hi, (n, 1)) * half


@pytest.fixture(scope="module")
def calibrated(setup):
    """The texture model with its threshold calibrated for the robust projection."""
    model, _, test, _ = setup
    cal = calibrate_threshold_from_images(model, test[:20], robust=True)
    return model.replace(threshold=cal.threshold)


def test_a_view_just_outside_the_box_is_flagged_by_the_robust_locate(setup, calibrated):
    """1.1-1.3x the half range: the block fit follows the spline past the box edge
    (``extrapolate``) instead of fitting the edge with the new strip rejected."""
    spec = syn.texture_spectrum(128, seed=3, blur_px=1.5)
    rng = np.random.default_rng(4)
    q_out = _directions(20, 1.1, 1.3, 5.0, rng)
    q_in = _directions(20, 0.8, 0.95, 5.0, rng)  # as close to the edge, inside
    out = syn.to_sensor(syn.shifted_windows(spec, q_out, W), noise_sigma=2, seed=7)
    inside = syn.to_sensor(syn.shifted_windows(spec, q_in, W), noise_sigma=2, seed=8)
    res_out = [calibrated.locate_robust(im) for im in out]
    assert not any(r.in_range for r in res_out)
    # the fit ended past the box (by more than box_tolerance = 0.25 learning steps of 1 px)
    beyond = np.array([np.max(np.abs(r.block_q)) - 5.0 for r in res_out])
    assert np.all(beyond > 0.25), beyond
    # the true excess is 0.5-1.5 px; the fit may go at most `extrapolate` = 1 step past
    assert np.all(beyond <= 1.0 + 1e-9)
    res_in = [calibrated.locate_robust(im) for im in inside]
    assert all(r.in_range for r in res_in)
    err = np.linalg.norm(np.array([r.q for r in res_in]) - q_in, axis=1)
    assert err.max() < 0.2, err
    # clamped to the box (extrapolate=0) the block fit stops at the edge
    clamped = calibrated.locate_robust(out[0], options=RobustOptions(extrapolate=0.0))
    assert np.max(np.abs(clamped.block_q)) <= 5.0 + 1e-12


@pytest.mark.parametrize(("frac", "least"), [(0.10, 8), (0.20, 6)])
def test_occluded_in_range_views_are_located_and_in_range(setup, calibrated, frac, least):
    """The out-of-range tests do not turn occluded in-range views into false alarms.

    The occluder is a texture of the same statistics (the hardest kind).  8 and 6 of
    these 10 views stay in range, as many as before the out-of-range tests existed;
    the blocks the patch covers in part are rejected by hysteresis (``border_cutoff``):
    without it 5 and 3 (``border_cutoff=1``).  Located, they all are."""
    _, q, test, other = setup
    rng = np.random.default_rng(12)
    images = [occlude(im, other, frac, rng)[0] for im in test[20:]]
    res = [calibrated.locate_robust(im) for im in images]
    assert sum(r.in_range for r in res) >= least, [r.in_range for r in res]
    err = np.linalg.norm(np.array([r.q for r in res]) - q[20:], axis=1)
    assert np.median(err) < 0.05 and err.max() < 0.3, err
    assert min(r.information for r in res) > 0.5


def test_a_view_whose_features_are_covered_is_not_trusted():
    """A dark disk on a faint texture: almost all pose information is in the disk's
    blocks.  Cover the disk and the blocks left carry little of it (``information``
    low, not trusted); a foreign patch of the same size on the background leaves the
    pose well determined."""
    from scipy import ndimage

    s = 128
    yy, xx = np.mgrid[:s, :s] - s / 2
    tex = np.real(np.fft.ifft2(syn.texture_spectrum(s, seed=4, blur_px=1.0)))
    disk = ndimage.gaussian_filter((np.hypot(yy - 4, xx + 3) < 11).astype(float), 1.5)
    base = 0.15 * tex / tex.std() - disk
    spec, con = np.fft.fft2(base), 70 * base.std()
    ax = np.linspace(-6.0, 6.0, 9)
    learn = syn.to_sensor(
        syn.shifted_windows(spec, syn.grid(ax, ax), W, contrast=con), noise_sigma=2, seed=1
    )
    model = eigenspace.fit(learn, [ax, ax], dims=10, density=81)
    q = np.random.default_rng(11).uniform(-6.0, 6.0, (30, 2))
    test = syn.to_sensor(syn.shifted_windows(spec, q, W, contrast=con), noise_sigma=2, seed=2)
    model = model.replace(
        threshold=calibrate_threshold_from_images(model, test[:20], robust=True).threshold
    )
    other = syn.to_sensor(
        syn.shifted_windows(syn.texture_spectrum(128, seed=99), np.zeros((1, 2)), W), seed=3
    )[0]
    for im, (dx, dy) in zip(test[20:], q[20:], strict=True):
        cy, cx = round(W / 2 + 4 + dy), round(W / 2 - 3 + dx)  # the disk's centre
        covered = im.copy()
        covered[max(cy - 14, 0) : cy + 14, max(cx - 14, 0) : cx + 14] = int(np.median(im))
        r = model.locate_robust(covered)
        assert r.information < 0.5 and not r.trusted and not r.in_range, r.information
        oy, ox = (0 if cy > W / 2 else W - 24), (0 if cx > W / 2 else W - 24)
        patched = im.copy()
        patched[oy : oy + 24, ox : ox + 24] = other[oy : oy + 24, ox : ox + 24]
        r = model.locate_robust(patched)
        assert r.information > 0.7 and r.trusted and r.in_range, r.information
        assert np.linalg.norm(r.q - (dx, dy)) < 0.3


@pytest.mark.parametrize(
    "kwargs",
    [
        {"min_information": 1.0},
        {"min_information": -0.1},
        {"extrapolate": -1.0},
        {"extrapolate": 4.0},
        {"distance_group": 0},
        {"block_tol": 0.0},
        {"border_cutoff": 0.0},
        {"border_cutoff": 1.5},
        {"min_residual": -0.1},
        {"min_residual": 1.0},
        {"min_residual": float("nan")},
    ],
)
def test_bad_detection_options_are_rejected(kwargs):
    with pytest.raises(eigenspace.EigenspaceError, match="RobustOptions"):
        RobustOptions(**kwargs)


def test_distance_group_must_divide_the_block_grid(setup):
    model, _, test, _ = setup
    with pytest.raises(eigenspace.EigenspaceError, match="distance_group"):
        model.locate_robust(test[0], options=RobustOptions(distance_group=3))
    # 1 (block by block) and 8 (the whole window, eq. 15) are both valid
    a = model.locate_robust(test[0], options=RobustOptions(distance_group=1))
    b = model.locate_robust(test[0], options=RobustOptions(distance_group=8))
    assert a.in_range and b.in_range
    assert a.distance >= b.distance * 0.5  # block by block nothing cancels
    # d is the residual scaled to the whole window: / sqrt(trusted fraction)
    assert a.distance == pytest.approx(a.block_distance / np.sqrt(1.0 - a.rejected_fraction))


# ------------------------------------------------------------ views that are not the object
def _blank_views(mean, rng):
    """An empty table: flat and with a smooth gradient of the object's mean grey, noise 2."""
    _, xw = np.mgrid[0:W, 0:W]
    flat = mean + rng.normal(0.0, 2.0, (W, W))
    ramp = mean + 0.3 * (xw - W / 2) + rng.normal(0.0, 2.0, (W, W))
    return [np.clip(v, 0, 255).round().astype(np.uint8) for v in (flat, ramp)]


@pytest.mark.parametrize("method", ["blocks", "pixels"])
def test_blank_and_foreign_views_are_not_in_range(setup, method):
    model, _, test, other = setup
    opt = RobustOptions(method=method)
    cal = calibrate_threshold_from_images(model, test[:20], robust=True, options=opt)
    rng = np.random.default_rng(21)
    foreign = syn.to_sensor(
        syn.shifted_windows(syn.texture_spectrum(128, seed=42), rng.uniform(-5, 5, (4, 2)), W),
        noise_sigma=2,
        seed=9,
    )
    for m in (model, model.replace(threshold=cal.threshold)):
        for im in [*_blank_views(float(test.mean()), rng), other, *foreign]:
            r = m.locate_robust(im, options=opt)
            assert not r.in_range, (method, r.distance, m.threshold, r.residual, r.sigma_ratio)
        # while held-out views of the object are all in range (occluded ones: below, and
        # test_occluded_in_range_views_are_located_and_in_range)
        held = test[20:]
        assert sum(m.locate_robust(im, options=opt).in_range for im in held) == len(held)


def test_residual_ratio_is_about_one_for_views_of_the_object(setup):
    """The residual test keeps views of the object, clean and occluded: they leave about
    the learning images' own reconstruction residual (``model.residual_rms``)."""
    model, _, test, other = setup
    rng = np.random.default_rng(3)
    clean = [model.locate_robust(im) for im in test]
    occ = [model.locate_robust(occlude(im, other, 0.2, rng)[0]) for im in test]
    for r in clean + occ:
        assert 0.5 < r.residual < 1.6, r.residual
        assert r.residual >= UNCALIBRATED_MIN_RESIDUAL and r.trusted  # an uncalibrated model
    pix = [model.locate_robust(im, options=RobustOptions(method="pixels")) for im in test]
    assert min(r.sigma_ratio for r in pix) > 0.5


@pytest.mark.parametrize("method", ["blocks", "pixels"])
def test_a_view_without_the_objects_detail_is_not_trusted(setup, method):
    """An image the K eigenimages represent exactly -- the model's own reconstruction of a
    learning pose, c + E^T f_j, without the detail (texture that moves) every learning
    image has -- sits on the manifold: d, the box and the information tests accept it.
    Only the residual test (``min_residual``) tells it lacks the object's detail, as an
    empty table behind a faint object does on the rig's socket scene."""
    model, *_ = setup
    for j in (37, 60, 84):  # interior learning poses
        smooth = (model.mean + model.grid_points[j] @ model._eigenvectors).reshape(W, W) * 1e3
        off = model.locate_robust(smooth, options=RobustOptions(method=method, min_residual=0.0))
        assert off.in_range and off.trusted  # every other test accepts it
        r = model.locate_robust(smooth, options=RobustOptions(method=method))
        ratio = r.residual if method == "blocks" else r.sigma_ratio
        assert ratio < 0.1, ratio
        assert not r.trusted and not r.in_range
        np.testing.assert_allclose(r.q, off.q)  # the estimate itself is unchanged
