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
from eigenspace.robust import RobustOptions, calibrate_threshold_from_images, locate_robust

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


def errors(model, q, images, robust):
    if robust:
        est = [model.locate_robust(im).q for im in images]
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


@pytest.mark.parametrize("frac", [0.05, 0.10, 0.20])
def test_occlusion_error_stays_within_3x_of_clean(setup, frac):
    model, q, test, other = setup
    rng = np.random.default_rng(5)
    occ = [occlude(im, other, frac, rng) for im in test]
    images = [o for o, _ in occ]
    clean = np.mean(errors(model, q, test, robust=False))
    plain = np.mean(errors(model, q, images, robust=False))
    robust = np.mean(errors(model, q, images, robust=True))
    assert robust <= 3.0 * clean, (frac, clean, plain, robust)
    assert robust < 0.6 * plain, (frac, plain, robust)  # and clearly better than eq. (14)
    # the occluder is found: most of its pixels are rejected, few others are
    recall, spill = [], []
    for im, mask in occ:
        rej = model.locate_robust(im).rejected
        recall.append(rej[mask].mean())
        spill.append(rej[~mask].mean())
    assert np.mean(recall) > 0.8, np.mean(recall)
    assert np.mean(spill) < 0.06, np.mean(spill)


def test_too_much_occlusion_is_not_trusted(setup):
    model, _, test, other = setup
    rng = np.random.default_rng(8)
    # 35%: most of it found and rejected, still trusted; the fit is good
    img, _ = occlude(test[0], other, 0.35, rng)
    res = model.locate_robust(img)
    assert res.trusted and res.in_range and res.rejected_fraction > 0.25
    # beyond half the window the median residual is the occluder's: nothing looks like
    # an outlier, but the residual is far above the model's own, so it is not trusted
    img, _ = occlude(test[0], other, 0.8, rng)
    res = model.locate_robust(img)
    assert res.sigma_ratio > 2.0
    assert not res.trusted and not res.in_range
    # a tight rejected-fraction limit flags the 35% case
    img, _ = occlude(test[0], other, 0.35, rng)
    res = model.locate_robust(img, options=RobustOptions(max_rejected=0.2))
    assert not res.trusted and not res.in_range
    ok = model.locate_robust(test[0])
    assert ok.trusted and ok.in_range and ok.sigma_ratio < 1.5
    assert ok.rejected.shape == (W, W) and ok.rejected.dtype == np.bool_


def test_robust_projection_is_invariant_to_brightness(setup):
    """a_0 absorbs the gain (the robust counterpart of eq. 3)."""
    model, _, test, other = setup
    img, _ = occlude(test[3], other, 0.1, np.random.default_rng(1))
    a = model.locate_robust(img.astype(float))
    b = model.locate_robust(img.astype(float) * 3.7)
    np.testing.assert_allclose(a.q, b.q, atol=1e-9)
    assert np.array_equal(a.rejected, b.rejected)
    assert b.scale == pytest.approx(3.7 * a.scale)


def test_hypotheses_option_and_determinism(setup):
    model, q, test, other = setup
    img, _ = occlude(test[1], other, 0.25, np.random.default_rng(2))
    opt = RobustOptions(hypotheses=8, clean_fraction=0.0, seed=4)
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
    ],
)
def test_bad_options_are_rejected(kwargs):
    with pytest.raises(eigenspace.EigenspaceError, match="RobustOptions"):
        RobustOptions(**kwargs)


def test_bad_images_raise_the_ordinary_errors(setup):
    model = setup[0]
    with pytest.raises(eigenspace.ImageError, match="zero energy"):
        model.locate_robust(np.zeros((W, W)))
    with pytest.raises(eigenspace.ImageError, match="NaN"):
        model.locate_robust(np.full((W, W), np.nan))
    with pytest.raises(eigenspace.ImageError, match="does not match"):
        model.locate_robust(np.ones((W + 1, W)))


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
