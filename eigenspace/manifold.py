"""The parametric manifold f(q) (eq. 11-12): a tensor-product B-spline in eigenspace.

The spline interpolates the learning projections f_j over the grid of
displacements.  Coefficients solve the interpolation problem axis by axis
(the tensor-product problem is separable; scipy's ``make_interp_spline``
knots, a banded solve of each axis's collocation system: a model loads
without importing scipy.interpolate), so every grid projection is reproduced
exactly.  Two evaluators share the coefficients:

* :meth:`SplineManifold.resample` — dense resampling on a regular grid with
  per-axis design matrices (the paper's 251 x 251 / 65^3 point sets);
* :meth:`SplineManifold.value_and_jacobian` — f(q) and df/dq at one q from
  the (order + 1)^m local coefficients and the Cox-de Boor basis, used by the
  continuous refinement of :mod:`eigenspace.search`.  It allocates nothing
  shared, so it is safe to call from several threads at once.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np

from .errors import AxesError

_LETTERS = "abcdefgh"


def validate_axes(axes: Sequence[np.ndarray], order: int) -> tuple[np.ndarray, ...]:
    """Check the learning axes and return them as float64 arrays.

    Raises
    ------
    AxesError
        Empty list, more than 8 axes, an axis that is not 1-D, non-finite,
        not strictly increasing, or shorter than ``order + 1`` samples.
    """
    if isinstance(axes, np.ndarray) and axes.ndim == 1:
        axes = [axes]
    try:
        out = tuple(np.asarray(a, dtype=np.float64) for a in axes)
    except (TypeError, ValueError) as exc:
        raise AxesError(f"axes must be a sequence of 1-D numeric arrays: {exc}") from None
    if not 1 <= len(out) <= len(_LETTERS):
        raise AxesError(
            f"need between 1 and {len(_LETTERS)} axes (degrees of freedom), got {len(out)}"
        )
    for i, a in enumerate(out):
        if a.ndim != 1:
            raise AxesError(f"axis {i} must be 1-D, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise AxesError(f"axis {i} contains NaN or inf")
        if a.size < order + 1:
            raise AxesError(
                f"axis {i} has {a.size} sample(s); a B-spline of order {order} needs at least {order + 1}"
            )
        if np.any(np.diff(a) <= 0):
            raise AxesError(f"axis {i} must be strictly increasing, got {a.tolist()[:8]}...")
    return out


def _outer(lists: list[list[float]]) -> list[float]:
    """Flattened (C order) outer product of short lists of floats."""
    out = lists[0]
    for nxt in lists[1:]:
        out = [x * y for x in out for y in nxt]
    return out


def _basis(t: list[float], k: int, n: int, x: float) -> tuple[int, list[float], list[float]]:
    """Non-zero B-spline basis values and first derivatives at x.

    Returns ``(i, N, dN)`` where ``N[j]``/``dN[j]`` belong to basis function
    ``i - k + j`` (j = 0..k).  Cox-de Boor recursion (Piegl & Tiller A2.2/A2.3).
    """
    i = bisect.bisect_right(t, x) - 1
    i = min(max(i, k), n - 1)  # clamp into the valid span range (x at the right end)
    if k == 2:
        # Quadratic (the paper's order), unrolled: the same recursion written out.
        t0, t1, t2, t3 = t[i - 1], t[i], t[i + 1], t[i + 2]
        h = t2 - t1
        a1 = (t2 - x) / h  # N_{i-1,1}
        b1 = (x - t1) / h  # N_{i,1}
        u = a1 / (t2 - t0)
        v = b1 / (t3 - t1)
        return (
            i,
            [(t2 - x) * u, (x - t0) * u + (t3 - x) * v, (x - t1) * v],
            [-2.0 * u, 2.0 * (u - v), 2.0 * v],
        )
    left = [0.0] * (k + 1)
    right = [0.0] * (k + 1)
    nb = [1.0] + [0.0] * k
    prev: list[float] = [1.0]
    for j in range(1, k + 1):
        left[j] = x - t[i + 1 - j]
        right[j] = t[i + j] - x
        saved = 0.0
        for r in range(j):
            temp = nb[r] / (right[r + 1] + left[j - r])
            nb[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        nb[j] = saved
        if j == k - 1:
            prev = nb[:k].copy()
    if k == 0:
        return i, nb, [0.0]
    # dN_{i-k+j,k} = k (N_{i-k+j,k-1}/(t_{i+j}-t_{i-k+j}) - N_{i-k+j+1,k-1}/(t_{i+j+1}-t_{i-k+j+1}))
    d = [0.0] * (k + 1)
    for j in range(k + 1):
        idx = i - k + j
        term = 0.0
        if j >= 1:
            term += prev[j - 1] / (t[idx + k] - t[idx])
        if j <= k - 1:
            term -= prev[j] / (t[idx + k + 1] - t[idx + 1])
        d[j] = k * term
    return i, nb, d


def _not_a_knot(x: np.ndarray, k: int) -> np.ndarray:
    """The interpolating spline's knot vector over sites ``x`` (scipy's choice, de Boor XIII(12)).

    Odd k: the sites, without k // 2 + 1 at each end; even k (the paper's quadratic):
    the midpoints between sites, without k // 2 at each end; end knots k + 1 times.
    """
    if k % 2 == 1:
        k2, inner = (k + 1) // 2, x.copy()
    else:
        k2, inner = k // 2, (x[1:] + x[:-1]) / 2
    inner = inner[k2:-k2] if k2 else inner
    return np.r_[(x[0],) * (k + 1), inner, (x[-1],) * (k + 1)]


def _design_matrix(t: np.ndarray, k: int, x: Sequence[float] | np.ndarray) -> np.ndarray:
    """(len(x), n) B-spline basis values at the points ``x`` (n = len(t) - k - 1)."""
    n = len(t) - k - 1
    tl = [float(v) for v in t]
    out = np.zeros((len(x), n))
    for r, xv in enumerate(np.asarray(x, dtype=np.float64)):
        i, nb, _ = _basis(tl, k, n, float(xv))
        out[r, i - k : i + 1] = nb
    return out


def _solve_collocation(
    t: np.ndarray, k: int, x: Sequence[float] | np.ndarray, rhs: np.ndarray
) -> np.ndarray:
    """Spline coefficients (n, ...) interpolating ``rhs`` (n, ...) at the sites ``x``.

    The collocation matrix has k + 1 non-zeros per row around the diagonal, so
    it is solved in banded form: linear in the number of sites, where a dense
    solve of a 10^4-sample axis takes the better part of a minute and 800 MB.
    scipy.linalg, not scipy.interpolate, whose import would be most of a
    locate command's start-up.
    """
    from scipy.linalg import solve_banded

    n = len(t) - k - 1
    tl = [float(v) for v in t]
    rows = [_basis(tl, k, n, float(xv))[:2] for xv in np.asarray(x, dtype=np.float64)]
    lower = max(r - (i - k) for r, (i, _) in enumerate(rows))
    upper = max(i - r for r, (i, _) in enumerate(rows))
    lower, upper = max(lower, 0), max(upper, 0)
    ab = np.zeros((lower + upper + 1, n))
    for r, (i, nb) in enumerate(rows):
        for j in range(k + 1):
            c = i - k + j
            ab[upper + r - c, c] = nb[j]
    return solve_banded((lower, upper), ab, rhs)


class SplineManifold:
    """A tensor-product B-spline f: R^m -> R^K over a box.

    Parameters
    ----------
    axes : sequence of m ndarrays
        The learning grid, strictly increasing per axis (caller's units).
    knots : sequence of m ndarrays
        Knot vector per axis.
    coefficients : ndarray of shape (n_1, ..., n_m, K)
    order : int
        Polynomial degree per axis (2 = quadratic, the paper's choice).
    """

    def __init__(
        self,
        axes: Sequence[np.ndarray],
        knots: Sequence[np.ndarray],
        coefficients: np.ndarray,
        order: int,
    ) -> None:
        self.axes = tuple(np.asarray(a, dtype=np.float64) for a in axes)
        self.knots = tuple(np.asarray(t, dtype=np.float64) for t in knots)
        self.coefficients = np.ascontiguousarray(coefficients, dtype=np.float64)
        self.order = int(order)
        self.m = len(self.axes)
        self.dims = int(self.coefficients.shape[-1])
        self.lower = np.array([a[0] for a in self.axes])
        self.upper = np.array([a[-1] for a in self.axes])
        self._t_lists = [t.tolist() for t in self.knots]
        self._n = [len(t) - self.order - 1 for t in self.knots]
        if tuple(self._n) != self.coefficients.shape[:-1]:
            raise ValueError(
                f"coefficient shape {self.coefficients.shape} does not match knot vectors ({self._n})"
            )
        self.coefficients.setflags(write=False)
        # Contiguous (order+1)^m x K coefficient block per cell, for fast local
        # evaluation (skipped when it would be large: then slices are used).
        n_cells = math.prod(n - self.order for n in self._n)
        block_len = (self.order + 1) ** self.m
        self._blocks: np.ndarray | None = None
        if n_cells * block_len * self.dims * 8 <= 64 * 2**20:
            blocks = np.empty([n - self.order for n in self._n] + [block_len, self.dims])
            for cell in np.ndindex(*blocks.shape[: self.m]):
                sl = tuple(slice(c, c + self.order + 1) for c in cell)
                blocks[cell] = self.coefficients[sl].reshape(block_len, self.dims)
            blocks.setflags(write=False)
            self._blocks = blocks

    @classmethod
    def interpolate(
        cls, axes: Sequence[np.ndarray], values: np.ndarray, order: int = 2
    ) -> SplineManifold:
        """Fit the interpolating spline through grid values.

        Parameters
        ----------
        axes : sequence of m ndarrays of lengths n_1..n_m
        values : ndarray of shape (n_1, ..., n_m, K)
            f_j on the grid (eq. 11), in C order over the axes.
        order : int
        """
        coef = np.asarray(values, dtype=np.float64)
        knots = []
        for a, x in enumerate(axes):
            t = _not_a_knot(np.asarray(x, dtype=np.float64), order)
            moved = np.moveaxis(coef, a, 0)
            solved = _solve_collocation(t, order, x, moved.reshape(len(x), -1)).reshape(moved.shape)
            coef = np.moveaxis(solved, 0, a)
            knots.append(t)
        return cls(axes, knots, coef, order)

    def resample(self, density: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate the manifold on a dense regular grid spanning the learned box.

        Parameters
        ----------
        density : sequence of m ints
            Samples per axis (>= 2).

        Returns
        -------
        points : ndarray of shape (P, K)
            f(q) at the dense samples, P = prod(density), C order.
        q : ndarray of shape (P, m)
            The displacement of each dense sample.
        """
        grids = [
            np.linspace(lo, hi, int(d))
            for lo, hi, d in zip(self.lower, self.upper, density, strict=True)
        ]
        x = self.coefficients
        for a, (g, t) in enumerate(zip(grids, self.knots, strict=True)):
            b = _design_matrix(t, self.order, g)  # (d_a, n_a)
            x = np.moveaxis(np.tensordot(b, x, axes=([1], [a])), 0, a)
        points = np.ascontiguousarray(x.reshape(-1, self.dims))
        mesh = np.meshgrid(*grids, indexing="ij")
        q = np.stack([g.ravel() for g in mesh], axis=1)
        return points, q

    def jet(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """f(q) and its first partial derivatives at one point, stacked.

        Parameters
        ----------
        q : sequence of m floats
            Inside the learned box (clamped by the caller).

        Returns
        -------
        ndarray of shape (m + 1, K)
            Row 0 is f(q); row 1 + a is df/dq_a (eigenspace units per axis unit).

        Notes
        -----
        Only the (order + 1)^m coefficients of the cell containing q matter; they
        are weighted by the tensor product of the per-axis basis values (and of
        one derivative for each partial), all in one small matrix product.
        """
        k = self.order
        spans = []
        vals = []
        ders = []
        for a in range(self.m):
            i, nb, db = _basis(self._t_lists[a], k, self._n[a], float(q[a]))
            spans.append(i)
            vals.append(nb)
            ders.append(db)
        rows = [_outer(vals)]
        for a in range(self.m):
            rows.append(_outer([ders[b] if b == a else vals[b] for b in range(self.m)]))
        if self._blocks is not None:
            block = self._blocks[tuple(i - k for i in spans)]
        else:
            block = self.coefficients[tuple(slice(i - k, i + 1) for i in spans)].reshape(
                -1, self.dims
            )
        return np.array(rows) @ block

    def value(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """f(q) alone at one point, shape (K,): row 0 of :meth:`jet`, cheaper."""
        k = self.order
        spans = []
        vals = []
        for a in range(self.m):
            i, nb, _ = _basis(self._t_lists[a], k, self._n[a], float(q[a]))
            spans.append(i)
            vals.append(nb)
        if self._blocks is not None:
            block = self._blocks[tuple(i - k for i in spans)]
        else:
            block = self.coefficients[tuple(slice(i - k, i + 1) for i in spans)].reshape(
                -1, self.dims
            )
        return np.array(_outer(vals)) @ block

    def value_and_jacobian(self, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """f(q) of shape (K,) and the Jacobian df/dq of shape (K, m); see :meth:`jet`."""
        out = self.jet(q)
        return out[0], out[1:].T

    def evaluate(self, q: np.ndarray) -> np.ndarray:
        """f(q) at points q of shape (P, m) (or (m,)), via scipy's NdBSpline."""
        from scipy.interpolate import NdBSpline

        spl = NdBSpline(self.knots, self.coefficients, self.order, extrapolate=False)
        return np.asarray(spl(np.atleast_2d(q)))
