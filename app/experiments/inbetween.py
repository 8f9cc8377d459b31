"""Learning images between the grid samples, synthesised from the learning set itself.

The spline manifold (eq. 12) is linear in the images: between two samples it is
a cross-fade of the learning images, not the shifted view, and where a learning
step moves the view by several pixels the cross-fade's projection strays from
the true one.  On the hole-slot (11^3 over +-1 cm / +-10 deg, a 2 mm step is 8 px)
that interpolation error, amplified along the weak y/theta direction, is nearly
all of the two-window error (``app/experiments/windows.py``).

For the SCARA's x, y and theta over a flat top face seen straight down, the view
moves rigidly in the sensor plane: the sensor pixel p sees the object point

    w(q) = R(k theta) (p - a) + a + M (x, y),

with a the roll axis's image, k = +-1 the sense of the roll in the image and M
(2 x 2, px per m) the image of a translation.  These seven numbers are
estimated from the learning images alone (ECC registration of a few neighbouring
samples per window, then least squares; no calibration, no extra renders).  An
image between the samples is then each surrounding sample warped to it, blended
with the grid's multilinear weights, per pixel over the samples whose warped
pixel lies inside their window (a window moved by half a step shows at its
border what only the sample on the other side saw).  The model's eigenspace is
the one of the rendered images; the synthesised images only add projections, on
a grid ``factor`` times finer, through which the spline is fitted.

Two things in the views do not move with the object, and are taken out of the
samples before they are warped and blended:

* the hand light's fall-off, a shading fixed to the sensor (0.77-1.24 over the
  hole-slot's two windows): a warp would carry it along with the object.  It is
  estimated from the learning images too (:func:`estimate_shading`; within 0.1 %
  rms of the renderer's own fall-off on the hole-slot), divided out of every
  sample and multiplied back into every synthesised view;
* the exposure, metered per frame in steps of a third of a stop: neighbouring
  samples can differ by a gain of 26 %, and a blend of raw images weights the
  brighter one more.  Every sample is scaled to the same rms first (the
  eigenspace normalises each image to unit energy anyway).

Measured against noiseless renders at 400 poses between the hole-slot's samples
(11^3 over +-1 cm / +-10 deg, two 128 px windows), as the mean |q| that the
difference of the projections means along the manifold (the noisy learning
images): the synthesis alone 0.072 mm / 0.085 deg (inside half the box
0.035 mm, in its outer fifth 0.088 mm); with the samples at one rms 0.045 mm /
0.053 deg; with the shading too 0.030 mm / 0.035 deg (0.024 mm inside,
0.034 mm in the outer fifth).  The hole's and slot's walls and floors (14 % of
the pixels, which do not move rigidly with the face) are not what limited it:
with their synthesised pixels replaced by the true ones the synthesis alone
gives 0.081 mm / 0.094 deg, no better.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

import rig

from .config import LearnConfig
from .errors import ConfigError

__all__ = [
    "RigidMotion",
    "ShadingField",
    "estimate_motion",
    "estimate_shading",
    "estimate_shading_field",
    "refine_model",
    "synthesise",
]

_RIGID_DOFS = (("x", "y", "theta"), ("x", "y", "z", "theta"))
#: learning images synthesised and projected at once (bounds the memory)
_CHUNK = 256
#: pixels of a warped window closer than this to its border count as unseen (the
#: bicubic kernel reaches 2 px)
_MARGIN_PX = 2.0
#: degree of the polynomial of log shading over the sensor (:func:`estimate_shading`)
_SHADING_DEGREE = 3
#: grey level below which a pixel says nothing about the shading (shadowed walls)
_SHADING_DARK = 24.0
#: blur of both sides of a comparison after the warp: a blur before it would leave the
#: warped side smoother by the interpolation (its sub-pixel phase varies over a rotated
#: window and reads as a shading: 4 % on the test's 48 px views, 0.7 % with the blur after)
_SHADING_BLUR_PX = 1.0


#: the principal point [px] (full sensor), about which a move of the quill scales the view
_PRINCIPAL_PX = np.array([rig.camera.SENSOR_W / 2, rig.camera.SENSOR_H / 2])


def _xyzt(q: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, theta) of a displacement over x, y, theta (z = 0) or x, y, z, theta."""
    v = [float(e) for e in np.asarray(q, float).ravel()]
    if len(v) == 3:
        return v[0], v[1], 0.0, v[2]
    if len(v) == 4:
        return v[0], v[1], v[2], v[3]
    raise ValueError(f"a displacement over x, y, theta or x, y, z, theta, got {len(v)} values")


