"""The locate hot path of grid models as one compiled call (numba), when numba is installed.

Right after a render every numpy call of the locate path is cold (~12 us each
against ~1 us warm) and the path makes ~50 of them; the arithmetic itself is
reading the eigenvectors once (128 x 128 x 16 float32: 1 MB).  So the whole
path -- prefilter (eq. 3's input), energy, projection (eq. 14), distance from
feature space, nearest dense manifold sample (window search, KD-tree or
exhaustive), the refinement on the spline (eq. 15: the step table's first
Gauss-Newton step, then :func:`eigenspace.search.refine`'s Levenberg-Marquardt
written out) and the in-range tests -- is one ``@njit`` call here.

Each piece mirrors the numpy reference it replaces, with the same arithmetic and
the same decisions (same nearest sample, same iterations, same ``in_range``):
only the projection's float32 sums are reassociated (``fastmath`` there alone).
:class:`GridKernel` holds the arrays a model's kernel reads; :func:`available`
says whether numba is importable (and not disabled by ``EIGENSERVO_KERNELS=0``):
without it the model keeps the numpy path of :mod:`eigenspace.fastlocate`.
Compilation is cached on disk (``cache=True``) and done by :meth:`GridKernel.warm_up`.
The compiled code: :mod:`eigenspace.kernel_locate` and :mod:`eigenspace.kernel_refine`,
over the layout of :mod:`eigenspace.kernel_layout`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .kernel_layout import (
    _DIST,
    _HEADER,
    _INDEX,
    _NOJTJ,
    _NSCALAR,
    _NSEG,
    _RESID,
    _STATUS,
    _TABLE,
    BANDHI,
    BANDLO,
    BLOCK_ROWS,
    BLOCKS,
    CELLS,
    COARSE,
    COARSEHSQ,
    DENSE,
    DENSEHSQ,
    DENSEQ,
    DENSESQ,
    DENSITY,
    DIMS,
    GRIDSHAPE,
    HI,
    KNOTS,
    LO,
    MAX_TREE_DEPTH,
    MEANPROJ,
    NBASIS,
    PARAMS,
    PERM,
    RANGES,
    ROWS,
    SCALES,
    SEARCH_EXHAUSTIVE,
    SEARCH_GRID,
    SEARCH_TREE,
    STP,
    TABLE,
    TREEF,
    TREEI,
    WEIGHTS,
    available,
)
from .kernel_locate import _locate
from .location import Location
from .uncertainty import gauss_newton_covariance

__all__ = ["GridKernel", "available", "blocked_rows", "kernel_of", "quantized_rows"]


def kernel_of(model: Any) -> GridKernel | None:
    """The compiled locate of ``model`` (:class:`GridKernel`), or None: numba missing or
    disabled (:func:`available`), or not a grid model with a quadratic manifold."""
    return GridKernel(model) if available() and GridKernel.suits(model) else None


# ---------------------------------------------------------------- the Python face
# the arguments _locate does not use on each path (one compiled signature for both)
_NO_IMAGE = np.zeros((1, 1), np.uint8)
_U8 = np.dtype(np.uint8)
_NO_F = np.zeros(1)
_new = object.__new__
_set = object.__setattr__


def _ro(a: np.ndarray) -> np.ndarray:
    """C-contiguous and read-only."""
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def flatten_tree(tree: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A ``scipy.spatial.cKDTree``'s nodes as arrays for :func:`_nearest_tree`.

    Returns ``(tree_i, tree_f, perm)``, or None for a tree deeper than ``MAX_TREE_DEPTH``:
    ``tree_i`` (5, n_nodes) int64 rows split axis (-1 for a leaf), lesser child, greater
    child, start, end (into ``perm``); ``tree_f`` (n_nodes,) the split values; ``perm``
    the tree's point order.
    """
    nodes: list[Any] = []
    ids: dict[int, int] = {}
    stack = [tree.tree]
    while stack:  # depth first; a node's id is given before its children's
        node = stack.pop()
        ids[id(node)] = len(nodes)
        nodes.append(node)
        if node.split_dim >= 0:
            stack.append(node.greater)
            stack.append(node.lesser)
    n = len(nodes)
    depth = np.zeros(n, dtype=np.int64)
    tree_i = np.full((5, n), -1, dtype=np.int64)
    tree_f = np.zeros(n)
    for j, node in enumerate(nodes):
        d = int(node.split_dim)
        tree_i[0, j] = d
        tree_i[3, j] = int(node.start_idx)
        tree_i[4, j] = int(node.end_idx)
        if d >= 0:
            tree_f[j] = float(node.split)
            tree_i[1, j] = ids[id(node.lesser)]
            tree_i[2, j] = ids[id(node.greater)]
            depth[tree_i[1, j]] = depth[tree_i[2, j]] = depth[j] + 1  # parents come first
    if int(depth.max()) >= MAX_TREE_DEPTH:
        return None
    return tree_i, tree_f, np.asarray(tree.indices, dtype=np.int64)


