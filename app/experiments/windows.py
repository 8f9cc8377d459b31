"""Where to put several windows (the paper's footnote 1).

"The contents of several windows of fixed sizes and shapes, scattered in the
image, can be concatenated and treated as a single window."  The candidates
tile the sensor with non-overlapping windows; each is scored by the Fisher
information of q it holds at q = 0 (central differences of noiseless renders
one learning step either side, under the rig's sensor-noise model, in mm and
deg), and N are picked greedily so that the smallest eigenvalue of their
summed information (the weakest direction in q) is largest.  A window that
sees past the object's top face at q = 0 is no candidate when the scene says
where that face is: an edge against the table holds much information at
q = 0, but its appearance jumps as the edge crosses the window and the
manifold interpolates it poorly (on the hole-slot, a window over the block's
edge made the two-window model worse than one window).  One central
window on the hole-slot knows y against theta poorly; a window farther from
the roll axis sees theta as a different shift, which breaks that coupling.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import rig

from .config import ANGLE_DOFS, LearnConfig
from .errors import ConfigError

__all__ = ["candidate_centres", "choose_windows", "with_windows"]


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


def window_information(
    config: LearnConfig, centres: list[tuple[float, float]]
) -> tuple[np.ndarray, list[bool]]:
    """Fisher information of q at q = 0 per candidate window, (n, m, m) in mm / deg units,
    and whether each window sees only the object's top face at q = 0."""
    from .learning import grid_axes, rig_config, to_full_q

    step = np.array([a[1] - a[0] for a in grid_axes(config)])
    base = rig_config(config, noise=False)
    cfg = dataclasses.replace(base, window_centers_px=tuple(centres))
    m, w, n = len(config.dofs), config.window_px, len(centres)
    with rig.World(cfg) as world:
        world.move_to(np.zeros(4))
        on_object = world.windows_on_object()
        centre = world.window().astype(np.float64)
        diffs = []
        for j in range(m):
            pair = []
            for sign in (1.0, -1.0):
                q = np.zeros(m)
                q[j] = sign * step[j]
                world.move_to(to_full_q(q, config.dofs))
                pair.append(world.window().astype(np.float64))
            diffs.append((pair[0] - pair[1]) / (2 * step[j]))
    inv_var = 1.0 / rig.sensor_noise_var(centre)
    scale = _report_scale(config)
    d = np.stack(diffs, -1).reshape(n, w * w, m) / scale  # per report unit
    wv = inv_var.reshape(n, w * w)
    return np.einsum("npj,npk,np->njk", d, d, wv), on_object


def choose_windows(config: LearnConfig, n: int) -> tuple[tuple[float, float], ...]:
    """Pick ``n`` window centres where the learnability is best (greedy, see the module doc)."""
    centres = candidate_centres(config.window_px)
    if not 1 <= n <= len(centres):
        raise ConfigError(
            f"windows={n} is invalid: {len(centres)} windows of {config.window_px} px fit the "
            f"sensor without overlapping (use a smaller --window or --window-at)"
        )
    info, on_object = window_information(config, centres)
    allowed = [i for i in range(len(centres)) if on_object[i]] if any(on_object) else []
    if any(on_object) and len(allowed) < n:
        raise ConfigError(
            f"windows={n} is invalid: only {len(allowed)} windows of {config.window_px} px see "
            f"the object alone at q = 0 (use a smaller --window, or place them with --window-at)"
        )
    if not allowed:  # a user mesh: the rig does not know its top face
        allowed = list(range(len(centres)))
    chosen: list[int] = []
    total = np.zeros(info.shape[1:])
    for _ in range(n):
        best, best_score = -1, -np.inf
        for i in allowed:
            if i in chosen:
                continue
            f = total + info[i]
            lam = np.linalg.eigvalsh(0.5 * (f + f.T))
            # the weakest direction first, the overall information to break ties
            score = lam[0] + 1e-9 * lam.sum()
            if score > best_score:
                best, best_score = i, score
        chosen.append(best)
        total = total + info[best]
    return tuple(centres[i] for i in chosen)


def with_windows(config: LearnConfig) -> LearnConfig:
    """``config`` with its window centres resolved (``windows`` > 1 and no centres given)."""
    if config.window_centers_px is not None or config.windows <= 1:
        return config
    return dataclasses.replace(config, window_centers_px=choose_windows(config, config.windows))