@dataclass(frozen=True)
class RigidMotion:
    """The view's rigid motion in the sensor plane as a function of q = (x, y, theta).

    Attributes
    ----------
    axis_px : (float, float)
        a, the roll axis's image (u, v) [px], full-sensor coordinates.
    roll_sense : float
        k, the image's rotation per rad of theta (about +-1).
    translation_px_m : ndarray of shape (2, 2)
        M, image motion (u, v) per m of (x, y).
    zoom_per_m : float
        b, the view's scale change per m of z (the quill): at z the pixel p sees what
        the pixel c + (1 + b z) (p - c) saw at z = 0, c the principal point (the
        camera looks straight down at a plane: exact for a pinhole, b = +-1 / the
        working distance); 0 for an x, y, theta grid.
    """

    axis_px: tuple[float, float]
    roll_sense: float
    translation_px_m: np.ndarray
    zoom_per_m: float = 0.0

    def world(self, q: np.ndarray) -> np.ndarray:
        """G(q): homogeneous (3, 3) map from sensor pixels to object-plane pixels at q,
        (x, y, theta) or (x, y, z, theta)."""
        x, y, z, th = _xyzt(q)
        c, s = np.cos(self.roll_sense * th), np.sin(self.roll_sense * th)
        a = np.asarray(self.axis_px, float)
        t = a + self.translation_px_m @ np.array([x, y])
        rot = np.array([[c, -s], [s, c]])
        zoom = 1.0 + self.zoom_per_m * z
        out = np.eye(3)
        out[:2, :2] = zoom * rot
        out[:2, 2] = t + rot @ ((1.0 - zoom) * _PRINCIPAL_PX - a)
        return out

    def source_map(
        self, q_from: np.ndarray, q_to: np.ndarray, offset_px: tuple[float, float]
    ) -> np.ndarray:
        """(2, 3): window pixel p of the view at ``q_to`` -> the pixel of the view at ``q_from``
        that sees the same object point, for a window whose corner is at ``offset_px``."""
        o = np.eye(3)
        o[:2, 2] = offset_px
        h = np.linalg.inv(o) @ np.linalg.inv(self.world(q_from)) @ self.world(q_to) @ o
        return h[:2]


def _window_offsets(config: LearnConfig) -> list[tuple[float, float]]:
    centres = config.window_centers_px or (None,)
    return [rig.camera.window_geometry(c, config.window_px, 1).box_sensor[:2] for c in centres]


def _split(image: np.ndarray, n: int) -> list[np.ndarray]:
    h = image.shape[0] // n
    return [image[k * h : (k + 1) * h] for k in range(n)]


def _ecc(
    template: np.ndarray,
    moved: np.ndarray,
    *,
    scale: bool = False,
    start: np.ndarray | None = None,
) -> np.ndarray | None:
    """Euclidean (or, with ``scale``, affine) (2, 3) W with moved(W p) ~ template(p), or None
    when ECC does not converge; ``start``: the first guess of W (default the identity)."""
    import cv2

    a = cv2.GaussianBlur(template.astype(np.float32), (0, 0), 1.0)
    b = cv2.GaussianBlur(moved.astype(np.float32), (0, 0), 1.0)
    w = np.eye(2, 3, dtype=np.float32) if start is None else np.asarray(start, np.float32).copy()
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-6)
    kind = cv2.MOTION_AFFINE if scale else cv2.MOTION_EUCLIDEAN
    try:
        _, w = cv2.findTransformECC(a, b, w, kind, crit, None, 5)  # type: ignore[call-overload]
    except cv2.error:
        return None
    return np.asarray(w, float)


