"""Result records and small helpers that several eigenspace modules share.

A leaf module: it imports only numpy, so that :mod:`eigenspace.model`,
:mod:`eigenspace.io` and :mod:`eigenspace.robust` can all use it without
importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Location:
    """Where an image lies on the manifold (eq. 14-15).

    Attributes
    ----------
    q : ndarray of shape (m,)
        Estimated displacement, in the axes' units, inside the learned box.
    distance : float
        d of eq. (15): ||f_c - f(q)|| in eigenspace units (unit-energy images).
    in_range : bool
        ``distance <= threshold``, the optimum is inside the learned box
        (the box clamp is not active beyond ``box_tolerance`` learning steps)
        and, when the model has a ``residual_range``, ``feature_residual`` is
        inside it.
    point : ndarray of shape (K,)
        f_c, the projection of the image (eq. 14).
    q_nearest : ndarray of shape (m,)
        The nearest dense manifold sample, before refinement.
    distance_nearest : float
        Distance to that sample.
    iterations : int
        Refinement iterations (0 without refinement).
    covariance : ndarray of shape (m, m) or None
        Covariance of ``q`` in the axes' units squared (see
        :meth:`eigenspace.EigenspaceModel.covariance_at`); None when not
        computed (``locate(..., refine=False)``).
    feature_residual : float or None
        The image's distance from feature space relative to the learning
        images' (:meth:`eigenspace.EigenspaceModel.feature_residual`); with a
        calibrated ``residual_range`` it is part of ``in_range``.  None for a
        point located without its image (``locate_point``).
    """

    q: np.ndarray
    distance: float
    in_range: bool
    point: np.ndarray
    q_nearest: np.ndarray
    distance_nearest: float
    iterations: int
    covariance: np.ndarray | None = None
    feature_residual: float | None = None

    @property
    def std(self) -> np.ndarray | None:
        """Predicted standard deviation of each component of ``q``, shape (m,), or None."""
        if self.covariance is None:
            return None
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))


def block_index(image_shape: tuple[int, int], nb: int) -> np.ndarray:
    """Block number (0 .. nb^2 - 1, row-major) of every pixel, shape (N,)."""
    h, w = image_shape
    rows = np.arange(h) * nb // h
    cols = np.arange(w) * nb // w
    return (rows[:, None] * nb + cols[None, :]).reshape(-1)


def readonly(a: np.ndarray) -> np.ndarray:
    """A C-contiguous, read-only view or copy of ``a`` (models are immutable)."""
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a
