"""eigenspace.registration.Registrar against synthetic ground truth and against OpenCV.

The scene is a periodic random texture (band-limited noise, or traces and pads
like a circuit board), interpolated by cubic splines, so that an image of it
under any affine map is exact.  The reference is the central 256 px window of
the 384 px image at the identity; the test images are the texture under known
affines (about the image centre: shifts up to 45 px, scales 0.96-1.04, turns
up to 5 deg, shears up to 0.02), 8-bit with Gaussian noise of 2 grey levels,
reference included.  An affine M of the image gives the true warp
M @ [[1, 0, ox], [0, 1, oy], [0, 0, 1]] of the window, (ox, oy) the centred offset.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy import ndimage

from eigenspace import synthetic as syn
from eigenspace.errors import EigenspaceError, ImageError
from eigenspace.registration import Registrar, RegistrationError

OUTER = 384
WINDOW = 256
SIGMA = 4.0
TEXTURE = 640  # the texture's period: larger than every image's footprint on it


def _noise_texture(seed: int) -> np.ndarray:
    t = syn.texture(TEXTURE, seed=seed, blur_px=1.5)
    return ndimage.spline_filter(128.0 + 45.0 * t / t.std(), order=3, mode="grid-wrap")


def _board_texture(seed: int) -> np.ndarray:
    """Buses of parallel 3 px traces at a 9 px pitch and a few pads, blurred by 1 px."""
    rng = np.random.default_rng(seed)
    t = np.full((TEXTURE, TEXTURE), 60.0)
    for _ in range(12):
        y, x = rng.integers(0, TEXTURE, 2)
        n, length, across = rng.integers(6, 16), rng.integers(100, 300), rng.random() < 0.5
        for row in (y + 9 * k + d for k in range(n) for d in range(3)):
            if across:
                t[row % TEXTURE, x : x + length] = 200.0
            else:
                t[y : y + length, row % TEXTURE] = 200.0
    for _ in range(40):
        y, x = rng.integers(0, TEXTURE - 10, 2)
        r = rng.integers(4, 9)
        t[y : y + r, x : x + r] = 140.0
    t = ndimage.gaussian_filter(t, 1.0, mode="wrap")
    return ndimage.spline_filter(t, order=3, mode="grid-wrap")


def _render(coeffs, affine, shape=(OUTER, OUTER), *, noise=2.0, seed=0, gain=1.0, offset=0.0):
    """The image I(x') = gain * texture(M^-1 x') + offset, 8-bit with noise (None: float)."""
    m_inv = np.linalg.inv(np.vstack([affine, [0.0, 0.0, 1.0]]))[:2]
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    # the image's origin sits at the texture's centre less half the image: no wrap in view
    c0 = (TEXTURE - OUTER) / 2.0
    sx = m_inv[0, 0] * xx + m_inv[0, 1] * yy + m_inv[0, 2] + c0
    sy = m_inv[1, 0] * xx + m_inv[1, 1] * yy + m_inv[1, 2] + c0
    img = ndimage.map_coordinates(coeffs, [sy, sx], order=3, mode="grid-wrap", prefilter=False)
    img = gain * img + offset
    return img if noise is None else syn.to_sensor(img, noise_sigma=noise, seed=seed)


def _affine(dx, dy, scale, turn_deg, shear):
    """An affine map of the image about its centre (x right, y down)."""
    c = (OUTER - 1) / 2.0
    t = math.radians(turn_deg)
    lin = scale * np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    lin = lin @ np.array([[1.0, shear], [0.0, 1.0]])
    return np.hstack([lin, (np.array([c + dx, c + dy]) - lin @ [c, c])[:, None]])


IDENTITY = _affine(0.0, 0.0, 1.0, 0.0, 0.0)


def _truth(affine, window=(WINDOW, WINDOW), outer=(OUTER, OUTER)):
    oy, ox = (outer[0] - window[0]) / 2.0, (outer[1] - window[1]) / 2.0
    return affine @ np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])


def _corners(warp, window=(WINDOW, WINDOW)):
    h, w = window
    pts = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], dtype=np.float64)
    return pts @ np.asarray(warp).T


def _corner_error(warp, affine, window=(WINDOW, WINDOW), outer=(OUTER, OUTER)):
    return float(
        np.abs(_corners(warp, window) - _corners(_truth(affine, window, outer), window)).max()
    )


def _affines(n, seed):
    """Random affines over the whole box, the first four at its corners (the hardest)."""
    rng = np.random.default_rng(seed)
    out = [
        _affine(45.0, -45.0, 1.04, 5.0, 0.02),
        _affine(-45.0, 45.0, 0.96, -5.0, -0.02),
        _affine(-45.0, -45.0, 1.04, -5.0, 0.02),
        _affine(45.0, 45.0, 0.96, 5.0, -0.02),
    ]
    while len(out) < n:
        out.append(
            _affine(
                *rng.uniform(-45, 45, 2),
                rng.uniform(0.96, 1.04),
                rng.uniform(-5, 5),
                rng.uniform(-0.02, 0.02),
            )
        )
    return out


def _opencv(reference, image, sigma, search):
    """OpenCV's pair: TM_CCOEFF_NORMED of the central 3/4, then findTransformECC (affine).

    Both on images blurred by cv2.GaussianBlur(sigma).  ECC gets the blurred
    reference's interior only (ceil(3 sigma) px in, as the Registrar's fine step):
    the blurred border of a cut-out window holds reflected pixels, not the scene,
    and with it ECC's scale is off by 0.2 % (corners by 0.2 px).
    """
    h, w = reference.shape
    big_h, big_w = image.shape
    tb = cv2.GaussianBlur(reference.astype(np.float32), (0, 0), sigmaX=sigma)
    ib = cv2.GaussianBlur(image.astype(np.float32), (0, 0), sigmaX=sigma)
    hc, wc = round(0.75 * h), round(0.75 * w)
    y0, x0 = (h - hc) // 2, (w - wc) // 2
    res = cv2.matchTemplate(ib, tb[y0 : y0 + hc, x0 : x0 + wc], cv2.TM_CCOEFF_NORMED)
    res = res.astype(np.float64)
    # res[v, u]: the template's corner at (u, v), a shift of (u - x0 - ox, v - y0 - oy)
    vv, uu = np.mgrid[0 : res.shape[0], 0 : res.shape[1]]
    dy, dx = vv - y0 - (big_h - h) / 2, uu - x0 - (big_w - w) / 2
    res[(np.abs(dy) > search) | (np.abs(dx) > search)] = -2.0
    v, u = np.unravel_index(int(np.argmax(res)), res.shape)

    def peak(a, b, c):
        return 0.5 * (a - c) / (a - 2 * b + c)

    fy = peak(res[v - 1, u], res[v, u], res[v + 1, u])
    fx = peak(res[v, u - 1], res[v, u], res[v, u + 1])
    m = math.ceil(3 * sigma)
    warp = np.array([[1, 0, u + fx - x0 + m], [0, 1, v + fy - y0 + m]], dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-7)
    interior = np.ascontiguousarray(tb[m : h - m, m : w - m])
    _, warp = cv2.findTransformECC(interior, ib, warp, cv2.MOTION_AFFINE, criteria, None, 1)
    warp = warp.astype(np.float64)
    warp[:, 2] -= warp[:, :2] @ [m, m]  # back to the whole window's coordinates
    return warp


@pytest.fixture(scope="module")
def noise_scene():
    coeffs = _noise_texture(1)
    o = (OUTER - WINDOW) // 2
    reference = _render(coeffs, IDENTITY, seed=1000)[o : o + WINDOW, o : o + WINDOW]
    return coeffs, reference, Registrar(reference, (OUTER, OUTER), sigma_px=SIGMA)


def test_recovers_known_affines_to_a_twentieth_of_a_pixel(noise_scene):
    coeffs, _, reg = noise_scene
    errors = []
    for i, affine in enumerate(_affines(10, seed=3)):
        warp, window = reg.register(_render(coeffs, affine, seed=i))
        assert warp.shape == (2, 3) and warp.dtype == np.float64
        assert window.shape == (WINDOW, WINDOW) and window.dtype == np.float64
        errors.append(_corner_error(warp, affine))
        # the parameters are the same displacements, against the centred placement
        p = reg.parameters(warp)
        p_true = reg.parameters(_truth(affine))
        assert np.abs(p - p_true).max() <= errors[-1] + 1e-9
    # measured: max 0.018 px (median 0.014), a limit set by the noise (noise-free: 0.003)
    assert max(errors) < 0.05, errors


def test_gain_and_offset_do_not_bias_the_warp(noise_scene):
    coeffs, _, reg = noise_scene
    errors = [
        _corner_error(reg.register(_render(coeffs, a, seed=20 + i, gain=0.8, offset=10.0))[0], a)
        for i, a in enumerate(_affines(4, seed=4))
    ]
    # measured: max 0.018 px
    assert max(errors) < 0.05, errors


def test_agrees_with_opencv_template_matching_and_ecc(noise_scene):
    coeffs, reference, reg = noise_scene
    plain = Registrar(reference, (OUTER, OUTER), sigma_px=SIGMA)
    plain._correct_blur = False  # OpenCV does not correct the blur's scaling
    same, corrected = [], []
    for i, affine in enumerate(_affines(6, seed=5)):
        image = _render(coeffs, affine, seed=40 + i)
        cv_corners = _corners(_opencv(reference, image, SIGMA, search=64))
        same.append(np.abs(_corners(plain.register(image)[0]) - cv_corners).max())
        corrected.append(np.abs(_corners(reg.register(image)[0]) - cv_corners).max())
    # measured: the same estimator agrees to 0.0014 px (OpenCV: every pixel, float32
    # images and warp; the Registrar ends on every other pixel); with the correction the
    # difference is OpenCV's bias from the blur, max 0.014 px here
    assert max(same) < 0.005, same
    assert max(corrected) < 0.05, corrected


def test_the_blur_correction_removes_the_scaling_bias(noise_scene):
    coeffs = noise_scene[0]
    o = (OUTER - WINDOW) // 2
    # noise-free, reference included, and scaled by 4 %: the blur's bias stands out
    reference = _render(coeffs, IDENTITY, noise=None)[o : o + WINDOW, o : o + WINDOW]
    reg = Registrar(reference, (OUTER, OUTER), sigma_px=SIGMA)
    plain = Registrar(reference, (OUTER, OUTER), sigma_px=SIGMA)
    plain._correct_blur = False
    with_c, without = [], []
    for affine in (_affine(20.0, -10.0, 1.04, 3.0, 0.0), _affine(-15.0, 25.0, 0.96, -4.0, 0.01)):
        image = _render(coeffs, affine, noise=None)
        with_c.append(_corner_error(reg.register(image)[0], affine))
        without.append(_corner_error(plain.register(image)[0], affine))
    # measured: 0.0024 / 0.0014 px with, 0.0105 / 0.0132 px without
    assert max(with_c) < 0.004, with_c
    assert min(without) > 2 * max(with_c), (with_c, without)


def test_window_is_the_image_resampled_bilinearly_at_the_warp(noise_scene):
    coeffs, _, reg = noise_scene
    # shifted beyond the 45 px of the other tests: two corners leave the image by ~5 px
    affine = _affine(55.0, -55.0, 1.04, 5.0, 0.02)
    image = _render(coeffs, affine, seed=60)
    warp, window = reg.register(image)
    # an independent bilinear interpolation, the nearest edge pixel outside the image
    yy, xx = np.mgrid[0:WINDOW, 0:WINDOW].astype(np.float64)
    px = np.clip(warp[0, 0] * xx + warp[0, 1] * yy + warp[0, 2], 0, OUTER - 1)
    py = np.clip(warp[1, 0] * xx + warp[1, 1] * yy + warp[1, 2], 0, OUTER - 1)
    ix = np.minimum(np.floor(px).astype(int), OUTER - 2)
    iy = np.minimum(np.floor(py).astype(int), OUTER - 2)
    fx, fy = px - ix, py - iy
    im = image.astype(np.float64)
    top = im[iy, ix] * (1 - fx) + im[iy, ix + 1] * fx
    bottom = im[iy + 1, ix] * (1 - fx) + im[iy + 1, ix + 1] * fx
    np.testing.assert_allclose(window, top * (1 - fy) + bottom * fy, rtol=0, atol=1e-9)
    assert px.max() == OUTER - 1 and py.min() == 0  # the edge replicated
    # the template pixels outside are left out of the fit: measured 0.012 px
    assert _corner_error(warp, affine) < 0.05


def test_window_matches_opencv_warp_affine(noise_scene):
    coeffs, _, reg = noise_scene
    image = _render(coeffs, _affine(-30.0, 12.0, 0.97, -3.0, 0.0), seed=61)
    warp, window = reg.register(image)
    cv = cv2.warpAffine(
        image.astype(np.float32),
        warp.astype(np.float32),
        (WINDOW, WINDOW),
        flags=cv2.INTER_LINEAR + cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    diff = np.abs(cv[2:-2, 2:-2] - window[2:-2, 2:-2])
    # Measured: max 0.0001 grey levels, mean 2e-5 (0.0013 on other images).  OpenCV
    # computes the sample positions in float32 from the float32 warp (errors of
    # ~3e-5 px at x ~ 300), times the steepest slope here, ~100 grey levels per px:
    # up to 3e-3.  (On a float64 or uint8 image OpenCV rounds the positions to a
    # fixed-point grid instead: ~1 grey level.)
    assert diff.max() < 5e-3, diff.max()
    assert diff.mean() < 5e-4


def test_the_window_follows_the_object(noise_scene):
    coeffs, reference, reg = noise_scene
    affine = _affine(-38.0, 27.0, 1.035, -4.0, 0.0)
    image = _render(coeffs, affine, seed=62)
    _, window = reg.register(image)
    o = (OUTER - WINDOW) // 2
    m = 2  # bilinear interpolation blurs a little; compare the interior of the texture
    followed = np.std(window[m:-m, m:-m] - reference[m:-m, m:-m])
    fixed = np.std(image[o : o + WINDOW, o : o + WINDOW].astype(np.float64) - reference)
    # measured: 3.4 grey levels (the two images' noise, interpolation) against 64 unregistered
    assert followed < 5.0, followed
    assert fixed > 40.0, fixed


def test_reference_pose_at_half_integer_offsets():
    coeffs = _noise_texture(2)
    outer, window = (384, 383), (255, 256)  # offsets (64.5, 63.5): (ox, oy) = (63.5, 64.5)
    big = _render(coeffs, IDENTITY, outer, noise=None)
    # the reference: the texture at the half-integer placement, rendered exactly
    oy, ox = (outer[0] - window[0]) / 2.0, (outer[1] - window[1]) / 2.0
    yy, xx = np.mgrid[0 : window[0], 0 : window[1]].astype(np.float64)
    c0 = (TEXTURE - OUTER) / 2.0
    reference = ndimage.map_coordinates(
        coeffs, [yy + oy + c0, xx + ox + c0], order=3, mode="grid-wrap", prefilter=False
    )
    reg = Registrar(reference, outer, sigma_px=SIGMA)
    assert reg.window_shape == window and reg.outer_shape == outer
    # the displacements from [[1, 0, 63.5], [0, 1, 64.5]]; measured 0.0017 px noise-free
    # (the reference's spline interpolation at half pixels), 0.032 px 8-bit with noise
    clean = reg.parameters(reg.register(big)[0])
    assert np.abs(clean).max() < 0.005, clean
    noisy = reg.parameters(reg.register(syn.to_sensor(big, noise_sigma=2.0, seed=7))[0])
    assert np.abs(noisy).max() < 0.05, noisy
    assert np.array_equal(reg.parameters([[1.0, 0.0, 63.5], [0.0, 1.0, 64.5]]), np.zeros(10))


def test_parameters_are_the_displacements_of_corners_and_centre(noise_scene):
    _, _, reg = noise_scene
    o = (OUTER - WINDOW) / 2.0
    shift = reg.parameters([[1.0, 0.0, o + 3.0], [0.0, 1.0, o - 2.0]])
    assert shift.shape == (10,) and shift.dtype == np.float64
    np.testing.assert_allclose(shift, np.tile([3.0, -2.0], 5), atol=1e-12)
    # a scale by s about the window's centre c: corner k moves by (s - 1)(p_k - c), the centre not
    s, c = 1.02, (WINDOW - 1) / 2.0
    scaled = reg.parameters([[s, 0.0, o + c - s * c], [0.0, s, o + c - s * c]])
    corners = np.array([[0, 0], [WINDOW - 1, 0], [0, WINDOW - 1], [WINDOW - 1, WINDOW - 1], [c, c]])
    np.testing.assert_allclose(scaled, ((s - 1.0) * (corners - c)).reshape(-1), atol=1e-9)
    with pytest.raises(EigenspaceError, match="warp"):
        reg.parameters(np.eye(3))


def test_repeated_traces_with_a_light_blur():
    """A 2 px blur keeps a circuit board's 9 px bus pitch; the coarse blur copes with it."""
    coeffs = _board_texture(1)
    o = (OUTER - WINDOW) // 2
    reference = _render(coeffs, IDENTITY, seed=2000)[o : o + WINDOW, o : o + WINDOW]
    reg = Registrar(reference, (OUTER, OUTER), sigma_px=2.0)
    errors = [
        _corner_error(reg.register(_render(coeffs, a, seed=70 + i))[0], a)
        for i, a in enumerate(_affines(6, seed=6))
    ]
    # measured: max 0.019 px; with 2 px throughout (no coarse blur), the iterations locked
    # onto neighbouring traces (12-14 px off at the corners) in 11 of 60 images like these
    assert max(errors) < 0.05, errors