def _check_rigid(config: LearnConfig) -> None:
    if tuple(config.dofs) not in _RIGID_DOFS or config.scattered:
        raise ConfigError(
            f"inbetween needs a grid over x, y, theta or x, y, z, theta (the SCARA's view "
            f"motion), got dofs {','.join(config.dofs)}"
        )


def estimate_motion(
    config: LearnConfig, images: np.ndarray, axes: tuple[np.ndarray, ...]
) -> RigidMotion:
    """Estimate :class:`RigidMotion` from the learning images (grid in C order over the DOFs).

    Registers the centre sample and two corner samples with their neighbours along
    each DOF, per window, and fits a, k and M (and b, with z) to the registrations
    by robust least squares, then registers every pair again from the fit's
    prediction and fits once more.  Across a step of z the registrations are
    affine (a move of the quill scales the view).
    """
    from scipy.optimize import least_squares

    _check_rigid(config)
    m = len(config.dofs)
    zoom = m == 4
    shape = tuple(len(a) for a in axes)
    grid = images.reshape(*shape, *images.shape[1:])
    offsets = _window_offsets(config)
    n_win = len(offsets)
    mid = tuple(n // 2 for n in shape)
    last = tuple(n - 1 for n in shape)
    pairs = []
    for base, sign in ((mid, 1), (mid, -1), ((0,) * m, 1), (last, -1)):
        for d in range(m):
            other = list(base)
            other[d] += sign
            pairs.append((base, tuple(other)))
    views = []
    for ref, nb in pairs:
        q_ref = np.array([axes[d][ref[d]] for d in range(m)])
        q_nb = np.array([axes[d][nb[d]] for d in range(m)])
        for k, (wa, wb) in enumerate(
            zip(_split(grid[ref], n_win), _split(grid[nb], n_win), strict=True)
        ):
            # affine only across a move of the quill: more freedom is more noise elsewhere
            views.append((q_ref, q_nb, offsets[k], wa, wb, zoom and q_ref[2] != q_nb[2]))

    def register(start: RigidMotion | None) -> list[tuple[Any, ...]]:
        out = []
        for q_ref, q_nb, off, wa, wb, affine in views:
            w0 = None if start is None else start.source_map(q_nb, q_ref, off)
            w = _ecc(wa, wb, scale=affine, start=w0)
            if w is not None:
                out.append((q_ref, q_nb, off, w))
        if len(out) < 2 * m:
            raise ConfigError(
                "inbetween: the learning images could not be registered (too little texture)"
            )
        return out

    obs = register(None)
    # start: the window centres' motion per step from the central registrations
    m0 = np.zeros((2, 2))
    for q_ref, q_nb, _, w in obs[: m * n_win * 2]:
        dq = q_nb - q_ref
        for d in range(2):
            if abs(dq[d]) > 0:
                m0[:, d] += -w[:, 2] / dq[d] / (2 * n_win)

    def motion(p: np.ndarray) -> RigidMotion:
        zoom_b = float(p[7]) if zoom else 0.0
        return RigidMotion((float(p[0]), float(p[1])), float(p[2]), p[3:7].reshape(2, 2), zoom_b)

    def residuals(p: np.ndarray) -> np.ndarray:
        mot = motion(p)
        out = []
        for q_ref, q_nb, off, w in obs:
            # moved(W p) ~ template(p): W maps the view at q_ref to the view at q_nb
            pred = mot.source_map(q_nb, q_ref, off)
            out.append((pred - w).ravel() * np.array([30, 30, 1, 30, 30, 1]))
        return np.concatenate(out)

    # ECC from the identity can settle on a wrong optimum where a step moves the view by
    # 10-15 px (a roll step at the box's corners, through the far window): one such pair
    # among the 64 of a 4-D grid pulled a least-squares fit to a roll of 0.69 per rad and
    # a y scale 11 % short.  So a robust fit (residuals in px, 1 px soft threshold) first,
    # then every pair registered again from its prediction, and fitted again
    scale0 = np.r_[100, 100, 1, np.abs(m0).ravel() + 1e3, [10.0] if zoom else []]
    best = None
    for s in (1.0, -1.0):
        # a roll of one step moves the window centres by ~ step x lever: start the axis far off
        p0 = np.r_[_PRINCIPAL_PX, s, m0.ravel(), [0.0] if zoom else []]
        r = least_squares(residuals, p0, x_scale=scale0, loss="soft_l1", f_scale=1.0)
        if best is None or r.cost < best.cost:
            best = r
    assert best is not None
    obs = register(motion(best.x))
    best = least_squares(residuals, best.x, x_scale=scale0, loss="soft_l1", f_scale=1.0)
    return motion(best.x)


def _sensor_terms(u: np.ndarray, v: np.ndarray, degree: int) -> np.ndarray:
    """(..., T) monomials u^a v^b, 1 <= a + b <= degree, of sensor coordinates scaled to ~[-1, 1]."""
    x = (u - rig.camera.SENSOR_W / 2) / (rig.camera.SENSOR_W / 2)
    y = (v - rig.camera.SENSOR_H / 2) / (rig.camera.SENSOR_W / 2)
    return np.stack(
        [x**a * y**b for n in range(1, degree + 1) for a in range(n, -1, -1) for b in (n - a,)],
        axis=-1,
    )


def _grid_terms(offset_px: tuple[float, float], h: int, w: int, degree: int) -> np.ndarray:
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    return _sensor_terms(uu + offset_px[0], vv + offset_px[1], degree)


def estimate_shading(
    config: LearnConfig,
    images: np.ndarray,
    axes: tuple[np.ndarray, ...],
    motion: RigidMotion,
    *,
    degree: int = _SHADING_DEGREE,
) -> np.ndarray:
    """The sensor-fixed shading S(p) of the windows, estimated from the learning images.

    The hand light moves with the camera: its fall-off multiplies every view by the
    same pattern over the sensor, which a warp of the view would carry along with the
    object.  Where neighbouring samples j, k see one object point at sensor pixels
    p (in k) and s = s(p) (in j, by ``motion``), log I_k(p) - log I_j(s) =
    log S(p) - log S(s) + g_jk (g: the exposure and the light's direction, one per
    pair; I_j warped bicubic, then both sides blurred alike); log S is a polynomial
    of ``degree`` over the sensor, fitted by least squares over the pairs of an
    evenly spread subset of the grid, twice, the second time without the pixels
    whose residual is beyond 3 robust sigmas (the hole's and slot's walls and
    floors, which do not move with the face).

    Returns
    -------
    ndarray of shape (n*w, w), float32
        S over the stacked windows, geometric mean 1 (at z = 0 on an x, y, z, theta
        grid: :func:`estimate_shading_field`).
    """
    return estimate_shading_field(config, images, axes, motion, degree=degree).at(0.0)


@dataclass(frozen=True)
class ShadingField:
    """The sensor-fixed shading over the stacked windows as a function of z.

    log S(p, z) = ``log_s0`` + (z / ``z_half``) ``log_s1``: the hand light sits 60 mm
    beside and below the camera, so a move of the quill changes the light's height
    over the object by more than the camera's (its fall-off over the sensor with it),
    while x, y and theta move camera and light rigidly over the plane and leave it.
    """

    log_s0: np.ndarray
    log_s1: np.ndarray | None = None
    z_half: float = 1.0

    def at(self, z: float) -> np.ndarray:
        """S at the quill's z [m], (n*w, w) float32."""
        log_s = self.log_s0 if self.log_s1 is None else self.log_s0 + (z / self.z_half) * self.log_s1
        return np.exp(log_s - self.log_s0.mean()).astype(np.float32)


def estimate_shading_field(
    config: LearnConfig,
    images: np.ndarray,
    axes: tuple[np.ndarray, ...],
    motion: RigidMotion,
    *,
    degree: int = _SHADING_DEGREE,
) -> ShadingField:
    """:func:`estimate_shading`, with z: log S(p, z) linear in z (:class:`ShadingField`).

    The pairs along z compare the views at two heights, which tells the z term: each
    pair's equation holds log S(p, z_k) - log S(s, z_j).
    """
    import cv2

    m = len(axes)
    zi = list(config.dofs).index("z") if "z" in config.dofs else None
    z_half = float(config.half_range[zi]) if zi is not None else 1.0
    shape = tuple(len(a) for a in axes)
    grid = images.reshape(*shape, *images.shape[1:])
    offsets = _window_offsets(config)
    n_win = len(offsets)
    hw, w = images.shape[1] // n_win, images.shape[2]
    terms = [_grid_terms(off, hw, w, degree) for off in offsets]
    r = int(np.ceil(_MARGIN_PX))
    inside = np.zeros((hw, w), np.float32)
    inside[r : hw - r, r : w - r] = 1.0
    flags = cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP
    picks = [np.unique(np.linspace(0, n - 2, 3).round().astype(int)) for n in shape]
    # every other row and column (neighbouring pixels are alike); every fourth over a
    # 4-D grid's three times as many pairs (bounds the least squares' memory)
    stride = 2 if m == 3 else 4
    rows_a: list[np.ndarray] = []
    rows_b: list[np.ndarray] = []
    pair_of: list[np.ndarray] = []
    n_pairs = 0
    for base in itertools.product(*picks):
        for d in range(m):
            nb = list(base)
            nb[d] += 1
            q_j = np.array([axes[e][base[e]] for e in range(m)])
            q_k = np.array([axes[e][nb[e]] for e in range(m)])
            for j_idx, k_idx, qa, qb in ((tuple(base), tuple(nb), q_j, q_k),
                                         (tuple(nb), tuple(base), q_k, q_j)):  # fmt: skip
                src_all = np.asarray(grid[j_idx], np.float32)
                dst_all = np.asarray(grid[k_idx], np.float32)
                for win, off in enumerate(offsets):
                    rows = slice(win * hw, (win + 1) * hw)
                    mm = motion.source_map(qa, qb, off)
                    warped = cv2.warpAffine(src_all[rows], mm, (w, hw), flags=flags,
                                            borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
                    warped = cv2.GaussianBlur(warped, (0, 0), _SHADING_BLUR_PX)
                    dst = cv2.GaussianBlur(dst_all[rows], (0, 0), _SHADING_BLUR_PX)
                    seen = cv2.warpAffine(inside, mm, (w, hw), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                          borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)  # fmt: skip
                    ok = (seen > 0) & (warped > _SHADING_DARK) & (dst > _SHADING_DARK)
                    sub = np.zeros_like(ok)
                    sub[1::stride, 1::stride] = True
                    vv, uu = np.nonzero(ok & sub)
                    su = mm[0, 0] * uu + mm[0, 1] * vv + mm[0, 2] + off[0]
                    sv = mm[1, 0] * uu + mm[1, 1] * vv + mm[1, 2] + off[1]
                    tk, tj = terms[win][vv, uu], _sensor_terms(su, sv, degree)
                    if zi is None:
                        rows_a.append(tk - tj)
                    else:
                        zk, zj = qb[zi] / z_half, qa[zi] / z_half
                        rows_a.append(np.hstack([tk - tj, zk * tk - zj * tj]))
                    rows_b.append(np.log(dst[vv, uu]) - np.log(warped[vv, uu]))
                    pair_of.append(np.full(len(vv), n_pairs))
                n_pairs += 1
    a = np.concatenate(rows_a)
    b = np.concatenate(rows_b)
    pair = np.concatenate(pair_of)
    keep = np.ones(len(b), bool)
    coef = np.zeros(a.shape[1])
    for _ in range(2):
        # the per-pair constants g_jk are eliminated by centring each pair's rows
        aa, bb, pp = a[keep], b[keep], pair[keep]
        cnt = np.bincount(pp, minlength=n_pairs)[:, None].clip(1)
        am = np.stack([np.bincount(pp, weights=col, minlength=n_pairs) for col in aa.T], axis=1)
        bm = np.bincount(pp, weights=bb, minlength=n_pairs) / cnt[:, 0]
        ac, bc = aa - (am / cnt)[pp], bb - bm[pp]
        coef = np.linalg.lstsq(ac, bc, rcond=None)[0]
        res = b - a @ coef
        gm = np.bincount(pair[keep], weights=res[keep], minlength=n_pairs) / cnt[:, 0]
        res = res - gm[pair]
        sigma = 1.4826 * float(np.median(np.abs(res[keep])))
        keep = np.abs(res) <= 3.0 * sigma
    nt = terms[0].shape[-1]
    log_s0 = np.concatenate([t @ coef[:nt] for t in terms])
    log_s1 = None if zi is None else np.concatenate([t @ coef[nt:] for t in terms])
    return ShadingField(log_s0, log_s1, z_half)


def synthesise(
    motion: RigidMotion,
    corners: list[tuple[np.ndarray, np.ndarray, float]],
    q: np.ndarray,
    offsets: list[tuple[float, float]],
) -> np.ndarray:
    """The view at ``q`` from samples (image (n*w, w), q_j, weight) around it.

    Each sample is warped to q (bicubic); per pixel the weights of the samples that
    saw it (inside their window, ``_MARGIN_PX`` from its border) are renormalised.
    Returns float32 (n*w, w).
    """
    import cv2

    n_win = len(offsets)
    h, w = corners[0][0].shape
    hw = h // n_win
    # "seen": the window's pixels at least _MARGIN_PX inside its border, warped alike
    inside = np.zeros((hw, w), np.float32)
    r = int(np.ceil(_MARGIN_PX))
    inside[r : hw - r, r : w - r] = 1.0
    num = np.zeros((h, w), np.float32)
    den = np.zeros((h, w), np.float32)
    plain = np.zeros((h, w), np.float32)
    flags = cv2.WARP_INVERSE_MAP
    for img, qj, wt in corners:
        for k, off in enumerate(offsets):
            m = motion.source_map(qj, q, off)
            rows = slice(k * hw, (k + 1) * hw)
            src = np.asarray(img[rows], np.float32)
            warped = cv2.warpAffine(src, m, (w, hw), flags=cv2.INTER_CUBIC | flags,
                                    borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
            seen = cv2.warpAffine(inside, m, (w, hw), flags=cv2.INTER_NEAREST | flags,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)  # fmt: skip
            num[rows] += (wt * seen) * warped
            den[rows] += wt * seen
            plain[rows] += wt * warped
    ok = den > 1e-6
    out = plain
    out[ok] = num[ok] / den[ok]
    return out


def _flat_fielded(images: np.ndarray, shading: np.ndarray) -> np.ndarray:
    """The images without the sensor-fixed ``shading``, each scaled to the same rms.

    The exposure is metered per frame and steps by a third of a stop where the
    window's bright percentile crosses a step: neighbouring samples may differ by a
    gain.  The eigenspace normalises every image to unit energy, so the blend of
    the samples around a new pose is formed among images of one energy, as the
    projection sees them (a blend of raw images weights a brighter sample more).
    ``shading``: one (H, W) for all, or one per image (M, H, W).
    """
    flat = images.astype(np.float32) / shading
    rms = np.sqrt(np.mean(np.square(flat, dtype=np.float64), axis=(1, 2)))
    return flat * (float(np.median(rms)) / rms)[:, None, None].astype(np.float32)


def _factors(factor: int | tuple[int, ...], m: int) -> tuple[int, ...]:
    out = (int(factor),) * m if isinstance(factor, int | np.integer) else tuple(map(int, factor))
    if len(out) != m or any(f < 1 for f in out):
        raise ConfigError(f"inbetween factor must be >= 1, one or one per DOF ({m}), got {factor}")
    return out


def refined_axes(
    axes: tuple[np.ndarray, ...], factor: int | tuple[int, ...]
) -> tuple[np.ndarray, ...]:
    """Each axis with ``factor - 1`` equally spaced points inserted in every interval
    (one factor for all axes, or one per axis)."""
    fs = _factors(factor, len(axes))
    return tuple(np.linspace(a[0], a[-1], (len(a) - 1) * f + 1) for a, f in zip(axes, fs, strict=True))


def refine_model(
    model: Any, config: LearnConfig, images: np.ndarray, *, factor: int | tuple[int, ...] = 2
) -> Any:
    """``model`` with its manifold fitted through a ``factor`` times finer grid (see the module doc).

    Parameters
    ----------
    model : eigenspace.EigenspaceModel
        Fitted to ``images`` over ``grid_axes(config)``.
    config : LearnConfig
        x, y, theta or x, y, z, theta on a grid.
    images : ndarray of shape (M, n*w, w)
        The learning images, C order over the grid.
    factor : int or tuple of int
        Grid refinement per axis (2: a sample in the middle of every interval), one
        for all axes or one per DOF.

    Returns
    -------
    eigenspace.EigenspaceModel
        The same eigenspace; ``axes`` and ``grid_points`` on the finer grid, no
        block projections (the robust block method needs the learning images).
    """
    from .learning import grid_axes

    _check_rigid(config)
    m = len(config.dofs)
    fs = np.array(_factors(factor, m))
    axes = grid_axes(config)
    if np.all(fs == 1):
        return model
    motion = estimate_motion(config, images, axes)
    offsets = _window_offsets(config)
    shape = tuple(len(a) for a in axes)
    field = estimate_shading_field(config, images, axes, motion)
    zi = list(config.dofs).index("z") if "z" in config.dofs else None
    if zi is None:
        shade_of = lambda q: field.at(0.0)  # noqa: E731
        per_image: np.ndarray = field.at(0.0)
    else:
        shade_of = lambda q: field.at(float(q[zi]))  # noqa: E731
        by_z = np.stack([field.at(float(z)) for z in axes[zi]])
        per_image = by_z[np.unravel_index(np.arange(len(images)), shape)[zi]]
    grid = _flat_fielded(images, per_image).reshape(*shape, *images.shape[1:])
    del per_image
    fine = refined_axes(axes, tuple(fs))
    fshape = tuple(len(a) for a in fine)
    points = np.empty((int(np.prod(fshape)), model.dims))
    todo: list[tuple[int, np.ndarray]] = []
    originals: list[tuple[int, tuple[int, ...]]] = []
    for flat, idx in enumerate(itertools.product(*(range(n) for n in fshape))):
        if all(i % f == 0 for i, f in zip(idx, fs, strict=True)):
            originals.append((flat, tuple(i // f for i, f in zip(idx, fs, strict=True))))
        else:
            todo.append((flat, np.array(idx)))
    orig_idx = [np.ravel_multi_index(o, shape) for _, o in originals]
    points[[f for f, _ in originals]] = np.asarray(model.grid_points)[orig_idx]

    def one(idx: np.ndarray) -> np.ndarray:
        q = np.array([fine[d][idx[d]] for d in range(m)])
        lo = idx // fs
        t = (idx - lo * fs) / fs
        corners = []
        for bits in itertools.product((0, 1), repeat=m):
            b = np.array(bits)
            if np.any((b == 1) & (t == 0)):
                continue
            wt = float(np.prod(np.where(b == 1, t, 1 - t)))
            j = tuple(int(v) for v in lo + b)
            qj = np.array([axes[d][j[d]] for d in range(m)])
            corners.append((grid[j], qj, wt))
        return synthesise(motion, corners, q, offsets) * shade_of(q)

    for s in range(0, len(todo), _CHUNK):
        chunk = todo[s : s + _CHUNK]
        synth = np.stack([one(idx) for _, idx in chunk])
        points[[f for f, _ in chunk]] = model.project_many(synth)
    state = model.state()
    state.update(axes=fine, grid_points=points, block_points=None)
    return type(model).from_state(state)
