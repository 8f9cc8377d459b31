"""The locate hot path of grid models: the nearest dense manifold point without a
KD-tree (eq. 15's start), and the dispatch to :mod:`eigenspace.fastrefine`.

The dense manifold of a grid model is a regular grid in q (``SplineManifold.resample``),
so its nearest point to f can be found in two brute-force steps over small,
contiguous arrays instead of a tree walk: the nearest *learning* projection f_j
(a few hundred to a few thousand rows, one matrix-vector product), then the
nearest dense point in a window of ``WINDOW_STEPS`` learning steps around q_j
on every axis.  Right after a render (cold caches) the tree walk costs a chain of
dependent cache misses and ~10 us of ``cKDTree.query`` call overhead; the two
products read ~0.1 MB in a few calls.

The answer is the KD-tree's whenever the global nearest dense point lies within
the window of the nearest learning sample.  That fails where the nearest learning
projection can lie learning steps away from the view (far from the manifold, or
a coupled translation and rotation: hole-slot), so ``search="auto"`` uses the
window only on models where it agrees with the KD-tree (:meth:`GridSearch.agrees`).
Read-only after construction but for idempotent caches, hence thread-safe.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .fastrefine import FastRefiner
from .manifold import SplineManifold
from .search import Refinement
from .uncertainty import gauss_newton_covariance

__all__ = [
    "MAX_WINDOW_POINTS",
    "WINDOW_STEPS",
    "GridSearch",
    "HotPath",
    "covariance_from_pinv",
    "covariance_of",
]

#: Above this window size [dense points] ``search="auto"`` uses the KD-tree: the window's
#: brute force grows with the density (pcb's 251^2: 27^2 points; 1000^2: 101^2, ~1 MB).
MAX_WINDOW_POINTS = 8192

#: Half-width of the dense window around the nearest learning sample [learning steps].
#: The nearest dense point of an in-range view lies within about half a learning step
#: of its nearest learning sample; 1 leaves room for a sample that is nearest in f but
#: not in q (a manifold that bends), at a window of (2 x 1 x dense-per-step + 1)^m
#: points (pcb: 27^2, hole-slot: 15^3).
WINDOW_STEPS = 1.0


class GridSearch:
    """Nearest dense manifold point of a grid model by two brute-force stages.

    Parameters
    ----------
    axes : sequence of m ndarrays
        The learning grid (strictly increasing per axis).
    grid_points : ndarray of shape (M, K)
        The learning projections f_j, C order over ``axes``.
    dense_points : ndarray of shape (P, K)
        The dense manifold, C order over ``density``, spanning the learned box.
    density : sequence of m ints
        Dense samples per axis.
    window_steps : float
        Half-width of the dense window [learning steps].
    """

    def __init__(
        self,
        axes: Sequence[np.ndarray],
        grid_points: np.ndarray,
        dense_points: np.ndarray,
        density: Sequence[int],
        window_steps: float = WINDOW_STEPS,
    ) -> None:
        self.m = len(axes)
        self.density = tuple(int(d) for d in density)
        k = int(dense_points.shape[1])
        self._coarse = np.ascontiguousarray(grid_points, dtype=np.float64)
        # half squared norms: argmin of |p|^2 / 2 - p.f is the nearest p
        self._coarse_hsq = 0.5 * np.einsum("ij,ij->i", self._coarse, self._coarse)
        self._grid_shape = tuple(a.size for a in axes)
        self._dense = dense_points.reshape(*self.density, k)
        self._flat_dense = dense_points
        self._dense_hsq = 0.5 * np.einsum("ij,ij->i", dense_points, dense_points).reshape(
            self.density
        )
        # per learning sample and axis: the dense index range [start, stop) of its window
        self._ranges: list[list[tuple[int, int]]] = []
        for ax, d in zip(axes, self.density, strict=True):
            lo, hi = float(ax[0]), float(ax[-1])
            scale = (d - 1) / (hi - lo)
            rows = []
            for j in range(ax.size):
                step = float(np.diff(ax)[min(j, ax.size - 2)]) if ax.size > 1 else hi - lo
                left = float(ax[j - 1] - ax[j]) if j > 0 else -step
                right = float(ax[j + 1] - ax[j]) if j + 1 < ax.size else step
                c = (float(ax[j]) - lo) * scale
                start = max(0, math.floor(c + window_steps * left * scale))
                stop = min(d, math.ceil(c + window_steps * right * scale) + 1)
                rows.append((start, stop))
            self._ranges.append(rows)
        #: the largest window [dense points]: the work of the second stage
        self.window_points = math.prod(max(b - a for a, b in rows) for rows in self._ranges)
        self._strides = [int(np.prod(self.density[a + 1 :])) for a in range(self.m)]
        self._gstrides = [int(np.prod(self._grid_shape[a + 1 :])) for a in range(self.m)]

    def nearest(self, f: np.ndarray) -> tuple[int, float]:
        """Flat index of and distance to the nearest dense point in the window, for f (K,).

        The distance is recomputed directly for the winner (no cancellation in
        ||p||^2 - 2 p.f).
        """
        i, d, _ = self._finish(self._nearest_flat(f), f)
        return i, d

    def _nearest_flat(self, f: np.ndarray) -> int:
        j = int(np.argmin(self._coarse_hsq - self._coarse @ f))
        sl = []
        starts = []
        for a in range(self.m):
            ja = (j // self._gstrides[a]) % self._grid_shape[a]
            start, stop = self._ranges[a][ja]
            sl.append(slice(start, stop))
            starts.append(start)
        win = self._dense[tuple(sl)]
        score = self._dense_hsq[tuple(sl)] - win @ f
        w = int(np.argmin(score))
        flat = 0
        for a in range(self.m - 1, -1, -1):
            n = score.shape[a]
            flat += (starts[a] + w % n) * self._strides[a]
            w //= n
        return flat

    def agrees(self, tree: Any, manifold: SplineManifold, noise: float, n: int = 256) -> bool:
        """Whether :meth:`nearest` finds the KD-tree's point for n views near the manifold.

        The views are f(q) at uniform random q in the box plus isotropic noise of
        norm ``noise`` (e.g. the out-of-range threshold: the largest d of an in-range
        view); seeded, so a model decides the same way every time it is built.  Where
        the nearest learning projection can lie learning steps from the view (a
        coupled translation and rotation, e.g. hole-slot: 83 of 200 renders), the
        window misses the nearest dense point and the KD-tree stays the default.

        Parameters
        ----------
        tree : eigenspace.search.DenseIndex
        manifold : SplineManifold
        noise : float
        n : int
        """
        rng = np.random.default_rng(0)
        lo, hi = manifold.lower, manifold.upper
        k = self._flat_dense.shape[1]
        for q in rng.uniform(lo, hi, (n, self.m)):
            e = rng.normal(size=k)
            f = manifold.value(q) + noise * e / np.linalg.norm(e)
            if tree.nearest(f)[0] != self._nearest_flat(f):
                return False
        return True

    def nearest_residual(self, f: np.ndarray) -> tuple[int, float, np.ndarray]:
        """:meth:`nearest` and the residual f(q_i) - f, shape (K,)."""
        return self._finish(self._nearest_flat(f), f)

    def _finish(self, flat: int, f: np.ndarray) -> tuple[int, float, np.ndarray]:
        r = self._flat_dense[flat] - f
        return flat, math.sqrt(float(r @ r)), r


class HotPath:
    """The locate hot path of a grid model: the search decision, the window search and
    the refinement's first step from the step table.

    Parameters
    ----------
    manifold : SplineManifold
    axes : sequence of m ndarrays
        The learning grid.
    grid_points : ndarray of shape (M, K)
    dense_points : ndarray of shape (P, K)
    density : sequence of m ints
    step : ndarray of shape (m,)
        A learning step per axis.
    box_tolerance : float
    index : eigenspace.search.DenseIndex
        The KD-tree over ``dense_points`` (``search="index"`` and the reference of
        :meth:`GridSearch.agrees`).
    threshold : float
        The out-of-range threshold on d (the noise of :meth:`GridSearch.agrees`).
    """

    def __init__(
        self,
        manifold: SplineManifold,
        axes: Sequence[np.ndarray],
        grid_points: np.ndarray,
        dense_points: np.ndarray,
        density: Sequence[int],
        step: np.ndarray,
        box_tolerance: float,
        index: Any,
        threshold: float,
    ) -> None:
        self.manifold = manifold
        self.grid = GridSearch(axes, grid_points, dense_points, density)
        self.refiner = (
            FastRefiner(manifold, step, box_tolerance) if FastRefiner.suits(manifold) else None
        )
        self.density = tuple(density)
        self._dense = dense_points
        self._index = index
        self._threshold = float(threshold)

    def auto(self) -> str:
        """What ``search="auto"`` means for this model (decided on first use, then cached).

        ``"grid"`` when the dense window is small (``MAX_WINDOW_POINTS``) and the
        window search finds the KD-tree's nearest point for views near the
        manifold (:meth:`GridSearch.agrees`); ``"index"`` otherwise.
        """
        out = self.__dict__.get("_auto")
        if out is None:
            grid = self.grid.window_points <= MAX_WINDOW_POINTS and self.grid.agrees(
                self._index, self.manifold, self._threshold
            )
            out = "grid" if grid else "index"
            self.__dict__["_auto"] = out  # idempotent: a race decides twice, the same way
        return out

    def warm_up(self, model: Any = None) -> None:
        """Decide :meth:`auto` and build the step table now (both are built on first use),
        and ``model``'s compiled locate (:meth:`kernel`, compiled or loaded from the cache)."""
        self.auto()
        if self.refiner is not None:
            self.refiner.step_table(self.density)
        kern = None if model is None else self.kernel(model)
        if kern is not None:
            kern.warm_up()

    def locate_image(self, model: Any, image: Any, search: str, precision: str) -> Any:
        """``model.locate(image)`` by the compiled locate (:meth:`kernel`), or None where it
        has not that case (no numba, another image type, precision or search).  Once the
        kernel is built, its own ``locate_image`` answers in place of this method."""
        self.kernel(model)  # puts the image locate in place of this method
        return self.__dict__["locate_image"](model, image, search, precision)

    def locate_point(self, model: Any, f: np.ndarray, residual: float | None, search: str) -> Any:
        """``model``'s locate of point f (K,) by the compiled locate (:meth:`kernel`), or None
        where it has not that search (or no numba)."""
        kern = self.kernel(model)
        mode = None if kern is None else kern.modes.get(search)
        return None if mode is None else kern.locate_point(f, residual, mode)

    def kernel(self, model: Any) -> Any:
        """:func:`eigenspace.kernels.kernel_of` ``model`` (this hot path's model; built on
        first use, then cached): the compiled locate, or None."""
        out = self.__dict__.get("_kernel", self)
        if out is self:
            from .kernels import kernel_of  # imports numba: only where a grid model locates

            out = kernel_of(model)
            # model.locate calls the kernel's locate_image directly: one Python frame less;
            # a prefilter the kernel has not (kind -1: the high-pass) keeps every image on
            # the numpy path, decided once here rather than on every call
            images = _no_kernel if out is None or out.kind < 0 else out.locate_image
            self.__dict__["locate_image"] = images
            self.__dict__["_kernel"] = out  # idempotent: a race builds it twice
        return out

    def nearest(self, f: np.ndarray, search: str) -> tuple[int, float, np.ndarray]:
        """The nearest dense sample by ``"grid"``, ``"index"`` or ``"exhaustive"``:
        (flat index, distance, f(q_i) - f)."""
        if search == "grid":
            return self.grid.nearest_residual(f)
        i, d = self._index.nearest(f) if search == "index" else self._index.nearest_exhaustive(f)
        return i, d, self._dense[i] - f

    def step(
        self, f: np.ndarray, i: int, q0: np.ndarray, r0: np.ndarray, d0: float
    ) -> tuple[Refinement, np.ndarray] | None:
        """:meth:`FastRefiner.refine_from_sample` from dense sample i with its table row.

        Returns the refinement and the row ((J^T J)^-1 J^T at q0, (m, K)), or None
        (no table, or not the short-step case: then refine as usual).
        """
        fr = self.refiner
        table = None if fr is None else fr.step_table(self.density)
        if fr is None or table is None:
            return None
        pinv = table[i]
        res = fr.refine_from_sample(f, q0, r0, d0, pinv)
        return None if res is None else (res, pinv)


