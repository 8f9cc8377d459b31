"""Windows of a textured plane under a known motion: the ground truth of the in-between tests."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import ndimage


def plane_windows(
    texture: tuple[np.ndarray, float],
    motion: Any,
    offsets: Sequence[tuple[float, float]],
    w: int,
    qs: Any,
) -> np.ndarray:
    """(len(qs), len(offsets) * w, w) windows stacked top to bottom: each pixel (u, v) of a
    window at ``offset`` maps to the plane by ``motion.world(q)`` (a 2 x 3 affine of pixel
    to texture coordinates) and samples the cubic spline ``texture = (coeffs, scale)``
    (periodic) around a grey of 128."""
    coeffs, scale = texture
    vv, uu = np.mgrid[0:w, 0:w].astype(float)
    out = np.empty((len(qs), len(offsets) * w, w))
    for i, q in enumerate(qs):
        g = motion.world(np.asarray(q))
        for k, (ou, ov) in enumerate(offsets):
            pu, pv = uu + ou, vv + ov
            wu = g[0, 0] * pu + g[0, 1] * pv + g[0, 2]
            wv = g[1, 0] * pu + g[1, 1] * pv + g[1, 2]
            img = ndimage.map_coordinates(coeffs, [wv, wu], order=3, mode="grid-wrap",
                                          prefilter=False)  # fmt: skip
            out[i, k * w : (k + 1) * w] = 128.0 + scale * img
    return out
