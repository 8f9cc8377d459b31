"""Where to put several windows (the paper's footnote 1).

"The contents of several windows of fixed sizes and shapes, scattered in the
image, can be concatenated and treated as a single window."  The whole
sensor is rendered noiselessly at q = 0 and one learning step either side of
it along each DOF (as 128 px tiles, which cover the 512 x 384 sensor
exactly); the central differences under the rig's sensor-noise model give,
per pixel, the Fisher information of q it holds (mm and deg units), and box
sums of it (summed-area tables) give each candidate window's information.
The candidates tile the sensor with non-overlapping windows; N of them are
picked so that the smallest eigenvalue of their summed information (the
weakest direction in q) is largest: every pair is scored, further windows
are added greedily.

Which windows are candidates, when the scene says where the object's flat top
face is: those that see only that face over the whole box (at q = 0 and at
every corner of the box), else, when fewer than N such windows fit, those
that see only the face at q = 0.  An edge against the table holds much
information, but its appearance jumps as the edge crosses the window and the
manifold interpolates it poorly.  Measured on the hole-slot (11^3 over
+-1 cm / +-10 deg, 10-D, two 128 px windows, single shot): two windows that
see only the face at q = 0 but cross its edge at the box's corners, placed far
apart for the rotation signal, gave 0.27 mm / 0.27 deg ((120, 76) and
(392, 308), 200 trials) and 0.47 mm / 0.71 deg ((128, 112) and (152, 304)),
against 0.075 mm / 0.089 deg (300 trials) for the two middle tiles, which stay
on the face over the whole box.

Why tiles and not a finer lattice of placements: the information at q = 0
does not rank what limits these windows.  Their error is the manifold's
interpolation error between the learning samples along the weak y/theta
direction, fifty times the Cramer-Rao bound (0.0015 mm / 0.0015 deg for the
middle tiles), and it doubles towards the box's faces (0.051 mm mean for
trials inside half the box, 0.108 mm in its outer tenth).  On an 8 px lattice
the pair with the largest weakest-direction information, (184, 152) and
(312, 184), has 7 % more of it than the middle tiles and measured 0.084 mm /
0.098 deg on the same 300 trials; a cubic B-spline manifold on the middle
tiles gave 0.075 mm / 0.086 deg (median 0.041 mm against 0.046 mm).

What does not lower it (the middle tiles, the first 300 trials of ``bench user``,
single shot): a wider Gaussian prefilter makes it worse (sigma 1 / 3 / 6 px:
0.078 / 0.082 / 0.117 mm, 0.094 / 0.097 / 0.135 deg): the ten eigenvectors are
already smooth in q, and the blur lowers the weak direction's derivative more
than the interpolation error.  Iterating the refinement to convergence changes
nothing (0.0718 against 0.0717 mm on noiseless renders).  Noiseless renders give
0.072 mm, renders within 0.02 learning steps of a grid point 0.016 mm and mid-cell
renders 0.083 mm: the error is the manifold's between the samples, and twice as
large in the grid's outer cells (tangential part of the residual 1.2e-3 against
5.7e-4 inside, worst along theta) as inside.  The top-face constraint leaves
centres u 176-336, v 152-232 px: at most 160 px apart, against 128.

What lowers it: samples between the grid's, synthesised from the learning images
by the view's rigid motion (``--inbetween``, ``app/experiments/inbetween.py``).  On
the same 300 trials, twice as fine: 0.059 mm / 0.068 deg (25 flagged, against 23);
inside half the box 0.034 mm, in its outer tenth 0.072 mm (from 0.115).  Three
times as fine is no better (0.068 mm / 0.077 deg with 14 flagged; 0.034 / 0.071 mm
inside / outer): what was left was not the spline's step but the synthesis, and
not the hole's and slot's walls and floors (which do not move rigidly with the top
face: replacing their synthesised pixels by true renders leaves the synthesis'
error as it was).  It was two things fixed to the camera, not to the object: the
hand light's fall-off over the sensor, which a warp carried along, and the
exposure's steps of a third of a stop, which a blend of raw samples mixed
unevenly, most in the outer cells.  With both taken out of the samples (the
fall-off estimated from the learning images; ``inbetween.py``) twice as fine
gave 0.0367 mm / 0.0421 deg on the first 300 trials (3 flagged; 0.027 mm inside
half the box, 0.043 mm in its outer fifth) and 0.0336 mm / 0.0377 deg over the
1000 trials of ``bench user`` (10 flagged; results/user.json).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

import rig

from .config import ANGLE_DOFS, LearnConfig
from .errors import ConfigError

__all__ = [
    "TILE_PX",
    "candidate_centres",
    "choose_windows",
    "sensor_information",
    "window_information",
    "with_windows",
]

#: Side of the tiles that render the whole sensor (divides 512 and 384).
TILE_PX = 128
#: Candidate pairs scored at once (bounds the memory of the pair search).
_PAIR_CHUNK = 4096


def candidate_centres(window_px: int) -> list[tuple[float, float]]:
    """Centres (u, v) [px] of the non-overlapping windows that tile the sensor, row by row."""
    w = int(window_px)
    sw, sh = rig.camera.SENSOR_W, rig.camera.SENSOR_H
    nu, nv = sw // w, sh // w
    if nu * nv < 1:
        raise ConfigError(f"window_px={w} is invalid: larger than the {sw} x {sh} sensor")
    u0, v0 = (sw - nu * w) / 2 + w / 2, (sh - nv * w) / 2 + w / 2
    return [(u0 + i * w, v0 + j * w) for j in range(nv) for i in range(nu)]


def _report_scale(config: LearnConfig) -> np.ndarray:
    return np.array([np.degrees(1.0) if d in ANGLE_DOFS else 1e3 for d in config.dofs])


def _tile_centres() -> list[tuple[float, float]]:
    sw, sh = rig.camera.SENSOR_W, rig.camera.SENSOR_H
    t = TILE_PX
    return [(u + t / 2, v + t / 2) for v in range(0, sh, t) for u in range(0, sw, t)]


def _mosaic(stack: np.ndarray) -> np.ndarray:
    """Tiles stacked top to bottom (row by row) -> the (384, 512) sensor image."""
    sw, sh, t = rig.camera.SENSOR_W, rig.camera.SENSOR_H, TILE_PX
    out = np.empty((sh, sw), dtype=stack.dtype)
    for k, (u, v) in enumerate(_tile_centres()):
        u0, v0 = int(u - t / 2), int(v - t / 2)
        out[v0 : v0 + t, u0 : u0 + t] = stack[k * t : (k + 1) * t]
    return out


def sensor_information(config: LearnConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel Fisher information of q over the whole sensor at q = 0, and the top-face mask.

    Returns
    -------
    info : ndarray of shape (384, 512, m, m)
        d_j d_k / var per pixel, d the central difference of the noiseless image
        over one learning step along DOF j [grey levels per mm or deg], var the
        rig's sensor-noise variance at the q = 0 grey level.
    top_face : ndarray of shape (2, 384, 512), bool
        Whether the pixel sees the object's flat top face at q = 0 ([0]) and at q = 0
        and every corner of the learned box ([1]); all False when the scene does not
        say where that face is.
    """
    from .learning import grid_axes, rig_config, to_full_q

    step = np.array([a[1] - a[0] for a in grid_axes(config)])
    base = rig_config(config, noise=False)
    cfg = dataclasses.replace(base, window_px=TILE_PX, window_centers_px=tuple(_tile_centres()))
    m = len(config.dofs)
    with rig.World(cfg) as world:
        world.move_to(np.zeros(4))
        at_q0 = _mosaic(world.top_face_mask())
        over_box = at_q0.copy()
        for signs in itertools.product((-1.0, 1.0), repeat=m):
            world.move_to(to_full_q(np.array(signs) * np.asarray(config.half_range), config.dofs))
            over_box &= _mosaic(world.top_face_mask())
        world.move_to(np.zeros(4))
        centre = _mosaic(world.window()).astype(np.float64)
        diffs = []
        for j in range(m):
            pair = []
            for sign in (1.0, -1.0):
                q = np.zeros(m)
                q[j] = sign * step[j]
                world.move_to(to_full_q(q, config.dofs))
                pair.append(_mosaic(world.window()).astype(np.float64))
            diffs.append((pair[0] - pair[1]) / (2 * step[j]))
    d = np.stack(diffs, -1) / _report_scale(config)  # (H, W, m) per report unit
    inv_var = 1.0 / rig.sensor_noise_var(centre)
    return np.einsum("hwj,hwk,hw->hwjk", d, d, inv_var), np.stack([at_q0, over_box])


