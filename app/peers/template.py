"""Exhaustive template matching against the learning images (the paper's strawman).

The brute-force alternative the paper sets the eigenspace against: compare
the new image with every learning image by zero-mean normalised correlation
and report the grid displacement of the best match.  Its cost grows with the
number of learning images times the number of pixels, and its resolution is
the learning grid's spacing.  It needs no calibration.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from app.peers.base import Estimate, as_float_image


def _zero_mean_unit(rows: np.ndarray) -> np.ndarray:
    """Rows minus their mean, scaled to unit norm (zero rows stay zero)."""
    out = rows - rows.mean(axis=1, keepdims=True)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(norm > 0, norm, 1.0)


class TemplateMatcher:
    """Nearest learning image by normalised correlation.

    Parameters
    ----------
    images : ndarray of shape (M, H, W), uint8 or float
        Learning images.
    qs : ndarray of shape (M, m)
        Their displacements [m, rad], in ``dofs`` order.
    dofs : sequence of str
        Names of the columns of ``qs``.

    Notes
    -----
    ``ok`` is always True: the nearest learning image always exists, and the
    method has no principled out-of-range test (its score is reported as
    ``info["ncc"]``).
    """

    name = "template"

    def __init__(self, images: np.ndarray, qs: np.ndarray, *, dofs: Sequence[str]) -> None:
        images = np.asarray(images)
        qs = np.asarray(qs, dtype=float)
        if images.ndim != 3 or len(images) == 0:
            raise ValueError(f"images must be (M, H, W) with M >= 1, got shape {images.shape}")
        if qs.shape != (len(images), len(dofs)):
            raise ValueError(f"qs must be (M, m) = ({len(images)}, {len(dofs)}), got {qs.shape}")
        self.dofs = tuple(dofs)
        self._shape = images.shape[1:]
        flat = np.stack([as_float_image(im).ravel() for im in images])
        self._bank = _zero_mean_unit(flat.astype(np.float32))
        self._qs = qs

    def estimate(self, image: np.ndarray) -> Estimate:
        """Displacement of the best-correlated learning image; see the class docstring."""
        v = _zero_mean_unit(as_float_image(image, shape=self._shape).ravel()[None])[0]
        scores = self._bank @ v
        j = int(np.argmax(scores))
        return Estimate(q=self._qs[j].copy(), ok=True, info={"ncc": float(scores[j]), "index": j})
