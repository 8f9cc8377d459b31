"""The face test of the out-of-range verdict: estimates the learned box clamps.

The refinement of eq. (15) clamps q to the learned box, so a view just outside
the box fits a face of it.  On the socket such views (1.2-1.4 half ranges out,
along the direction where x, y and theta trade against each other) pass the
box test (their unconstrained optimum lies less than ``box_tolerance`` steps
past the face) with a d of 0.0038-0.0042, inside the spread of in-range d over
the whole box (up to 0.0045), hence below the edge test's threshold.  In-range
views whose estimate the box clamps lie on or next to a face, where the
learning grid has a node along the clamped axis, and their d stays lower: at
most 0.0029 in 500 in-range test renders (seed 1), at most 0.0032 in 80
renders placed on the faces.  So a clamped estimate must have d no larger than
what held-out renders on the faces give (``EigenspaceModel.face_threshold``,
:func:`calibrate_face_threshold_from_images`, without a margin: an in-range
view that clamps exceeds it with probability about 1 / (M + 1), and only a few
per cent of in-range views clamp).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import EigenspaceError
from ..normalize import as_image_stack

if TYPE_CHECKING:
    from ..model import EigenspaceModel

__all__ = [
    "FaceCalibration",
    "calibrate_face_threshold_from_images",
    "face_displacements",
    "face_ok",
    "face_threshold_of",
]

#: Fewest held-out face renders whose estimate must clamp for the threshold to be
#: placed on them alone; with fewer, the largest d of all of them is used (a larger
#: sample of views at the face).  An in-range view that clamps exceeds the largest d
#: of n clamped renders with probability about 1 / (n + 1): with the engine's 30
#: face renders about 10 clamp, and on the socket (``eigenservo bench robustness
#: --seed 1``) the largest d of those flagged 3 of 200 in-range test renders.
MIN_CLAMPED = 15


def face_threshold_of(value: Any) -> float | None:
    """Validate a face threshold: None, or a finite number > 0."""
    if value is None:
        return None
    out = float(value)
    if not (math.isfinite(out) and out > 0.0):
        raise EigenspaceError(f"face_threshold must be None or a finite number > 0, got {value!r}")
    return out


def clamped(model: EigenspaceModel, q: np.ndarray) -> bool:
    """Whether q (m,) lies on a face of the learned box (the refinement's clamp)."""
    return bool(np.any((q <= model.manifold.lower) | (q >= model.manifold.upper)))


def face_ok(model: EigenspaceModel, q: np.ndarray, d: float) -> bool:
    """The face test: False when the box clamps q (m,) and d exceeds ``face_threshold``."""
    ft = model.face_threshold
    return ft is None or d <= ft or not clamped(model, q)


def face_displacements(half_range: Any, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, m) displacements on the faces of the box [-half_range, half_range].

    Uniform in the box, then one axis (chosen at random) set to a face at random.
    """
    half = np.asarray(half_range, dtype=np.float64).reshape(-1)
    q = rng.uniform(-1.0, 1.0, (n, half.size)) * half
    axis = rng.integers(half.size, size=n)
    sign = rng.choice(np.array([-1.0, 1.0]), size=n)
    q[np.arange(n), axis] = sign * half[axis]
    return q


@dataclass(frozen=True, eq=False)
class FaceCalibration:
    """Result of :func:`calibrate_face_threshold_from_images`.

    Attributes
    ----------
    threshold : float
        The largest d of the renders whose estimate the box clamped (of all of
        them when fewer than :data:`MIN_CLAMPED` did).
    distances : ndarray of shape (M,)
        d of every render (eq. 15).
    clamped : ndarray of shape (M,), bool
        Whether the box clamped its estimate.
    """

    threshold: float
    distances: np.ndarray
    clamped: np.ndarray


def calibrate_face_threshold_from_images(model: EigenspaceModel, images: Any) -> FaceCalibration:
    """Set the face test's threshold from held-out renders on the faces of the box.

    Use the result with ``model.replace(face_threshold=cal.threshold)``.

    Parameters
    ----------
    model : EigenspaceModel
    images : array_like of shape (M, H, W)
        In-range images not used for learning, taken on the faces of the learned
        box (:func:`face_displacements`), M >= 10.

    Returns
    -------
    FaceCalibration
    """
    stack = as_image_stack(images, model.input_shape)
    if stack.shape[0] < 10:
        raise EigenspaceError(
            f"need at least 10 held-out face images to calibrate the face test, "
            f"got {stack.shape[0]}"
        )
    locs = model.replace(face_threshold=None).locate_many(stack)
    d = np.array([loc.distance for loc in locs])
    on_face = np.array([clamped(model, loc.q) for loc in locs])
    pool = d[on_face] if int(on_face.sum()) >= MIN_CLAMPED else d
    thr = float(pool.max())
    if not thr > 0.0:
        raise EigenspaceError("held-out face distances are all zero; cannot calibrate the test")
    return FaceCalibration(thr, d, on_face)
