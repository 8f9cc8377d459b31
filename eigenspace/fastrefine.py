"""The refinement's first Gauss-Newton step with few calls (eq. 15, quadratic grid models).

From the nearest dense sample the first Gauss-Newton step of
:func:`eigenspace.search.refine` is almost always short (below its ``one_step``
learning steps) and lowers the cost; ``refine`` then accepts it and stops.  Here
that step is written out: :class:`FastRefiner` with the quadratic B-spline basis
of :class:`QuadraticJet` (one jet, one value), or from a table of
(J^T J)^-1 J^T at every dense sample (:func:`dense_pseudo_inverses`: no jet at
all).  Any other case is handed to ``refine`` from the same start, so the
answers are ``refine``'s (to float32 rounding of the table, ~1e-7 relative).
Read-only after construction but for an idempotent cache, hence thread-safe.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np

from .manifold import SplineManifold
from .search import Refinement, _solve_spd, refine

__all__ = [
    "MAX_STEP_TABLE_BYTES",
    "FastRefiner",
    "QuadraticJet",
    "dense_pseudo_inverses",
    "quadratic_basis",
]

#: :func:`eigenspace.search.refine`'s defaults, which :class:`FastRefiner` reproduces.
REFINE_TOL = 1e-4
MAX_ITER = 20
ONE_STEP = 0.05


class QuadraticJet:
    """f(q) and df/dq of a quadratic tensor B-spline (the paper's order) with few calls.

    The same evaluation as ``SplineManifold.jet`` / ``value`` (the Cox-de Boor basis of
    degree 2 written out, the (3^m, K) coefficient block of q's cell), with the basis
    products built as one flat list and one small matrix product: the refinement's
    first Gauss-Newton step costs one jet and one value.

    Parameters
    ----------
    knots : sequence of m ndarrays
        Knot vector per axis (degree 2).
    coefficients : ndarray of shape (n_1, ..., n_m, K)
    """

    def __init__(self, knots: Sequence[np.ndarray], coefficients: np.ndarray) -> None:
        self.m = len(knots)
        self._t = [[float(v) for v in t] for t in knots]
        self._n = [len(t) - 3 for t in knots]
        k = int(coefficients.shape[-1])
        shape = [n - 2 for n in self._n]
        blocks = np.empty([*shape, 3**self.m, k])
        for cell in np.ndindex(*shape):
            sl = tuple(slice(c, c + 3) for c in cell)
            blocks[cell] = coefficients[sl].reshape(3**self.m, k)
        blocks.setflags(write=False)
        self._blocks = blocks

    def _basis(self, a: int, x: float) -> tuple[int, float, float, float, float, float, float]:
        return quadratic_basis(self._t[a], self._n[a], x)

    def jet(self, q: Sequence[float]) -> np.ndarray:
        """Rows [f(q); df/dq_1; ...; df/dq_m], shape (m + 1, K); q inside the box."""
        m = self.m
        if m == 1:
            c, a0, a1, a2, d0, d1, d2 = self._basis(0, q[0])
            rows = [a0, a1, a2, d0, d1, d2]
            return np.array(rows).reshape(2, 3) @ self._blocks[c]
        if m == 2:
            c0, a0, a1, a2, d0, d1, d2 = self._basis(0, q[0])
            c1, b0, b1, b2, e0, e1, e2 = self._basis(1, q[1])
            va, da, vb, db = (a0, a1, a2), (d0, d1, d2), (b0, b1, b2), (e0, e1, e2)
            rows = [x * y for x in va for y in vb]
            rows += [x * y for x in da for y in vb]
            rows += [x * y for x in va for y in db]
            return np.array(rows).reshape(3, 9) @ self._blocks[c0, c1]
        bases = [self._basis(a, q[a]) for a in range(m)]
        vals = [b[1:4] for b in bases]
        ders = [b[4:7] for b in bases]
        rows = _outer(vals)
        for a in range(m):
            rows += _outer([ders[b] if b == a else vals[b] for b in range(m)])
        return np.array(rows).reshape(m + 1, -1) @ self._blocks[tuple(b[0] for b in bases)]

    def value(self, q: Sequence[float]) -> np.ndarray:
        """f(q), shape (K,); q inside the box."""
        bases = [self._basis(a, q[a]) for a in range(self.m)]
        w = _outer([b[1:4] for b in bases])
        return np.array(w) @ self._blocks[tuple(b[0] for b in bases)]


def quadratic_basis(
    t: list[float], n: int, x: float
) -> tuple[int, float, float, float, float, float, float]:
    """The three non-zero degree-2 B-spline basis values at x and their derivatives.

    Returns ``(c, N0, N1, N2, dN0, dN1, dN2)``: N_j belongs to basis function c + j.
    The recursion of ``eigenspace.manifold`` (Cox-de Boor), written out for degree 2.

    Parameters
    ----------
    t : list of float
        Knot vector.
    n : int
        Number of basis functions, ``len(t) - 3``.
    x : float
    """
    i = bisect.bisect_right(t, x) - 1
    i = min(max(i, 2), n - 1)  # clamp into the valid span range (x at the right end)
    t0, t1, t2, t3 = t[i - 1], t[i], t[i + 1], t[i + 2]
    h = t2 - t1
    u = (t2 - x) / h / (t2 - t0)
    v = (x - t1) / h / (t3 - t1)
    return (
        i - 2,
        (t2 - x) * u,
        (x - t0) * u + (t3 - x) * v,
        (x - t1) * v,
        -2.0 * u,
        2.0 * (u - v),
        2.0 * v,
    )


def _outer(lists: Sequence[Sequence[float]]) -> list[float]:
    """Flattened (C order) outer product of short sequences of floats."""
    out = list(lists[0])
    for nxt in lists[1:]:
        out = [x * y for x in out for y in nxt]
    return out


class FastRefiner:
    """:func:`eigenspace.search.refine` with its common case written out (quadratic grid models).

    From the nearest dense sample the first Gauss-Newton step is almost always
    short (below ``one_step`` learning steps) and lowers the cost: ``refine``
    then accepts it and stops after one jet and one value.  This does exactly
    that step, with the same arithmetic, and hands any other case (a long or
    failed step, a higher cost) to ``refine`` from the same start, so its
    answers are ``refine``'s.

    Parameters
    ----------
    manifold : SplineManifold
        Of degree 2.
    step : ndarray of shape (m,)
        A learning step per axis.
    box_tolerance : float
        See :func:`eigenspace.search.refine`.
    """

    def __init__(self, manifold: SplineManifold, step: np.ndarray, box_tolerance: float) -> None:
        if manifold.order != 2:
            raise ValueError(f"FastRefiner needs a quadratic manifold, got order {manifold.order}")
        self.manifold = manifold
        self.m = manifold.m
        self._jet = QuadraticJet(manifold.knots, manifold.coefficients)
        self._lo = manifold.lower.tolist()
        self._hi = manifold.upper.tolist()
        self._step = np.asarray(step, dtype=np.float64)
        self._stp = [float(s) for s in step]
        self.box_tolerance = float(box_tolerance)

    @staticmethod
    def suits(manifold: SplineManifold) -> bool:
        """Whether ``manifold`` is quadratic and its per-cell blocks take <= 64 MiB."""
        cells = math.prod(len(t) - 5 for t in manifold.knots)
        return manifold.order == 2 and cells * 3**manifold.m * manifold.dims * 8 <= 64 << 20

    def refine(self, f: np.ndarray, q0: np.ndarray, max_iter: int = MAX_ITER) -> Refinement:
        """Minimise ||f(q) - f|| from q0 (m,) in the box; see :func:`eigenspace.search.refine`.

        Undamped Gauss-Newton iterations that lower the cost are taken here (one jet
        and one value each); the first that does not, or a singular J^T J, hands the
        rest to ``refine`` from where the iteration stands (it damps).
        """
        m, lo, hi, stp = self.m, self._lo, self._hi, self._stp
        q = [min(max(v, lo[a]), hi[a]) for a, v in enumerate(q0.tolist())]
        jet = self._jet.jet(q)
        gram = (jet @ jet.T).tolist()
        h = (jet @ f).tolist()
        jtj = [row[1:] for row in gram[1:]]
        g = [h[1 + a] - gram[0][1 + a] for a in range(m)]  # -J^T (f(q) - f_c)
        cost = max(gram[0][0] - 2.0 * h[0] + float(f @ f), 0.0)
        delta = _solve_spd(jtj, g)
        if delta is not None:
            q_new = [min(max(q[a] + delta[a], lo[a]), hi[a]) for a in range(m)]
            if all(abs(q_new[a] - q[a]) <= REFINE_TOL * stp[a] for a in range(m)):
                # converged at the start: refine's answer after its first iteration
                return self._answer(q, jet[0] - f, delta, jtj)
            r1 = self._jet.value(q_new) - f
            cost1 = float(r1 @ r1)
            if cost1 <= cost:
                if all(abs(delta[a]) <= ONE_STEP * stp[a] for a in range(m)):
                    out1 = False
                    for a in range(m):
                        lim = self.box_tolerance * stp[a]
                        over = q[a] + delta[a] - q_new[a]
                        if (q_new[a] <= lo[a] and over < -lim) or (
                            q_new[a] >= hi[a] and over > lim
                        ):
                            out1 = True
                    return Refinement(np.array(q_new), math.sqrt(cost1), 1, out1, np.array(jtj))
                if max_iter > 1:  # a long step, accepted: iterate on from where it landed
                    return self._after_step(f, q_new, max_iter)
        return refine(self.manifold, f, np.array(q), step=self._step,
                      box_tolerance=self.box_tolerance, max_iter=max_iter)  # fmt: skip

    def _after_step(self, f: np.ndarray, q_new: list[float], max_iter: int) -> Refinement:
        """The iterations after an accepted first step (refine's, one fewer allowed)."""
        res = self.refine(f, np.array(q_new), max_iter - 1)
        return Refinement(res.q, res.distance, res.iterations + 1, res.outside, res.jtj)

    def step_table(self, density: Sequence[int]) -> np.ndarray | None:
        """:func:`dense_pseudo_inverses` of the manifold (built on first use, then cached),
        or None when it would take more than ``MAX_STEP_TABLE_BYTES``."""
        if "_table" not in self.__dict__:
            size = math.prod(density) * self.m * self.manifold.dims * 4
            table = (
                dense_pseudo_inverses(self.manifold, density)
                if size <= MAX_STEP_TABLE_BYTES
                else None
            )
            if table is not None:
                table.setflags(write=False)
            self.__dict__["_table"] = table  # idempotent: a race builds it twice
        return self.__dict__["_table"]

    def refine_from_sample(
        self, f: np.ndarray, q0: np.ndarray, r0: np.ndarray, d0: float, pinv: np.ndarray
    ) -> Refinement | None:
        """:meth:`refine` from a dense sample whose first Gauss-Newton step is in the table.

        Parameters
        ----------
        f : ndarray of shape (K,)
        q0 : ndarray of shape (m,)
            The dense sample (inside the box).
        r0 : ndarray of shape (K,)
            f(q0) - f.
        d0 : float
            ||r0||.
        pinv : ndarray of shape (m, K)
            (J^T J)^-1 J^T at q0 (:meth:`step_table`'s row).

        Returns
        -------
        Refinement or None
            ``refine``'s answer: its first iteration (the Gauss-Newton step from q0)
            from the table, then, when that step is below ``one_step`` learning steps,
            nothing more (``jtj`` None: it is (pinv pinv^T)^-1), else ``refine``'s
            iterations from where the step lands.  None when the step does not lower
            the cost or has no table entry (then call :meth:`refine`: it damps).
        """
        m, lo, hi, stp = self.m, self._lo, self._hi, self._stp
        delta = (pinv @ r0).tolist()  # the negated Gauss-Newton step
        if delta[0] != delta[0]:
            return None  # NaN: no table entry (a flat manifold)
        q = q0.tolist()
        q_new = [min(max(q[a] - delta[a], lo[a]), hi[a]) for a in range(m)]
        if all(abs(q_new[a] - q[a]) <= REFINE_TOL * stp[a] for a in range(m)):
            return self._answer(q, None, [-v for v in delta], None, d0)
        r1 = self._jet.value(q_new) - f
        cost1 = float(r1 @ r1)
        if cost1 > d0 * d0:
            return None
        if not all(abs(delta[a]) <= ONE_STEP * stp[a] for a in range(m)):
            return self._after_step(f, q_new, MAX_ITER)  # a long step, accepted
        out1 = False
        for a in range(m):
            lim = self.box_tolerance * stp[a]
            over = q[a] - delta[a] - q_new[a]
            if (q_new[a] <= lo[a] and over < -lim) or (q_new[a] >= hi[a] and over > lim):
                out1 = True
        return Refinement(np.array(q_new), math.sqrt(cost1), 1, out1, None)

    def _answer(
        self,
        q: list[float],
        r: np.ndarray | None,
        delta: list[float],
        jtj: list[list[float]] | None,
        distance: float | None = None,
    ) -> Refinement:
        """The result at q (no step taken), with refine's test of an active clamp."""
        outside = False
        lo, hi = self._lo, self._hi
        for a in range(self.m):
            lim = self.box_tolerance * self._stp[a]
            if (q[a] <= lo[a] and delta[a] < -lim) or (q[a] >= hi[a] and delta[a] > lim):
                outside = True
        d = math.sqrt(float(r @ r)) if r is not None else distance
        assert d is not None
        return Refinement(np.array(q), d, 1, outside, None if jtj is None else np.array(jtj))


#: Largest table of per-dense-point Gauss-Newton steps [bytes, float32] built by
#: :func:`dense_pseudo_inverses` (pcb's 251^2 x 2 x 15: 7.6 MB; hole-slot's 65^3 x 3 x 10: 33 MB).
MAX_STEP_TABLE_BYTES = 64 << 20


def dense_pseudo_inverses(manifold: SplineManifold, density: Sequence[int]) -> np.ndarray:
    """(J^T J)^-1 J^T at every dense sample, J = df/dq, shape (P, m, K), float32.

    The dense samples are those of ``manifold.resample(density)`` (C order); J
    comes from the same per-axis design matrices with one derivative axis.  A
    sample whose J^T J is not safely invertible (a flat manifold) gets NaN rows
    (the caller then iterates instead).

    Parameters
    ----------
    manifold : SplineManifold
        Of degree 2.
    density : sequence of m ints

    Returns
    -------
    ndarray of shape (P, m, K), float32
    """
    m = manifold.m
    values, derivs = [], []
    for a, d in enumerate(density):
        x = np.linspace(manifold.lower[a], manifold.upper[a], int(d))
        t = manifold.knots[a].tolist()
        b = np.zeros((int(d), len(t) - 3))
        db = np.zeros_like(b)
        for r, xv in enumerate(x.tolist()):
            c, *w = quadratic_basis(t, len(t) - 3, xv)
            b[r, c : c + 3] = w[:3]
            db[r, c : c + 3] = w[3:]
        values.append(b)
        derivs.append(db)
    # J_a, the derivative along axis a at every dense sample, (P, K): the coefficients
    # contracted with one design matrix per axis (the derivative one on axis a), each
    # contraction one matmul on a contiguous (before, n, after) view
    jac = []
    for a in range(m):
        x = manifold.coefficients
        before = 1
        for ax in range(m):
            mat = derivs[ax] if ax == a else values[ax]
            n = mat.shape[1]
            x = np.matmul(mat, x.reshape(before, n, -1))
            before *= mat.shape[0]
        jac.append(x.reshape(before, manifold.dims))
    a_ = [[np.einsum("pk,pk->p", jac[a], jac[c]) for c in range(m)] for a in range(m)]
    inv, bad = _spd_inverses(a_)
    out = np.empty((jac[0].shape[0], m, manifold.dims), dtype=np.float32)
    for a in range(m):
        row = inv[a][0][:, np.newaxis] * jac[0]
        for c in range(1, m):
            row += inv[a][c][:, np.newaxis] * jac[c]
        out[:, a, :] = row
    out[bad] = np.nan
    return out


def _spd_inverses(a: list[list[np.ndarray]]) -> tuple[list[list[np.ndarray]], np.ndarray]:
    """Inverses of many small symmetric matrices, entry by entry: ``a[i][j]`` of shape (P,).

    Closed forms for m <= 3 (numpy's batched ``inv`` calls LAPACK once per matrix);
    ``bad`` (P,) marks matrices that are not safely positive definite (a Cholesky
    pivot below 1e-12 of its diagonal entry), whose inverse is left at the identity.
    """
    m = len(a)
    if m == 1:
        bad = ~(a[0][0] > 0.0)
        return [[1.0 / np.where(bad, 1.0, a[0][0])]], bad
    if m == 2:
        a00, a01, a11 = a[0][0], a[0][1], a[1][1]
        det = a00 * a11 - a01 * a01
        bad = ~((a00 > 0.0) & (det > 1e-12 * a00 * a11))
        det = np.where(bad, 1.0, det)
        i00, i11, i01 = a11 / det, a00 / det, -a01 / det
        i00[bad], i11[bad], i01[bad] = 1.0, 1.0, 0.0
        return [[i00, i01], [i01, i11]], bad
    if m == 3:
        a00, a01, a02, a11, a12, a22 = a[0][0], a[0][1], a[0][2], a[1][1], a[1][2], a[2][2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s11 = a11 - a01 * a01 / a00
            s22 = a22 - a02 * a02 / a00 - (a12 - a02 * a01 / a00) ** 2 / s11
        bad = ~((a00 > 0.0) & (s11 > 1e-12 * a11) & (s22 > 1e-12 * a22))
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        det = np.where(bad, 1.0, a00 * c00 + a01 * c01 + a02 * c02)
        cof = {(0, 0): c00, (0, 1): c01, (0, 2): c02, (1, 1): c11, (1, 2): c12, (2, 2): c22}
        inv = [[cof[min(i, j), max(i, j)] / det for j in range(3)] for i in range(3)]
        for i in range(3):
            for j in range(3):
                inv[i][j][bad] = float(i == j)
        return inv, bad
    stacked = np.stack([np.stack(row, axis=-1) for row in a], axis=-2)  # (P, m, m)
    pivots = np.linalg.eigvalsh(stacked)
    bad = ~(pivots[:, 0] > 1e-12 * pivots[:, -1])
    stacked[bad] = np.eye(m)
    full = np.linalg.inv(stacked)
    return [[full[:, i, j] for j in range(m)] for i in range(m)], bad