def _arena(segments: list[np.ndarray]) -> np.ndarray:
    """The segments (in the order of the segment ids) copied into one read-only uint8
    buffer with the header of :func:`_f64` & co., on transparent huge pages where the
    system allows it (``madvise``)."""
    offsets = []
    size = _HEADER
    for a in segments:
        offsets.append(size)
        size += 64 * (-(-max(a.nbytes, 1) // 64))
    huge = 2 << 20
    buf: Any
    try:
        import mmap

        # private and anonymous: a shared mapping (the default) is not eligible for THP
        buf = mmap.mmap(-1, size + huge, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        if hasattr(mmap, "MADV_HUGEPAGE"):
            buf.madvise(mmap.MADV_HUGEPAGE)
        raw = np.frombuffer(buf, dtype=np.uint8)
        start = (-raw.ctypes.data) % huge  # 2 MB aligned: whole huge pages
        arena = raw[start : start + size]
    except (ImportError, OSError, ValueError):  # pragma: no cover - no anonymous mmap
        arena = np.zeros(size, dtype=np.uint8)
    header = arena[:_HEADER].view(np.int64)
    for s, (a, o) in enumerate(zip(segments, offsets, strict=True)):
        header[2 * s] = o
        header[2 * s + 1] = a.size
        arena[o : o + a.nbytes] = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
    arena.setflags(write=False)
    return arena


class GridKernel:
    """One grid model's compiled locate: its arrays in one arena (read-only, thread-safe).

    Parameters
    ----------
    model : eigenspace.EigenspaceModel
        A grid model with a quadratic manifold (:meth:`suits`).
    """

    def __init__(self, model: Any) -> None:
        from .normalize import gaussian_weights

        hot = model._hot
        grid = hot.grid
        man = model.manifold
        self.m = m = int(model.m)
        self.dims = k = int(model.dims)
        self.image_shape = h, w = model.image_shape
        pf = model.prefilter
        #: the prefilter the kernel applies: 0 none, 1 Gaussian, -1 another (numpy path)
        self.kind = 0 if pf is None else (1 if pf.kind == "gaussian" else -1)
        weights = np.ones(1) if pf is None else gaussian_weights(pf.sigma_px)
        rows, scales, mean_proj = quantized_rows(model.eigenvectors_flat, model.mean, (h, w))
        nmax = max(len(r) for r in grid._ranges)
        ranges = np.zeros((m, nmax, 2), dtype=np.int64)
        for a, rr_ in enumerate(grid._ranges):
            ranges[a, : len(rr_)] = np.array(rr_, dtype=np.int64)
        fr = hot.refiner
        table = None if fr is None else fr.step_table(hot.density)
        #: the step table (P, m, K) float32 or None (the covariance of a table step)
        self.table = table
        lmax = max(len(t) for t in man.knots)
        knots = np.full((m, lmax), np.inf)
        for a, t in enumerate(man.knots):
            knots[a, : len(t)] = t
        nbasis = [len(t) - 3 for t in man.knots]
        cells = [n - 2 for n in nbasis]
        blocks = (_blocks(man.coefficients, cells) if fr is None
                  else fr._jet._blocks.reshape(-1, 3**m, k))  # fmt: skip
        band = model._edge_band
        rr = model.residual_range
        et, ft = model.edge_threshold, model.face_threshold
        proj = model._projector
        params = np.array([
            model.threshold,
            math.inf if et is None else et,
            math.inf if ft is None else ft,
            0.0 if rr is None else rr[0],
            0.0 if rr is None else rr[1],
            model.box_tolerance,
            proj._mean_sq,
            proj._residual_scale,
            0.0 if rr is None else 1.0,
        ])  # fmt: skip
        tree = flatten_tree(model._index.tree)
        #: whether the KD-tree search is compiled (a tree no deeper than MAX_TREE_DEPTH)
        self.has_tree = tree is not None
        #: the search mode of each ``search`` option the kernel has (``"auto"``: the model's)
        self.modes: dict[str, int] = {"grid": SEARCH_GRID, "exhaustive": SEARCH_EXHAUSTIVE}
        if self.has_tree:
            self.modes["index"] = SEARCH_TREE
        auto = self.modes.get(hot.auto())
        if auto is not None:
            self.modes["auto"] = auto
        self._floor = model._floor_variance
        self._scale = model.covariance_scale
        self._covariance_at = model.covariance_at
        self._km = k + m  # where res's scalars start
        self._qn = k + m + _NSCALAR + m * m  # where res's q_nearest starts
        self._cov = self._covariance_of  # bound once: one object less per locate
        #: the compiled image locate (:meth:`_entry` once :meth:`warm_up` ran)
        self._call: Any = _locate
        ti, tf, perm = tree or (np.full((5, 1), -1, np.int64), np.zeros(1), np.zeros(1, np.int64))
        f8, i8 = np.float64, np.int64
        segments = {
            ROWS: blocked_rows(rows), WEIGHTS: weights.astype(np.float32), SCALES: scales,
            MEANPROJ: mean_proj, COARSE: grid._coarse, COARSEHSQ: grid._coarse_hsq,
            DENSE: model.manifold_points.astype(f8), DENSEHSQ: grid._dense_hsq,
            DENSESQ: model._index.sqnorms, DENSEQ: model.manifold_q.astype(f8),
            TABLE: np.zeros(0, np.float32) if table is None else table,
            KNOTS: knots, BLOCKS: blocks.astype(f8), LO: man.lower.astype(f8),
            HI: man.upper.astype(f8), STP: np.asarray(model.learning_step, dtype=f8),
            BANDLO: np.array(band._lo, dtype=f8), BANDHI: np.array(band._hi, dtype=f8),
            PARAMS: params, TREEF: tf, RANGES: ranges,
            GRIDSHAPE: np.array(grid._grid_shape, dtype=i8),
            DENSITY: np.array(grid.density, dtype=i8), NBASIS: np.array(nbasis, dtype=i8),
            CELLS: np.array(cells, dtype=i8), TREEI: ti, PERM: perm,
            DIMS: np.array([m, k, h, w, nmax, lmax, ti.shape[1], blocks.shape[0],
                            self.kind, 3**m], dtype=i8),
        }  # fmt: skip
        dtypes = {ROWS: np.int16, WEIGHTS: np.float32, TABLE: np.float32}
        ints = {RANGES, GRIDSHAPE, DENSITY, NBASIS, CELLS, TREEI, PERM, DIMS}
        self.arena = _arena([
            np.asarray(segments[s], dtype=dtypes.get(s, np.int64 if s in ints else np.float64))
            for s in range(_NSEG)
        ])  # fmt: skip

    @staticmethod
    def suits(model: Any) -> bool:
        """Whether ``model`` can use the kernel: a grid model with a quadratic manifold."""
        return model._hot is not None and model.order == 2

    def accepts(self, image: Any) -> bool:
        """Whether :meth:`locate` takes ``image``: a C-contiguous, writable (one compiled
        signature) uint8 (H, W) array of the model's window, and a prefilter the kernel has
        (none or Gaussian)."""
        if not (self.kind >= 0 and type(image) is np.ndarray and image.dtype is _U8
                and image.shape == self.image_shape):  # fmt: skip
            return False
        flags = image.flags
        return flags.c_contiguous and flags.writeable

    def locate(self, image: np.ndarray, search: int | None) -> Location | None:
        """The Location of a uint8 (H, W) image (:meth:`accepts`; int16 eigenvectors, float32
        prefilter); None when ``search`` is None (a search the kernel has not) or the image's
        energy is out of bounds (the general path raises the error)."""
        if search is None:
            return None
        return self._location(_locate(image, _NO_F, 0.0, self.arena, search, True, True))

    def locate_image(self, model: Any, image: Any, search: str, precision: str) -> Location | None:
        """``model.locate(image)`` (the model of this kernel) by :meth:`locate`, or None where
        the kernel has not that case (:meth:`accepts`, :attr:`modes`, ``precision`` other than
        ``"float32"``).

        The model's locate calls this alone (:meth:`eigenspace.fastlocate.HotPath.kernel`
        puts it in place of the hot path's method): one Python frame between
        ``model.locate`` and the compiled code, the checks of :meth:`accepts` inline, and
        the compiled code entered without numba's dispatch (:meth:`_entry`).  Right after a
        render every call, attribute and temporary object costs cache and TLB misses (pcb,
        caches evicted: numba's dispatch of the call 6-9 us, the Location 10 us).
        """
        mode = self.modes.get(search)
        if (mode is None or type(image) is not np.ndarray or image.dtype is not _U8
                or image.shape != self.image_shape or precision != "float32"):  # fmt: skip
            return None
        flags = image.flags
        if not (flags.c_contiguous and flags.writeable):
            return None
        return self._location(self._call(image, _NO_F, 0.0, self.arena, mode, True, True))

    def locate_point(self, f: np.ndarray, residual: float | None, search: int) -> Location:
        """The Location of f (K,) float64: search, refinement and in-range tests
        (``residual``: the image's feature residual; None: no residual test)."""
        if not (f.flags.writeable and f.flags.c_contiguous):
            f = f.copy()  # one compiled signature: writable f
        r = math.nan if residual is None else float(residual)
        res = _locate(_NO_IMAGE, f, r, self.arena, search, False, residual is not None)
        loc = self._location(res)
        assert loc is not None  # a point has no energy test
        loc.__dict__.update(point=f, feature_residual=residual)
        return loc

    def _location(self, res: np.ndarray) -> Location | None:
        """The Location of the kernel's ``res`` (None: the image's energy is out of bounds):
        few calls, every one of them costs memory accesses right after a render; the
        covariance is computed from ``res`` on first access (:meth:`_covariance_of`).  Every
        array of the record is a slice of ``res`` (q_nearest too: an index into the model's
        dense samples costs another path through numpy), and only the scalars become
        Python floats."""
        k, km = self.dims, self._km
        v = res[km : km + _NSCALAR].tolist()
        if v[_STATUS]:
            return None
        d, _, d0, iterations, _, in_range = v[:_TABLE]
        loc = _new(Location)  # Location.of's record without its frame
        _set(loc, "__dict__", {
            "q": res[k:km], "distance": d, "in_range": in_range != 0.0, "point": res[:k],
            "q_nearest": res[self._qn :], "distance_nearest": d0,
            "iterations": int(iterations), "_covariance": functools.partial(self._cov, res),
            "feature_residual": v[_RESID],
        })  # fmt: skip
        return loc

    def _covariance_of(self, res: np.ndarray) -> np.ndarray:
        """The covariance of the Location of ``res``: from the step table's row (a table
        step), at q (the guard's dense sample) or from the refinement's J^T J."""
        k, km = self.dims, self._km
        d = float(res[km + _DIST])
        if res[km + _TABLE]:  # (J^T J)^-1 J^T of the step table's row: J^T J from it
            return _table_covariance(self.table, int(res[km + _INDEX]), d, k, self._floor,
                                     self._scale)  # fmt: skip
        if res[km + _NOJTJ]:
            return self._covariance_at(res[k:km], d)
        return _jtj_covariance(res, km + _NSCALAR, self.m, d, self._floor, self._scale)

    def _entry(self) -> Any:
        """The compiled image locate without numba's dispatch: the entry point of
        ``_locate``'s signature for a writable C-contiguous uint8 (H, W) image (what
        :meth:`locate_image` checks), or the dispatcher where numba has none to give.

        The dispatcher types every argument on every call (~7 us of a locate right after
        a render); the entry point takes the arguments as that signature says, so only
        :meth:`locate_image`'s checked calls go through it.
        """
        import numba

        image = np.zeros(self.image_shape, np.uint8)
        image[0, 0] = 1
        _locate(image, _NO_F, 0.0, self.arena, SEARCH_GRID, True, True)  # compiled or loaded
        args = (image, _NO_F, 0.0, self.arena, SEARCH_GRID, True, True)
        sig = tuple(numba.typeof(a) for a in args)
        cres = getattr(_locate, "overloads", {}).get(sig)
        entry = getattr(cres, "entry_point", None)
        if entry is None or not np.array_equal(entry(*args), _locate(*args)):
            return _locate  # pragma: no cover - another numba
        return entry

    def warm_up(self) -> None:
        """Compile (or load from numba's disk cache) both entry points, once per process."""
        image = np.zeros(self.image_shape, np.uint8)
        image[0, 0] = 1
        if self.kind >= 0:
            self.locate(image, SEARCH_GRID)
            self.__dict__["_call"] = self._entry()
        self.locate_point(np.zeros(self.dims), None, SEARCH_GRID)


def _table_covariance(
    table: Any, i: int, d: float, dims: int, floor: float, scale: np.ndarray | None
) -> np.ndarray:
    """The covariance of a table step from dense sample i: J^T J = (pinv pinv^T)^-1 of the
    row's (J^T J)^-1 J^T (as :func:`eigenspace.fastlocate.covariance_from_pinv`)."""
    p64 = table[i].astype(np.float64)
    return gauss_newton_covariance(np.linalg.inv(p64 @ p64.T), d, dims, floor, scale)


def _jtj_covariance(res: np.ndarray, o: int, m: int, d: float, floor: float,
                    scale: np.ndarray | None) -> np.ndarray:  # fmt: skip
    """:func:`eigenspace.uncertainty.gauss_newton_covariance` of the J^T J at res[o:]."""
    k = o - m - _NSCALAR
    return gauss_newton_covariance(res[o : o + m * m].reshape(m, m), d, k, floor, scale)


def quantized_rows(
    eigenvectors: np.ndarray, mean: np.ndarray, image_shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The eigenvectors and the mean as int16 rows with one scale each, for the compiled projection.

    Row k is round(e_k / s_k) with s_k = max |e_k| / 32767: an error of at most 1.5e-5 of
    the row's largest entry per pixel.  On the pcb and hole-slot bench models f stays within
    3e-6 of float64 relative to its largest entry (the float32 locate: 1e-6 and 1.7e-6) and
    q within 3e-6 and 2e-5 learning steps (float32: 6e-7 and 2.5e-5), at half the bytes of
    float32 (the projection reads them from memory after every render).

    Returns
    -------
    rows : ndarray of shape (H, K + 1, W), int16
        Image row first (:func:`blocked_rows` puts them in the order the projection reads).
    scales : ndarray of shape (K + 1,), float64
    mean_proj : ndarray of shape (K,), float64
        E c in the quantised eigenvectors (f = E_q i_hat - E_q c, as eq. 14).
    """
    stacked = np.vstack([eigenvectors, mean[np.newaxis]]).astype(np.float64)
    peak = np.max(np.abs(stacked), axis=1)
    scales = np.where(peak > 0, peak / 32767.0, 1.0)
    q = np.rint(stacked / scales[:, np.newaxis])
    k1 = stacked.shape[0]
    rows = q.astype(np.int16).reshape(k1, *image_shape).transpose(1, 0, 2)
    mean_proj = (q[:-1] * scales[:-1, np.newaxis]) @ mean.astype(np.float64)
    return rows, scales, mean_proj


def blocked_rows(rows: np.ndarray, block: int = BLOCK_ROWS) -> np.ndarray:
    """:func:`quantized_rows`' (H, K + 1, W) rows in the order the projection reads them
    (:func:`eigenspace.kernel_locate._project`), flat: per block of ``block`` image rows
    (the last one may be shorter) the (K + 1, rows, W) products' operands, one after the
    other."""
    h = rows.shape[0]
    parts = [rows[i : i + block].transpose(1, 0, 2).reshape(-1) for i in range(0, h, block)]
    return np.concatenate(parts)


def _blocks(coefficients: np.ndarray, cells: Sequence[int]) -> np.ndarray:
    """The (3^m, K) coefficient block of every cell, (n_cells, 3^m, K), C order over cells."""
    m = len(cells)
    k = coefficients.shape[-1]
    out = np.empty([*cells, 3**m, k])
    for cell in np.ndindex(*cells):
        out[cell] = coefficients[tuple(slice(c, c + 3) for c in cell)].reshape(3**m, k)
    return out.reshape(-1, 3**m, k)
