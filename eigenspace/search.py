"""Locating an eigenspace point on the manifold (eq. 15).

Two stages:

1. the closest dense manifold point, by a KD-tree (:class:`DenseIndex`) or by
   the exhaustive reference (:func:`nearest_exhaustive`) that tests compare
   it against;
2. continuous refinement of q on the spline itself (:func:`refine`):
   Levenberg-Marquardt on ||f(q) - f_c||^2 with the local B-spline basis,
   clamped to the learned box, so that accuracy is not limited by the
   resampling density.

Everything here is read-only on shared arrays, hence thread-safe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .manifold import SplineManifold


class DenseIndex:
    """Nearest-neighbour index over the dense manifold points.

    Parameters
    ----------
    points : ndarray of shape (P, K)
    """

    def __init__(self, points: np.ndarray) -> None:
        self.points = points
        self.sqnorms = np.einsum("ij,ij->i", points, points)
        # The points lie on an m-dimensional surface, so the tree stays fast in K dims.
        self.tree = cKDTree(points, leafsize=16, compact_nodes=True, balanced_tree=False)

    def nearest(self, f: np.ndarray) -> tuple[int, float]:
        """Index of and distance to the closest dense point (KD-tree, exact)."""
        d, i = self.tree.query(f, k=1)
        return int(i), float(d)

    def nearest_exhaustive(self, f: np.ndarray) -> tuple[int, float]:
        """The same, by comparing against every dense point (the reference)."""
        return nearest_exhaustive(self.points, f, self.sqnorms)


def nearest_exhaustive(
    points: np.ndarray, f: np.ndarray, sqnorms: np.ndarray | None = None
) -> tuple[int, float]:
    """Closest row of ``points`` (P, K) to ``f`` (K,) by exhaustive search.

    Returns ``(index, distance)``; the distance is recomputed directly for the
    winner, so it does not suffer from the cancellation in ||p||^2 - 2 p.f.
    """
    if sqnorms is None:
        sqnorms = np.einsum("ij,ij->i", points, points)
    i = int(np.argmin(sqnorms - 2.0 * (points @ f)))
    return i, float(np.linalg.norm(points[i] - f))


@dataclass(frozen=True)
class Refinement:
    """Result of :func:`refine`.

    Attributes
    ----------
    q : ndarray of shape (m,)
        Refined displacement, inside the learned box.
    distance : float
        ||f(q) - f_c||, eq. (15) at the refined q.
    iterations : int
        Levenberg-Marquardt iterations taken.
    outside : bool
        Whether the unconstrained optimum lies outside the box by more than
        the tolerance (the clamp is active): the image is beyond the learned range.
    """

    q: np.ndarray
    distance: float
    iterations: int
    outside: bool


def refine(
    manifold: SplineManifold,
    f: np.ndarray,
    q0: np.ndarray,
    *,
    step: np.ndarray,
    box_tolerance: float = 0.25,
    max_iter: int = 20,
    tol: float = 1e-7,
) -> Refinement:
    """Minimise ||f(q) - f|| over q in the box, starting at q0 (eq. 15).

    Parameters
    ----------
    manifold : SplineManifold
    f : ndarray of shape (K,)
        The projected image f_c (eq. 14).
    q0 : ndarray of shape (m,)
        Start, e.g. the nearest dense manifold point.
    step : ndarray of shape (m,)
        A typical learning step per axis; ``tol`` and ``box_tolerance`` are in these units.
    box_tolerance : float
        How far (in learning steps) the unconstrained optimum may lie outside the
        box before the result is flagged ``outside``.
    max_iter : int
    tol : float
        Stop when the update is below ``tol`` learning steps on every axis.
    """
    lo, hi = manifold.lower, manifold.upper
    q = np.clip(np.asarray(q0, dtype=np.float64), lo, hi)
    fq, jac = manifold.value_and_jacobian(q)
    r = fq - f
    cost = float(r @ r)
    mu = 1e-4
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - it is reported
        jtj = jac.T @ jac
        g = jac.T @ r
        diag = np.diag(jtj).copy()
        a = jtj + mu * np.diag(np.maximum(diag, 1e-300))
        try:
            delta = -np.linalg.solve(a, g)
        except np.linalg.LinAlgError:
            break
        q_new = np.clip(q + delta, lo, hi)
        moved = np.abs(q_new - q)
        fq_new, jac_new = manifold.value_and_jacobian(q_new)
        r_new = fq_new - f
        cost_new = float(r_new @ r_new)
        if cost_new <= cost:
            q, jac, r, cost = q_new, jac_new, r_new, cost_new
            mu = max(mu * 0.1, 1e-12)
            if np.all(moved <= tol * step):
                break
        else:
            mu *= 10.0
            if mu > 1e8:
                break
    # Is the clamp active?  Take one unconstrained Gauss-Newton step from q.
    outside = False
    at_lo = q <= lo
    at_hi = q >= hi
    if np.any(at_lo | at_hi):
        jtj = jac.T @ jac
        try:
            delta = -np.linalg.lstsq(jtj, jac.T @ r, rcond=None)[0]
        except np.linalg.LinAlgError:
            delta = np.zeros_like(q)
        limit = box_tolerance * step
        outside = bool(np.any(at_lo & (delta < -limit)) or np.any(at_hi & (delta > limit)))
    return Refinement(q=q, distance=float(np.sqrt(cost)), iterations=it, outside=outside)