def _box_sums(per_pixel: np.ndarray, corners: np.ndarray, w: int) -> np.ndarray:
    """Sums of ``per_pixel`` (H, W, ...) over the w x w boxes with top-left ``corners`` (n, 2) (u, v)."""
    s = np.zeros((per_pixel.shape[0] + 1, per_pixel.shape[1] + 1, *per_pixel.shape[2:]))
    s[1:, 1:] = per_pixel.cumsum(0).cumsum(1)
    u, v = corners[:, 0], corners[:, 1]
    return s[v + w, u + w] - s[v, u + w] - s[v + w, u] + s[v, u]


def window_information(
    config: LearnConfig, centres: list[tuple[float, float]]
) -> tuple[np.ndarray, list[bool]]:
    """Fisher information of q at q = 0 per window, (n, m, m) in mm / deg units, and whether
    each window sees only the object's top face at q = 0."""
    info, top_face = sensor_information(config)
    return _windows_of(info, top_face[0], centres, config.window_px)


def _windows_of(
    info: np.ndarray, top_face: np.ndarray, centres: list[tuple[float, float]], w: int
) -> tuple[np.ndarray, list[bool]]:
    corners = np.array([(round(u - w / 2), round(v - w / 2)) for u, v in centres], dtype=int)
    per_window = _box_sums(info, corners, w)
    on_face = _box_sums(top_face.astype(np.float64), corners, w) >= w * w - 0.5
    return per_window, [bool(b) for b in on_face]


