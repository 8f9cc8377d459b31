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

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree


class Manifold(Protocol):
    """What :func:`refine` needs of a manifold: f(q), its jet, the box.

    :class:`eigenspace.manifold.SplineManifold` (grid) and
    :class:`eigenspace.scattered.RbfManifold` (scattered samples) provide it.
    """

    @property
    def m(self) -> int: ...

    @property
    def lower(self) -> np.ndarray: ...

    @property
    def upper(self) -> np.ndarray: ...

    def jet(self, q: Sequence[float] | np.ndarray) -> np.ndarray: ...

    def value(self, q: Sequence[float] | np.ndarray) -> np.ndarray: ...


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


@dataclass(frozen=True, eq=False)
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
    jtj : ndarray of shape (m, m) or None
        J^T J, J = df/dq, at the answer (on the one-step path: at the start,
        within ``one_step`` learning steps of it), for the covariance of q.
    """

    q: np.ndarray
    distance: float
    iterations: int
    outside: bool
    jtj: np.ndarray | None = None


def _solve_spd(a: list[list[float]], b: list[float]) -> list[float] | None:
    """Solve a small symmetric positive-definite system by Cholesky (pure Python).

    For m <= 4 unknowns this is several times faster than ``numpy.linalg.solve``'s
    per-call overhead.  Returns None if the matrix is not positive definite.
    """
    n = len(b)
    if n == 1:
        return [b[0] / a[0][0]] if a[0][0] > 0.0 else None
    if n == 2:
        a00, a01, a11 = a[0][0], a[0][1], a[1][1]
        det = a00 * a11 - a01 * a01
        if a00 <= 0.0 or det <= 1e-14 * a00 * a11:
            return None
        return [(b[0] * a11 - b[1] * a01) / det, (b[1] * a00 - b[0] * a01) / det]
    if n == 3:
        # the 3-DOF case unrolled (the same Cholesky as below, without the loops)
        a00, a10, a11, a20, a21, a22 = a[0][0], a[1][0], a[1][1], a[2][0], a[2][1], a[2][2]
        if a00 <= 0.0:
            return None
        l00 = a00**0.5
        l10 = a10 / l00
        l20 = a20 / l00
        s11 = a11 - l10 * l10
        if s11 <= 0.0:
            return None
        l11 = s11**0.5
        l21 = (a21 - l20 * l10) / l11
        s22 = a22 - l20 * l20 - l21 * l21
        if s22 <= 0.0:
            return None
        l22 = s22**0.5
        y0 = b[0] / l00
        y1 = (b[1] - l10 * y0) / l11
        y2 = (b[2] - l20 * y0 - l21 * y1) / l22
        x2 = y2 / l22
        x1 = (y1 - l21 * x2) / l11
        return [(y0 - l10 * x1 - l20 * x2) / l00, x1, x2]
    low = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = a[i][j] - sum(low[i][p] * low[j][p] for p in range(j))
            if i == j:
                if s <= 0.0:
                    return None
                low[i][i] = s**0.5
            else:
                low[i][j] = s / low[j][j]
    y = [0.0] * n
    for i in range(n):
        y[i] = (b[i] - sum(low[i][p] * y[p] for p in range(i))) / low[i][i]
    x = [0.0] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(low[p][i] * x[p] for p in range(i + 1, n))) / low[i][i]
    return x


def refine(
    manifold: Manifold,
    f: np.ndarray,
    q0: np.ndarray,
    *,
    step: np.ndarray,
    box_tolerance: float = 0.25,
    max_iter: int = 20,
    tol: float = 1e-4,
    one_step: float = 0.05,
) -> Refinement:
    """Minimise ||f(q) - f|| over q in the box, starting at q0 (eq. 15).

    Levenberg-Marquardt (Marquardt's diagonal scaling, so it is invariant to the
    units of each axis) on the local B-spline jet, each step clamped to the box.

    Parameters
    ----------
    manifold : Manifold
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
        Stop when an accepted update is below ``tol`` learning steps on every axis.
    one_step : float
        Fast path: when a Gauss-Newton step (undamped) is shorter than
        ``one_step`` learning steps on every axis and lowers the cost, accept it
        and stop (one evaluation of f(q), no jet): the step after it would be
        shorter by about its square.  From q0 (the nearest dense sample): on the
        2-DOF bench (dense spacing 0.08 learning steps) nearly every locate takes
        it and lands within 3e-4 px of the converged optimum, mean error
        unchanged; at 0.1 or 0.25 the 3-DOF bench's mean error rose by 3%
        (0.0120 -> 0.0124 px), hence 0.05.  After longer first steps (hole-slot,
        dense spacing 0.16 learning steps: first steps of 0.1-0.2) it halves the
        iterations (4.9 -> 2.4 mean over 200 renders) at the same mean error
        (0.143 -> 0.141 mm).  0 always iterates to ``tol``.
    """
    m = manifold.m
    lo = manifold.lower.tolist()
    hi = manifold.upper.tolist()
    stp = [float(s) for s in step]
    ff = float(f @ f)
    q = [min(max(float(v), lo[a]), hi[a]) for a, v in enumerate(q0)]

    def normal_equations(
        qq: list[float],
    ) -> tuple[np.ndarray, list[list[float]], list[float], float]:
        # With jet rows [f(q); df/dq_a], one Gram matrix gives J^T J, J^T (f(q) - f_c)
        # and the cost ||f(q) - f_c||^2 (two small matrix products instead of many).
        jet = manifold.jet(qq)
        gram = (jet @ jet.T).tolist()
        h = (jet @ f).tolist()
        jtj = [row[1:] for row in gram[1:]]
        g = [gram[0][1 + a] - h[1 + a] for a in range(m)]
        return jet, jtj, g, max(gram[0][0] - 2.0 * h[0] + ff, 0.0)

    jet, jtj, g, cost = normal_equations(q)
    mu = 0.0  # plain Gauss-Newton while it decreases the cost; Marquardt damping otherwise
    it = 0
    for it in range(1, max_iter + 1):
        if mu > 0.0:
            damped = [row[:] for row in jtj]
            for a in range(m):
                damped[a][a] += mu * max(jtj[a][a], 1e-300)
        else:
            damped = jtj
        delta = _solve_spd(damped, [-v for v in g])
        if delta is None:
            if mu == 0.0:
                mu = 1e-3
                continue
            break
        q_new = [min(max(q[a] + delta[a], lo[a]), hi[a]) for a in range(m)]
        if all(abs(q_new[a] - q[a]) <= tol * stp[a] for a in range(m)):
            break  # converged: the next step would change q by less than tol
        if (
            mu == 0.0
            and one_step > 0.0
            and all(abs(delta[a]) <= one_step * stp[a] for a in range(m))
        ):
            # a short Gauss-Newton step: take it if it lowers the cost, and stop (the
            # one after it is shorter by about its square); f(q) alone, no jet
            r1 = manifold.value(q_new) - f
            cost1 = float(r1 @ r1)
            if cost1 <= cost:
                # Clamp active beyond the tolerance?  Same test as below, with the
                # unconstrained step just taken.
                out1 = False
                for a in range(m):
                    lim = box_tolerance * stp[a]
                    over = q[a] + delta[a] - q_new[a]
                    if (q_new[a] <= lo[a] and over < -lim) or (q_new[a] >= hi[a] and over > lim):
                        out1 = True
                return Refinement(
                    q=np.array(q_new),
                    distance=math.sqrt(cost1),
                    iterations=it,
                    outside=out1,
                    jtj=np.array(jtj),
                )
        jet_new, jtj_new, g_new, cost_new = normal_equations(q_new)
        if cost_new <= cost:
            q, jet, jtj, g, cost = q_new, jet_new, jtj_new, g_new, cost_new
            mu = 0.0 if mu <= 1e-3 else mu * 0.1
        else:
            mu = 1e-3 if mu == 0.0 else mu * 10.0
            if mu > 1e8:
                break
    # Is the clamp active?  Take one unconstrained Gauss-Newton step from q.
    outside = False
    if any(q[a] <= lo[a] or q[a] >= hi[a] for a in range(m)):
        delta = _solve_spd(jtj, [-v for v in g]) or [0.0] * m
        for a in range(m):
            lim = box_tolerance * stp[a]
            if (q[a] <= lo[a] and delta[a] < -lim) or (q[a] >= hi[a] and delta[a] > lim):
                outside = True
    r = jet[0] - f  # exact distance at the answer (no cancellation)
    return Refinement(
        q=np.array(q),
        distance=float(np.sqrt(r @ r)),
        iterations=it,
        outside=outside,
        jtj=np.array(jtj),
    )