def _no_kernel(model: Any, image: Any, search: str, precision: str) -> None:
    """:meth:`HotPath.locate_image` without a compiled locate: the numpy path."""
    return None


def covariance_of(
    res: Refinement, pinv: np.ndarray, dims: int, floor_variance: float, scale: np.ndarray | None
) -> Callable[[], np.ndarray]:
    """The covariance of a :meth:`HotPath.step` result, as a function (Location's lazy field):
    from its J^T J when the refinement iterated, else from the table row ``pinv``."""
    if res.jtj is None:
        return functools.partial(covariance_from_pinv, pinv, res.distance, dims, floor_variance,
                                 scale)  # fmt: skip
    return functools.partial(gauss_newton_covariance, res.jtj, res.distance, dims,
                             floor_variance, scale)  # fmt: skip


def covariance_from_pinv(
    pinv: np.ndarray,
    distance: float,
    dims: int,
    floor_variance: float,
    scale: np.ndarray | None,
) -> np.ndarray:
    """:func:`eigenspace.uncertainty.gauss_newton_covariance` from (J^T J)^-1 J^T (m, K).

    J^T J = (pinv pinv^T)^-1.
    """
    p64 = pinv.astype(np.float64)
    jtj = np.linalg.inv(p64 @ p64.T)
    return gauss_newton_covariance(jtj, float(distance), dims, floor_variance, scale)