def _score(f: np.ndarray) -> np.ndarray:
    """The weakest direction's information first, the overall information to break ties; (..., m, m)."""
    lam = np.linalg.eigvalsh(0.5 * (f + np.swapaxes(f, -1, -2)))
    return lam[..., 0] + 1e-9 * lam.sum(-1)


def _best_pair(info: np.ndarray, centres: np.ndarray, w: int) -> tuple[int, int]:
    """The non-overlapping pair of windows whose summed information scores best."""
    n = len(centres)
    pairs = np.array(list(itertools.combinations(range(n), 2)), dtype=int).reshape(-1, 2)
    apart = np.any(np.abs(centres[pairs[:, 0]] - centres[pairs[:, 1]]) >= w, axis=1)
    pairs = pairs[apart]
    if len(pairs) == 0:
        raise ConfigError(f"no two {w} px windows fit the allowed part of the sensor apart")
    best, best_score = (-1, -1), -np.inf
    for s in range(0, len(pairs), _PAIR_CHUNK):
        chunk = pairs[s : s + _PAIR_CHUNK]
        score = _score(info[chunk[:, 0]] + info[chunk[:, 1]])
        k = int(np.argmax(score))
        if score[k] > best_score:
            best, best_score = (int(chunk[k, 0]), int(chunk[k, 1])), float(score[k])
    return best


def _fit_apart(centres: list[tuple[float, float]], w: int, n: int) -> bool:
    """Whether ``n`` windows among ``centres`` can be picked without overlapping (exact for
    n <= 2; beyond, a greedy pick row by row, a sufficient test)."""
    if n <= 1 or len(centres) < 2:
        return len(centres) >= n
    if n == 2:
        xy = np.asarray(centres)
        apart = np.abs(xy[:, None, :] - xy[None, :, :]) >= w
        return bool(np.any(apart[..., 0] | apart[..., 1]))
    chosen: list[tuple[float, float]] = []
    for c in centres:
        if all(abs(c[0] - k[0]) >= w or abs(c[1] - k[1]) >= w for k in chosen):
            chosen.append(c)
            if len(chosen) >= n:
                return True
    return len(chosen) >= n


def choose_windows(config: LearnConfig, n: int) -> tuple[tuple[float, float], ...]:
    """Pick ``n`` non-overlapping window centres where the learnability is best (see the module doc)."""
    w = config.window_px
    centres = candidate_centres(w)
    sw, sh = rig.camera.SENSOR_W, rig.camera.SENSOR_H
    most = (sw // w) * (sh // w)
    if not 1 <= n <= most:
        raise ConfigError(
            f"windows={n} is invalid: at most {most} windows of {w} px fit the sensor without "
            f"overlapping (use a smaller --window or --window-at)"
        )
    info_px, top_face = sensor_information(config)
    info, on_face_q0 = _windows_of(info_px, top_face[0], centres, w)
    _, on_face_box = _windows_of(info_px, top_face[1], centres, w)
    allowed = list(range(len(centres)))  # a user mesh: the rig does not know its top face
    if top_face[0].any():
        allowed = [i for i in allowed if on_face_box[i]]
        if not _fit_apart([centres[i] for i in allowed], w, n):
            allowed = [i for i in range(len(centres)) if on_face_q0[i]]
        if not _fit_apart([centres[i] for i in allowed], w, n):
            raise ConfigError(
                f"windows={n} is invalid: fewer than {n} non-overlapping {w} px windows see "
                f"the object alone at q = 0 (use a smaller --window, or place them with "
                f"--window-at)"
            )
    c = np.array([centres[i] for i in allowed])
    f = info[allowed]
    if n == 1:
        chosen = [int(np.argmax(_score(f)))]
    else:
        chosen = list(_best_pair(f, c, w))
    total = f[chosen].sum(0)
    while len(chosen) < n:
        free = [
            i for i in range(len(c))
            if all(np.any(np.abs(c[i] - c[k]) >= w) for k in chosen)
        ]  # fmt: skip
        if not free:
            raise ConfigError(
                f"windows={n} is invalid: only {len(chosen)} non-overlapping {w} px windows see "
                f"the object alone at q = 0 (use a smaller --window, or place them with "
                f"--window-at)"
            )
        score = _score(total[None] + f[free])
        best = free[int(np.argmax(score))]
        chosen.append(best)
        total = total + f[best]
    return tuple((float(c[i][0]), float(c[i][1])) for i in chosen)


def with_windows(config: LearnConfig) -> LearnConfig:
    """``config`` with its window centres resolved (``windows`` > 1 and no centres given)."""
    if config.window_centers_px is not None or config.windows <= 1:
        return config
    return dataclasses.replace(config, window_centers_px=choose_windows(config, config.windows))
