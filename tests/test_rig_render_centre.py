"""The rendered window is the pinhole model's, whatever the supersampling.

A window pixel is the area average of ``s`` x ``s`` render samples, so as ``s`` grows the
render tends to the pixel-area integral of the pinhole image that ``Intrinsics`` describes,
and a render at any ``s`` must sit where that limit does.  pybullet's TinyRenderer
evaluates a sample half a sample off its centre (``rig.camera.gl_projection``); left
uncorrected that is 1/(2 s) window pixels along each axis, 0.083 px at 3 against 6.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

import rig
from rig import camera as cam

# the SCARA case's two off-centre windows (the tool point's and the far side's)
CENTRES = ((64.0, 192.0), (448.0, 192.0))
W = 128
REFERENCE_SS = 6  # uncorrected it would still be 1/12 px off; corrected 0


def _shift(ref: np.ndarray, img: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """(du, dv) [px] with img(u, v) ~ ref(u - du, v - dv): Gauss-Newton on the blurred pair.

    The blur takes out the aliasing of nearest-texel texture lookups, which differs
    between supersamplings and biases phase correlation by a few hundredths of a pixel.
    """
    a, b = ndimage.gaussian_filter(ref, sigma), ndimage.gaussian_filter(img, sigma)
    inner = (slice(8, -8), slice(8, -8))
    d = np.zeros(2)
    for _ in range(5):
        moved = ndimage.shift(a, (d[1], d[0]), order=3)
        gv, gu = np.gradient(moved)
        jac = -np.stack([gu[inner].ravel(), gv[inner].ravel()], axis=1)  # d(moved)/d(d)
        d += np.linalg.lstsq(jac, (b - moved)[inner].ravel(), rcond=None)[0]
    return d


def _windows(ss: int) -> np.ndarray:
    config = rig.RigConfig(
        robot="scara", window_px=W, window_centers_px=CENTRES, supersample=ss,
        noise=False, falloff=False,
    )  # fmt: skip
    with rig.World(config) as w:
        w.move_to(np.zeros(4), teleport=True)
        return w.window().astype(np.float64).reshape(len(CENTRES), W, W)


@pytest.fixture(scope="module")
def renders() -> dict[int, np.ndarray]:
    return {ss: _windows(ss) for ss in (1, 2, 3, REFERENCE_SS)}


@pytest.mark.parametrize("ss", [1, 2, 3])
def test_supersampled_renders_sit_where_the_fine_render_does(renders, ss):
    for k in range(len(CENTRES)):
        du, dv = _shift(renders[REFERENCE_SS][k], renders[ss][k])
        # measured (du, dv) of the two windows with the correction: at most 0.022 px;
        # without it (+0.54, -0.39) and (+0.29, -0.40) at 1, (+0.22, -0.17) and (+0.12,
        # -0.16) at 2, (+0.11, -0.08) and (+0.06, -0.08) at 3
        assert abs(du) < 0.03 and abs(dv) < 0.03, (ss, k, du, dv)


def test_the_shift_estimator_sees_a_known_shift(renders):
    ref = renders[REFERENCE_SS][0]
    moved = ndimage.shift(ref, (0.1, -0.05), order=3)  # (rows, columns)
    du, dv = _shift(ref, moved)
    assert du == pytest.approx(-0.05, abs=0.005) and dv == pytest.approx(0.1, abs=0.005)


@pytest.mark.parametrize("ss", [1, 2, 3])
def test_projection_puts_tinyrenderers_samples_on_the_pinhole_rays(ss):
    """TinyRenderer's viewport: NDC (-1, 1) -> (0, W) with y up, the triangle evaluated
    at the integer point (i, H - 1 - j) for row j from the top.  Through
    ``gl_projection`` that point must be the ray of the sample's centre, and the
    samples of a window pixel must average to ``window_geometry``'s ray."""
    geom = cam.window_geometry(CENTRES[1], W, ss)
    K = geom.K
    P = np.asarray(geom.proj).reshape(4, 4, order="F")
    i = np.arange(K.width)
    j = np.arange(K.height)
    x_ndc = 2.0 * i / K.width - 1.0
    y_ndc = 2.0 * (K.height - 1 - j) / K.height - 1.0
    # GL eye coordinates (x, -v, -1) per unit depth: x_ndc = P00 u - P02, y_ndc = -P11 v - P12
    u = (x_ndc + P[0, 2]) / P[0, 0]
    v = -(y_ndc + P[1, 2]) / P[1, 1]
    np.testing.assert_allclose(u, (i + 0.5 - K.cx) / K.fx, atol=1e-12)
    np.testing.assert_allclose(v, (j + 0.5 - K.cy) / K.fy, atol=1e-12)
    np.testing.assert_allclose(u.reshape(W, ss).mean(axis=1), geom.ray_u[0], atol=1e-12)
    np.testing.assert_allclose(v.reshape(W, ss).mean(axis=1), geom.ray_v[:, 0], atol=1e-12)