def test_same_image_same_bits(noise_scene):
    coeffs, reference, reg = noise_scene
    image = _render(coeffs, _affine(11.0, -7.0, 1.01, 2.0, 0.0), seed=80)
    w1, win1 = reg.register(image)
    w2, win2 = reg.register(image.copy())
    w3, win3 = Registrar(reference, (OUTER, OUTER), sigma_px=SIGMA).register(image)
    assert w1.tobytes() == w2.tobytes() == w3.tobytes()
    assert win1.tobytes() == win2.tobytes() == win3.tobytes()
    # a float image of the same grey levels is the same image
    w4, _ = reg.register(image.astype(np.float64))
    assert w4.tobytes() == w1.tobytes()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"outer_shape": (200, 384)}, r"larger than outer_shape"),
        ({"outer_shape": (384,)}, r"outer_shape must be \(H, W\)"),
        ({"sigma_px": 0.0}, r"sigma_px must be a finite number > 0"),
        ({"sigma_px": -1.0}, r"sigma_px must be a finite number > 0"),
        ({"sigma_px": float("nan")}, r"sigma_px must be a finite number > 0"),
        ({"search_px": -1}, r"search_px must be an integer >= 0"),
        ({"max_iter": 0}, r"max_iter must be an integer >= 1"),
        ({"tol_px": 0.0}, r"tol_px must be a finite number > 0"),
        ({"reference": np.zeros((4, 256))}, r"at least 8 x 8"),
        ({"reference": np.full((256, 256), np.nan)}, r"reference contains NaN or inf"),
        ({"reference": np.full((256, 256), 7.0)}, r"reference window is constant"),
    ],
)
def test_bad_construction_is_refused_with_one_clear_line(noise_scene, kwargs, match):
    args = {"reference": noise_scene[1], "outer_shape": (OUTER, OUTER), "sigma_px": SIGMA, **kwargs}
    reference, outer = args.pop("reference"), args.pop("outer_shape")
    with pytest.raises(EigenspaceError, match=match) as info:
        Registrar(reference, outer, **args)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("image", "error", "match"),
    [
        (
            np.zeros((OUTER - 1, OUTER), np.uint8),
            ImageError,
            r"outer shape \(384, 384\), got shape \(383, 384\)",
        ),
        (np.zeros((OUTER, OUTER, 3), np.uint8), ImageError, r"outer shape"),
        (np.full((OUTER, OUTER), np.inf), ImageError, r"NaN or inf"),
        (np.full((OUTER, OUTER), "a"), ImageError, r"integer or float grey levels"),
        (np.full((OUTER, OUTER), 90, np.uint8), RegistrationError, r"no contrast"),
    ],
)
def test_bad_images_are_refused_with_one_clear_line(noise_scene, image, error, match):
    with pytest.raises(error, match=match) as info:
        noise_scene[2].register(image)
    assert isinstance(info.value, EigenspaceError)
    assert "\n" not in str(info.value)


def test_nan_anywhere_in_the_image_is_refused(noise_scene):
    coeffs, _, reg = noise_scene
    image = _render(coeffs, IDENTITY, noise=None)
    image[5, 300] = np.nan
    with pytest.raises(ImageError, match="NaN or inf"):
        reg.register(image)
