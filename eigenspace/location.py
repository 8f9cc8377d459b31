"""Result records and small helpers that several eigenspace modules share.

A leaf module: it imports only numpy, so that :mod:`eigenspace.model`,
:mod:`eigenspace.io` and :mod:`eigenspace.robust` can all use it without
importing each other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Default ``box_tolerance`` [learning steps] of :func:`eigenspace.fit`: how far the
#: unconstrained optimum of eq. (15) may lie outside the learned box before a view is
#: out of range.  In-range views whose estimate hits the box clamp leave at most 0.06
#: steps (socket, 200 held-out renders); views 1.2-2.4 steps outside that fit the
#: edge with an in-range d leave 0.12-0.24 (with 0.25, 4 of 150 passed; with 0.1, 0).
BOX_TOLERANCE_STEPS = 0.1

#: Width [learning steps] of the band inside the box's boundary where the edge test
#: applies (``EigenspaceModel.edge_threshold``).  The estimates of views just outside
#: the box that pass the other tests lie within 0.2 steps of the boundary (socket);
#: 0.5 covers them with room, and keeps the test off most of the box.
EDGE_BAND_STEPS = 0.5


class EdgeBand:
    """The band of the edge test: within ``width_steps`` learning steps inside the box.

    Parameters
    ----------
    lower, upper : ndarray of shape (m,)
        The learned box.
    step : ndarray of shape (m,)
        A learning step per axis.
    width_steps : float
    """

    def __init__(
        self, lower: Any, upper: Any, step: Any, width_steps: float = EDGE_BAND_STEPS
    ) -> None:
        band = width_steps * np.asarray(step, dtype=np.float64)
        # plain floats: the test runs on every locate
        self._lo = (np.asarray(lower, dtype=np.float64) + band).tolist()
        self._hi = (np.asarray(upper, dtype=np.float64) - band).tolist()

    def contains(self, q: np.ndarray) -> bool:
        """Whether q (m,) lies in the band (on any axis)."""
        lo, hi = self._lo, self._hi
        return any(not lo[a] < v < hi[a] for a, v in enumerate(q.tolist()))


#: What :class:`Location` accepts as its covariance: the (m, m) array, None, or a
#: function of no arguments that computes it (called once, on first access; it may give None).
CovarianceSource = np.ndarray | Callable[[], np.ndarray | None] | None


class _Lazy:
    """A data descriptor for a dataclass field computed on first access.

    The constructor stores what it is given; a callable is called on the first
    read and replaced by its value (idempotent: two threads racing compute the
    same value).  The value lives in the instance's ``__dict__`` under ``_name``.
    """

    def __set_name__(self, owner: type, name: str) -> None:
        self._key = "_" + name

    def __get__(self, obj: Any, objtype: type | None = None) -> np.ndarray | None:
        if obj is None:
            return None  # the dataclass field's default
        c = obj.__dict__[self._key]
        if callable(c):
            c = c()
            obj.__dict__[self._key] = c
        return c

    def __set__(self, obj: Any, value: CovarianceSource) -> None:
        obj.__dict__[self._key] = value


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
        :meth:`eigenspace.EigenspaceModel.covariance_at`); None when the
        model gives none.  Computed on first access (the constructor also
        takes a function of no arguments that returns it): a servo loop that
        acts on ``q`` alone does not pay for the matrix inverse.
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
    covariance: _Lazy = _Lazy()
    feature_residual: float | None = None

    @classmethod
    def of(cls, q: np.ndarray, distance: float, in_range: bool, point: np.ndarray,
           q_nearest: np.ndarray, distance_nearest: float, iterations: int,
           covariance: CovarianceSource, feature_residual: float | None) -> Location:  # fmt: skip
        """The same record as the constructor, in one dictionary update (the compiled
        locate's hot path: the frozen constructor sets nine fields one by one)."""
        loc = object.__new__(cls)
        loc.__dict__.update(
            q=q, distance=distance, in_range=in_range, point=point, q_nearest=q_nearest,
            distance_nearest=distance_nearest, iterations=iterations, _covariance=covariance,
            feature_residual=feature_residual,
        )  # fmt: skip
        return loc

    def __getstate__(self) -> dict[str, Any]:
        # a pickle carries the computed matrix, not the function that computes it
        state = dict(self.__dict__)
        state["_covariance"] = self.covariance
        return state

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
