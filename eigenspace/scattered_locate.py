"""The locate path of a scattered model: the start, the refinement on the network.

A scattered model (:mod:`eigenspace.scattered`) locates an image in three
parts: the projection (eq. 14, :class:`eigenspace.projection.Projector`), the
start (the nearest learning projection by the KD-tree) and the refinement of q
on the regularization network (Levenberg-Marquardt on its analytic jet,
:func:`eigenspace.search.refine`).  :class:`ScatteredRefiner` is the model's
refinement; :func:`locate_parts` times the three parts apart (``bench
dof-timing``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .scattered import RbfManifold
from .search import Refinement, refine

__all__ = ["ScatteredRefiner", "locate_parts"]


class ScatteredRefiner:
    """Refinement of q on a scattered model's forward network, from a start q0.

    Parameters
    ----------
    manifold : RbfManifold
    step : ndarray of shape (m,)
        A typical learning step per DOF (the model's); tolerances are in these units.
    box_tolerance : float
        See :func:`eigenspace.search.refine`.
    """

    def __init__(self, manifold: RbfManifold, step: np.ndarray, box_tolerance: float) -> None:
        self.manifold = manifold
        self.step = np.asarray(step, dtype=np.float64)
        self.box_tolerance = float(box_tolerance)

    def refine(self, f: np.ndarray, q0: np.ndarray) -> Refinement:
        """The refined q for the projection f (K,) from q0 (m,)."""
        return refine(self.manifold, f, q0, step=self.step, box_tolerance=self.box_tolerance)


def locate_parts(model: Any, image: Any, *, precision: str = "float32") -> dict[str, float]:
    """Wall time [ms] of each part of a scattered model's locate of ``image``, in turn.

    ``"project"`` (eq. 14 with the prefilter), ``"start"`` (the KD-tree's nearest
    learning projection) and ``"refine"`` (:class:`ScatteredRefiner` from there);
    :meth:`EigenspaceModel.locate` adds the in-range tests to their sum.

    Raises
    ------
    ValueError
        ``model`` is not a scattered model.
    """
    if model.layout != "scattered":
        raise ValueError("locate_parts times a scattered model's locate (fit(poses=...))")
    t0 = time.perf_counter()
    f, _ = model._projector.project(image, precision)
    t1 = time.perf_counter()
    i, _ = model._index.nearest(f)
    t2 = time.perf_counter()
    model.refiner.refine(f, model.manifold_q[i])
    t3 = time.perf_counter()
    return {"project": (t1 - t0) * 1e3, "start": (t2 - t1) * 1e3, "refine": (t3 - t2) * 1e3}
