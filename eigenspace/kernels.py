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
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .fastlocate import covariance_from_pinv
from .location import Location
from .uncertainty import gauss_newton_covariance

_numba: Any
try:  # numba is a dependency; the numpy path stays for environments without it
    import numba as _numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    _numba = None

__all__ = ["GridKernel", "available", "quantized_rows"]


def available() -> bool:
    """Whether the compiled locate is used: numba importable and ``EIGENSERVO_KERNELS`` not "0"."""
    return _numba is not None and os.environ.get("EIGENSERVO_KERNELS", "1") != "0"


def _jit(fastmath: Any = False) -> Any:
    if _numba is None:
        return lambda fn: fn
    return _numba.njit(cache=True, nogil=True, fastmath=fastmath, error_model="numpy")


# reassociation (SIMD sums) and contraction only; NaN and inf keep their meaning
_SUMS = {"reassoc", "contract", "nsz"}

# out[] layout of the kernels' result vector (after the m entries of q)
(_DIST, _INDEX, _D0, _ITER, _OUTSIDE, _INRANGE, _TABLE, _NOJTJ, _MEANP, _RESID, _STATUS,
 _FAST) = range(12)  # fmt: skip
_NSCALAR = 12
#: search modes of the kernel
SEARCH_GRID, SEARCH_TREE, SEARCH_EXHAUSTIVE = 0, 1, 2
#: params[] layout
_P_THR, _P_EDGE, _P_FACE, _P_RLO, _P_RHI, _P_BOXTOL, _P_MEANSQ, _P_RSCALE, _P_HASRR = range(9)

REFINE_TOL = 1e-4
MAX_ITER = 20
ONE_STEP = 0.05


# ---------------------------------------------------------------- the arena
# Every array a locate reads lives in one arena (a uint8 buffer on transparent huge
# pages, :func:`_arena`): one argument to unbox, and a TLB miss per 2 MB instead of per
# 4 kB page.  The compiled code indexes it flat through one view per dtype (no array
# views or allocations on the way: right after a render every cache line of code and
# data costs a memory access, and numba's views and allocations are many lines each).
(ROWS, WEIGHTS, SCALES, MEANPROJ, COARSE, COARSEHSQ, DENSE, DENSEHSQ, DENSESQ, DENSEQ, TABLE,
 KNOTS, BLOCKS, LO, HI, STP, BANDLO, BANDHI, PARAMS, TREEF, RANGES, GRIDSHAPE, DENSITY, NBASIS,
 CELLS, TREEI, PERM, DIMS) = range(28)  # fmt: skip
_NSEG = 28
_HEADER = 64 * (-(-(_NSEG * 16) // 64))  # (byte offset, count) per segment, 64-byte aligned
# DIMS[] layout
_D_M, _D_K, _D_H, _D_W, _D_NMAX, _D_LMAX, _D_NODES, _D_CELLS, _D_KIND, _D_M3 = range(10)
# offsets into the float scratch S, kept in the int scratch T[0 .. _NOFF)
(_SF, _SG, _SR0, _SJ, _SJ2, _SA, _SA2, _SD, _SL, _SGR, _SGR2, _SQ, _SQN, _SDEL, _SB, _SY, _SW,
 _SV, _SDR, _SRD, _SOFF, _STOT, _TSTART, _TSIZE, _TSTRIDE, _TNODE, _TTOT) = range(27)  # fmt: skip
_NOFF = 27


@_jit()
def _o(I64, s, size):  # pragma: no cover
    """Element offset of segment s in the arena's view of items of ``size`` bytes."""
    return I64[2 * s] // size


@_jit()
def _scratch(I64):  # pragma: no cover
    """The float scratch S and the int scratch T (offsets first) of one locate."""
    od = _o(I64, DIMS, 8)
    m, k, m3 = I64[od + _D_M], I64[od + _D_K], I64[od + _D_M3]
    depth = MAX_TREE_DEPTH + 1
    sizes = (k, k + 1, k, (m + 1) * k, (m + 1) * k, m * m, m * m, m * m, m * m, m, m, m, m, m, m,
             m, (m + 1) * m3, 3 * m, 3 * m, depth, depth * k)  # fmt: skip
    T = np.empty(_NOFF + 3 * m + depth, np.int64)
    o = 0
    for j in range(len(sizes)):
        T[j] = o
        o += sizes[j]
    T[_STOT] = o
    T[_TSTART] = _NOFF
    T[_TSIZE] = _NOFF + m
    T[_TSTRIDE] = _NOFF + 2 * m
    T[_TNODE] = _NOFF + 3 * m
    T[_TTOT] = _NOFF + 3 * m + depth
    return np.empty(o), T


# ---------------------------------------------------------------- eq. (3), (14)
@_jit(fastmath=_SUMS)
def _project(image, A32, A16, A64, I64, S, T):  # pragma: no cover - compiled
    """eq. (3) and (14)'s products of a uint8 (H, W) image into S[_SG:] (K + 1); returns
    its energy.

    The prefilter (kind 1: the separable Gaussian of the weights with "nearest" edges, as
    ``Prefilter.apply``; 0: none) in float32, the horizontal pass over the whole image,
    then per output row the vertical pass, its energy and its products with the int16
    rows of the eigenvectors and the mean (:func:`quantized_rows`, image row first), so
    that the 0.5 MB of rows stream from memory while the filter computes.  Sums in
    float32 per image row, then float64.  (2-D views with the pixel index innermost:
    the loops vectorise.)
    """
    od = _o(I64, DIMS, 8)
    k1, h, w, kind = I64[od + _D_K] + 1, I64[od + _D_H], I64[od + _D_W], I64[od + _D_KIND]
    ow, orow, osc = _o(I64, WEIGHTS, 4), _o(I64, ROWS, 2), _o(I64, SCALES, 8)
    nw = I64[2 * WEIGHTS + 1]
    weights = A32[ow : ow + nw]
    rows = A16[orow : orow + h * k1 * w].reshape((h * k1, w))
    r = (nw - 1) // 2 if kind == 1 else 0
    y = np.empty((h, w), np.float32)
    x = np.empty(w + 2 * r, np.float32)
    z = np.empty(w, np.float32)
    for i in range(h):
        if kind != 1:
            for j in range(w):
                y[i, j] = image[i, j]
            continue
        for j in range(w):
            x[r + j] = image[i, j]
        for j in range(r):
            x[j] = x[r]
            x[r + w + j] = x[r + w - 1]
        for j in range(w):
            z[j] = 0.0
        for t in range(nw):
            wt = weights[t]
            for j in range(w):
                z[j] += wt * x[j + t]
        for j in range(w):
            y[i, j] = z[j]
    og = T[_SG]
    for c in range(k1):
        S[og + c] = 0.0
    energy = 0.0
    for i in range(h):
        if kind == 1:
            for j in range(w):
                z[j] = 0.0
            for t in range(nw):
                wt = weights[t]
                b = min(max(i + t - r, 0), h - 1)
                for j in range(w):
                    z[j] += wt * y[b, j]
        else:
            for j in range(w):
                z[j] = y[i, j]
        s = np.float32(0.0)
        for j in range(w):
            s += z[j] * z[j]
        energy += np.float64(s)
        for c in range(k1):
            s = np.float32(0.0)
            rc = i * k1 + c
            for j in range(w):
                s += np.float32(rows[rc, j]) * z[j]
            S[og + c] += np.float64(s)
    for c in range(k1):
        S[og + c] *= A64[osc + c]
    return energy


# ---------------------------------------------------------------- nearest dense sample
@_jit()
def _nearest_grid(A64, I64, S, T):  # pragma: no cover
    """:meth:`eigenspace.fastlocate.GridSearch._nearest_flat` of f = S[_SF:]: the nearest
    learning projection, then the nearest dense sample in its window."""
    od = _o(I64, DIMS, 8)
    m, k, nmax = I64[od + _D_M], I64[od + _D_K], I64[od + _D_NMAX]
    of = T[_SF]
    f = S[of : of + k]
    nc = I64[2 * COARSEHSQ + 1]
    oc, och = _o(I64, COARSE, 8), _o(I64, COARSEHSQ, 8)
    coarse = A64[oc : oc + nc * k].reshape((nc, k))
    best = np.inf
    j = 0
    for row in range(nc):
        s = 0.0
        for c in range(k):
            s += coarse[row, c] * f[c]
        v = A64[och + row] - s
        if v < best:
            best = v
            j = row
    ogs, orng, oden = _o(I64, GRIDSHAPE, 8), _o(I64, RANGES, 8), _o(I64, DENSITY, 8)
    t0, t1, t2 = T[_TSTART], T[_TSIZE], T[_TSTRIDE]
    rem = j
    st = 1
    total = 1
    for a in range(m - 1, -1, -1):
        ja = rem % I64[ogs + a]
        rem //= I64[ogs + a]
        lo_ = I64[orng + (a * nmax + ja) * 2]
        T[t0 + a] = lo_
        T[t1 + a] = I64[orng + (a * nmax + ja) * 2 + 1] - lo_
        T[t2 + a] = st
        st *= I64[oden + a]
        total *= T[t1 + a]
    odn, odh = _o(I64, DENSE, 8), _o(I64, DENSEHSQ, 8)
    np_ = I64[2 * DENSEHSQ + 1]
    dense = A64[odn : odn + np_ * k].reshape((np_, k))
    best = np.inf
    win = 0
    for wi in range(total):
        flat = 0
        rem = wi
        for a in range(m - 1, -1, -1):
            flat += (T[t0 + a] + rem % T[t1 + a]) * T[t2 + a]
            rem //= T[t1 + a]
        s = 0.0
        for c in range(k):
            s += dense[flat, c] * f[c]
        v = A64[odh + flat] - s
        if v < best:
            best = v
            win = flat
    return win


@_jit()
def _nearest_exhaustive(A64, I64, S, T):  # pragma: no cover
    """:func:`eigenspace.search.nearest_exhaustive` (argmin of |p|^2 - 2 p.f) of f = S[_SF:]."""
    k = I64[_o(I64, DIMS, 8) + _D_K]
    odn, osq, of = _o(I64, DENSE, 8), _o(I64, DENSESQ, 8), T[_SF]
    best = np.inf
    out = 0
    for i in range(I64[2 * DENSESQ + 1]):
        s = 0.0
        for c in range(k):
            s += A64[odn + i * k + c] * S[of + c]
        v = A64[osq + i] - 2.0 * s
        if v < best:
            best = v
            out = i
    return out


@_jit()
def _nearest_tree(A64, I64, S, T):  # pragma: no cover
    """Exact nearest dense sample to f = S[_SF:] in the KD-tree (:func:`flatten_tree`).

    Depth first, the nearer child first, the farther one pruned by its rectangle's
    distance (the incremental bound of Arya and Mount: the side distance on the split
    axis replaced by the distance to the split plane).  Ties go to the lower index.
    """
    od = _o(I64, DIMS, 8)
    k, nodes = I64[od + _D_K], I64[od + _D_NODES]
    oti, otf, operm, odn = _o(I64, TREEI, 8), _o(I64, TREEF, 8), _o(I64, PERM, 8), _o(I64, DENSE, 8)
    of, ord_, ooff, tn = T[_SF], T[_SRD], T[_SOFF], T[_TNODE]
    off = S[T[_SR0] : T[_SR0] + k]  # the current node's offsets (one view per locate)
    for c in range(k):
        off[c] = 0.0
    best = np.inf
    best_i = -1
    T[tn] = 0
    S[ord_] = 0.0
    for c in range(k):
        S[ooff + c] = 0.0
    top = 1
    while top > 0:
        top -= 1
        node = T[tn + top]
        rd = S[ord_ + top]
        if rd > best:
            continue
        for c in range(k):
            off[c] = S[ooff + top * k + c]
        while I64[oti + node] >= 0:
            d = I64[oti + node]
            diff = S[of + d] - A64[otf + node]
            lesser, greater = I64[oti + nodes + node], I64[oti + 2 * nodes + node]
            near, far = (lesser, greater) if diff < 0.0 else (greater, lesser)
            rd_far = rd - off[d] * off[d] + diff * diff
            if rd_far <= best:
                T[tn + top] = far
                S[ord_ + top] = rd_far
                for c in range(k):
                    S[ooff + top * k + c] = off[c]
                S[ooff + top * k + d] = diff
                top += 1
            node = near
        for p in range(I64[oti + 3 * nodes + node], I64[oti + 4 * nodes + node]):
            i = I64[operm + p]
            s = 0.0
            for c in range(k):
                t = A64[odn + i * k + c] - S[of + c]
                s += t * t
            if s < best or (s == best and i < best_i):
                best = s
                best_i = i
    return best_i


# ---------------------------------------------------------------- the quadratic spline
@_jit()
def _basis(A64, o, n, x):  # pragma: no cover
    """:func:`eigenspace.fastrefine.quadratic_basis` on the knots A64[o : o + n + 3]."""
    lo, hi = 0, n + 3  # bisect_right over the n + 3 knots
    while lo < hi:
        mid = (lo + hi) // 2
        if x < A64[o + mid]:
            hi = mid
        else:
            lo = mid + 1
    i = min(max(lo - 1, 2), n - 1)
    t0, t1, t2, t3 = A64[o + i - 1], A64[o + i], A64[o + i + 1], A64[o + i + 2]
    h = t2 - t1
    u = (t2 - x) / h / (t2 - t0)
    v = (x - t1) / h / (t3 - t1)
    return (i - 2, (t2 - x) * u, (x - t0) * u + (t3 - x) * v, (x - t1) * v,
            -2.0 * u, 2.0 * (u - v), 2.0 * v)  # fmt: skip


@_jit()
def _jet(A64, I64, S, T, oq, oj, with_derivs):  # pragma: no cover
    """S[oj:] = [f(q); df/dq_a] ((m + 1) K), or f(q) alone (K), of q = S[oq : oq + m] in
    the box: QuadraticJet's basis products (C order over the cell's 3^m block, each the
    product accumulated axis by axis) times the cell's coefficient block."""
    od = _o(I64, DIMS, 8)
    m, k, lmax, m3 = I64[od + _D_M], I64[od + _D_K], I64[od + _D_LMAX], I64[od + _D_M3]
    okn, onb, ocl, oblk = (
        _o(I64, KNOTS, 8),
        _o(I64, NBASIS, 8),
        _o(I64, CELLS, 8),
        _o(I64, BLOCKS, 8),
    )
    ov, odr, ow = T[_SV], T[_SDR], T[_SW]
    cell = 0
    for a in range(m):
        c, n0, n1, n2, d0, d1, d2 = _basis(A64, okn + a * lmax, I64[onb + a], S[oq + a])
        S[ov + 3 * a], S[ov + 3 * a + 1], S[ov + 3 * a + 2] = n0, n1, n2
        S[odr + 3 * a], S[odr + 3 * a + 1], S[odr + 3 * a + 2] = d0, d1, d2
        cell = cell * I64[ocl + a] + c
    rows = m + 1 if with_derivs else 1
    for r in range(rows):
        for idx in range(m3):
            digit = idx // 3 ** (m - 1)
            x = S[(odr if r == 1 else ov) + digit]
            for a in range(1, m):
                digit = (idx // 3 ** (m - 1 - a)) % 3
                x = x * S[(odr if r == 1 + a else ov) + 3 * a + digit]
            S[ow + r * m3 + idx] = x
    base = oblk + cell * m3 * k
    for r in range(rows):
        for c in range(k):
            S[oj + r * k + c] = 0.0
        for idx in range(m3):
            wv = S[ow + r * m3 + idx]
            for c in range(k):
                S[oj + r * k + c] += wv * A64[base + idx * k + c]


# ---------------------------------------------------------------- eq. (15): refinement
@_jit()
def _solve_spd(S, T, oa, ob, ox, n):  # pragma: no cover
    """:func:`eigenspace.search._solve_spd` of the (n, n) S[oa:] and S[ob:] into S[ox:]:
    whether the matrix is positive definite."""
    if n == 1:
        if S[oa] > 0.0:
            S[ox] = S[ob] / S[oa]
            return True
        return False
    if n == 2:
        a00, a01, a11 = S[oa], S[oa + 1], S[oa + 3]
        det = a00 * a11 - a01 * a01
        if a00 <= 0.0 or det <= 1e-14 * a00 * a11:
            return False
        b0, b1 = S[ob], S[ob + 1]
        S[ox] = (b0 * a11 - b1 * a01) / det
        S[ox + 1] = (b1 * a00 - b0 * a01) / det
        return True
    if n == 3:
        a00, a10, a11 = S[oa], S[oa + 3], S[oa + 4]
        a20, a21, a22 = S[oa + 6], S[oa + 7], S[oa + 8]
        if a00 <= 0.0:
            return False
        l00 = a00**0.5
        l10 = a10 / l00
        l20 = a20 / l00
        s11 = a11 - l10 * l10
        if s11 <= 0.0:
            return False
        l11 = s11**0.5
        l21 = (a21 - l20 * l10) / l11
        s22 = a22 - l20 * l20 - l21 * l21
        if s22 <= 0.0:
            return False
        l22 = s22**0.5
        y0 = S[ob] / l00
        y1 = (S[ob + 1] - l10 * y0) / l11
        y2 = (S[ob + 2] - l20 * y0 - l21 * y1) / l22
        x2 = y2 / l22
        x1 = (y1 - l21 * x2) / l11
        S[ox] = (y0 - l10 * x1 - l20 * x2) / l00
        S[ox + 1] = x1
        S[ox + 2] = x2
        return True
    ol, oy = T[_SL], T[_SY]
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for p in range(j):
                s += S[ol + i * n + p] * S[ol + j * n + p]
            s = S[oa + i * n + j] - s
            if i == j:
                if s <= 0.0:
                    return False
                S[ol + i * n + i] = s**0.5
            else:
                S[ol + i * n + j] = s / S[ol + j * n + j]
    for i in range(n):
        s = 0.0
        for p in range(i):
            s += S[ol + i * n + p] * S[oy + p]
        S[oy + i] = (S[ob + i] - s) / S[ol + i * n + i]
    for i in range(n - 1, -1, -1):
        s = 0.0
        for p in range(i + 1, n):
            s += S[ol + p * n + i] * S[ox + p]
        S[ox + i] = (S[oy + i] - s) / S[ol + i * n + i]
    return True


@_jit()
def _normal_equations(A64, I64, S, T, oq, oj, oa, og, ff):  # pragma: no cover
    """refine's normal_equations at q = S[oq:]: the jet into S[oj:], J^T J into S[oa:],
    g = J^T (f(q) - f) into S[og:]; returns the cost, from one Gram matrix."""
    od = _o(I64, DIMS, 8)
    m, k = I64[od + _D_M], I64[od + _D_K]
    of = T[_SF]
    _jet(A64, I64, S, T, oq, oj, True)
    g00 = 0.0
    h0 = 0.0
    for c in range(k):
        g00 += S[oj + c] * S[oj + c]
        h0 += S[oj + c] * S[of + c]
    for a in range(m):
        ga = 0.0
        ha = 0.0
        for c in range(k):
            ga += S[oj + c] * S[oj + (1 + a) * k + c]
            ha += S[oj + (1 + a) * k + c] * S[of + c]
        S[og + a] = ga - ha
        for b in range(m):
            acc = 0.0
            for c in range(k):
                acc += S[oj + (1 + a) * k + c] * S[oj + (1 + b) * k + c]
            S[oa + a * m + b] = acc
    return max(g00 - 2.0 * h0 + ff, 0.0)


@_jit()
def _value_cost(A64, I64, S, T, oq):  # pragma: no cover
    """||f(q) - f||^2 at q = S[oq:] (f(q) into the second jet's first row)."""
    k = I64[_o(I64, DIMS, 8) + _D_K]
    oj2, of = T[_SJ2], T[_SF]
    _jet(A64, I64, S, T, oq, oj2, False)
    cost = 0.0
    for c in range(k):
        t = S[oj2 + c] - S[of + c]
        cost += t * t
    return cost


@_jit()
def _refine(A64, I64, S, T, max_iter, res, ro):  # pragma: no cover
    """:func:`eigenspace.search.refine` (tol 1e-4, one_step 0.05) of f = S[_SF:] from
    q = S[_SQ:]: q, distance, iterations and outside into res[ro:], J^T J into res."""
    od = _o(I64, DIMS, 8)
    m, k = I64[od + _D_M], I64[od + _D_K]
    olo, ohi, ostp = _o(I64, LO, 8), _o(I64, HI, 8), _o(I64, STP, 8)
    box_tol = A64[_o(I64, PARAMS, 8) + _P_BOXTOL]
    of, oq, oqn, odel, ob = T[_SF], T[_SQ], T[_SQN], T[_SDEL], T[_SB]
    oj, oj2, oa, oa2, odm, ogr, ogr2 = T[_SJ], T[_SJ2], T[_SA], T[_SA2], T[_SD], T[_SGR], T[_SGR2]
    ff = 0.0
    for c in range(k):
        ff += S[of + c] * S[of + c]
    for a in range(m):
        S[oq + a] = min(max(S[oq + a], A64[olo + a]), A64[ohi + a])
    cost = _normal_equations(A64, I64, S, T, oq, oj, oa, ogr, ff)
    mu = 0.0
    it = 0
    while it < max_iter:
        it += 1
        for a in range(m * m):
            S[odm + a] = S[oa + a]
        if mu > 0.0:
            for a in range(m):
                S[odm + a * m + a] += mu * max(S[oa + a * m + a], 1e-300)
        for a in range(m):
            S[ob + a] = -S[ogr + a]
        if not _solve_spd(S, T, odm, ob, odel, m):
            if mu == 0.0:
                mu = 1e-3
                continue
            break
        conv = True
        short = mu == 0.0
        for a in range(m):
            qa = S[oq + a]
            S[oqn + a] = min(max(qa + S[odel + a], A64[olo + a]), A64[ohi + a])
            if abs(S[oqn + a] - qa) > REFINE_TOL * A64[ostp + a]:
                conv = False
            if abs(S[odel + a]) > ONE_STEP * A64[ostp + a]:
                short = False
        if conv:
            break
        if short:
            cost1 = _value_cost(A64, I64, S, T, oqn)
            if cost1 <= cost:
                out1 = False
                for a in range(m):
                    lim = box_tol * A64[ostp + a]
                    over = S[oq + a] + S[odel + a] - S[oqn + a]
                    if (S[oqn + a] <= A64[olo + a] and over < -lim) or (
                        S[oqn + a] >= A64[ohi + a] and over > lim
                    ):
                        out1 = True
                for a in range(m):
                    res[ro + a] = S[oqn + a]
                res[ro + m + _DIST] = math.sqrt(cost1)
                res[ro + m + _ITER] = it
                res[ro + m + _OUTSIDE] = out1
                for a in range(m * m):
                    res[ro + m + _NSCALAR + a] = S[oa + a]
                return
        cost_n = _normal_equations(A64, I64, S, T, oqn, oj2, oa2, ogr2, ff)
        if cost_n <= cost:
            for a in range(m):
                S[oq + a] = S[oqn + a]
                S[ogr + a] = S[ogr2 + a]
            for a in range(m * m):
                S[oa + a] = S[oa2 + a]
            for c in range((m + 1) * k):
                S[oj + c] = S[oj2 + c]
            cost = cost_n
            mu = 0.0 if mu <= 1e-3 else mu * 0.1
        else:
            mu = 1e-3 if mu == 0.0 else mu * 10.0
            if mu > 1e8:
                break
    outside = False
    clamped = False
    for a in range(m):
        if S[oq + a] <= A64[olo + a] or S[oq + a] >= A64[ohi + a]:
            clamped = True
    if clamped:
        for a in range(m):
            S[ob + a] = -S[ogr + a]
        if not _solve_spd(S, T, oa, ob, odel, m):
            for a in range(m):
                S[odel + a] = 0.0
        for a in range(m):
            lim = box_tol * A64[ostp + a]
            q, dl = S[oq + a], S[odel + a]
            if (q <= A64[olo + a] and dl < -lim) or (q >= A64[ohi + a] and dl > lim):
                outside = True
    d = 0.0
    for c in range(k):
        t = S[oj + c] - S[of + c]
        d += t * t
    for a in range(m):
        res[ro + a] = S[oq + a]
    res[ro + m + _DIST] = math.sqrt(d)
    res[ro + m + _ITER] = it
    res[ro + m + _OUTSIDE] = outside
    for a in range(m * m):
        res[ro + m + _NSCALAR + a] = S[oa + a]


@_jit()
def _from_sample(A64, A32, I64, S, T, i, res, ro):  # pragma: no cover
    """The refinement of f = S[_SF:] from dense sample i into res[ro:]: the step table's first
    Gauss-Newton step (:meth:`eigenspace.fastrefine.FastRefiner.refine_from_sample`) where
    it applies, else refine."""
    od = _o(I64, DIMS, 8)
    m, k = I64[od + _D_M], I64[od + _D_K]
    olo, ohi, ostp = _o(I64, LO, 8), _o(I64, HI, 8), _o(I64, STP, 8)
    box_tol = A64[_o(I64, PARAMS, 8) + _P_BOXTOL]
    odn, odq, otb = _o(I64, DENSE, 8), _o(I64, DENSEQ, 8), _o(I64, TABLE, 4)
    of, or0, oq, oqn, odel = T[_SF], T[_SR0], T[_SQ], T[_SQN], T[_SDEL]
    d0sq = 0.0
    for c in range(k):
        t = A64[odn + i * k + c] - S[of + c]
        S[or0 + c] = t
        d0sq += t * t
    d0 = math.sqrt(d0sq)
    res[ro + m + _INDEX] = i
    res[ro + m + _D0] = d0
    for a in range(m):
        S[oq + a] = A64[odq + i * m + a]
    if I64[2 * TABLE + 1] > 0:
        for a in range(m):
            acc = 0.0
            for c in range(k):
                acc += np.float64(A32[otb + (i * m + a) * k + c]) * S[or0 + c]
            S[odel + a] = acc  # the negated Gauss-Newton step
        if S[odel] == S[odel]:  # not NaN: a table entry
            conv = True
            short = True
            for a in range(m):
                qa = S[oq + a]
                S[oqn + a] = min(max(qa - S[odel + a], A64[olo + a]), A64[ohi + a])
                if abs(S[oqn + a] - qa) > REFINE_TOL * A64[ostp + a]:
                    conv = False
                if abs(S[odel + a]) > ONE_STEP * A64[ostp + a]:
                    short = False
            if conv:
                outside = False
                for a in range(m):
                    lim = box_tol * A64[ostp + a]
                    qa, dl = S[oq + a], -S[odel + a]
                    if (qa <= A64[olo + a] and dl < -lim) or (qa >= A64[ohi + a] and dl > lim):
                        outside = True
                for a in range(m):
                    res[ro + a] = S[oq + a]
                res[ro + m + _DIST] = d0
                res[ro + m + _ITER] = 1
                res[ro + m + _OUTSIDE] = outside
                res[ro + m + _TABLE] = 1.0
                res[ro + m + _FAST] = 1.0
                return
            cost1 = _value_cost(A64, I64, S, T, oqn)
            if cost1 <= d0 * d0:
                if not short:  # a long step, accepted: refine on from where it landed
                    for a in range(m):
                        S[oq + a] = S[oqn + a]
                    _refine(A64, I64, S, T, MAX_ITER - 1, res, ro)
                    res[ro + m + _ITER] += 1
                    res[ro + m + _FAST] = 1.0
                    return
                out1 = False
                for a in range(m):
                    lim = box_tol * A64[ostp + a]
                    qn = S[oqn + a]
                    over = S[oq + a] - S[odel + a] - qn
                    if (qn <= A64[olo + a] and over < -lim) or (qn >= A64[ohi + a] and over > lim):
                        out1 = True
                for a in range(m):
                    res[ro + a] = S[oqn + a]
                res[ro + m + _DIST] = math.sqrt(cost1)
                res[ro + m + _ITER] = 1
                res[ro + m + _OUTSIDE] = out1
                res[ro + m + _TABLE] = 1.0
                res[ro + m + _FAST] = 1.0
                return
    _refine(A64, I64, S, T, MAX_ITER, res, ro)


# ---------------------------------------------------------------- the whole locate
@_jit()
def _locate(image, f_in, residual, arena, search, from_image, use_rr):  # pragma: no cover
    """One locate: of the uint8 image (``from_image``: eq. 3, 14, the feature residual)
    or of the point ``f_in`` (K,) with its ``residual``; then the nearest dense sample,
    the refinement and the in-range tests.  Returns res = [f (K), q (m), the scalars
    (``_DIST`` ...), J^T J (m * m)]; res[K + m + _STATUS] 1: the image's energy is out of
    bounds (the general path raises the error)."""
    A64, A32, A16, I64 = (
        arena.view(np.float64),
        arena.view(np.float32),
        arena.view(np.int16),
        arena.view(np.int64),
    )
    od = _o(I64, DIMS, 8)
    m, k = I64[od + _D_M], I64[od + _D_K]
    S, T = _scratch(I64)
    res = np.zeros(k + m + _NSCALAR + m * m)
    ro = k
    op = _o(I64, PARAMS, 8)
    of = T[_SF]
    if from_image:
        energy = _project(image, A32, A16, A64, I64, S, T)
        if not 1e-30 < energy < 1e30:
            res[ro + m + _STATUS] = 1.0
            return res
        inv = 1.0 / math.sqrt(energy)
        og, omp = T[_SG], _o(I64, MEANPROJ, 8)
        ff = 0.0
        for c in range(k):
            v = S[og + c] * inv - A64[omp + c]
            S[of + c] = v
            res[c] = v
            ff += v * v
        mp = S[og + k] * inv
        res[ro + m + _MEANP] = mp
        r2 = 1.0 - 2.0 * mp + A64[op + _P_MEANSQ] - ff
        residual = math.sqrt(max(r2, 0.0)) / A64[op + _P_RSCALE]
    else:
        for c in range(k):
            S[of + c] = f_in[c]
            res[c] = f_in[c]
    if search == SEARCH_GRID:
        i = _nearest_grid(A64, I64, S, T)
    elif search == SEARCH_TREE:
        i = _nearest_tree(A64, I64, S, T)
    else:
        i = _nearest_exhaustive(A64, I64, S, T)
    _from_sample(A64, A32, I64, S, T, i, res, ro)
    d = res[ro + m + _DIST]
    d0 = res[ro + m + _D0]
    olo, ohi, odq = _o(I64, LO, 8), _o(I64, HI, 8), _o(I64, DENSEQ, 8)
    if d > d0 and res[ro + m + _FAST] == 0.0:
        # the guard of EigenspaceModel._locate on refine's path (a monotone LM never takes it)
        for a in range(m):
            res[ro + a] = A64[odq + i * m + a]
        res[ro + m + _DIST] = d0
        res[ro + m + _NOJTJ] = 1.0
        d = d0
    ok = d <= A64[op + _P_THR] and res[ro + m + _OUTSIDE] == 0.0
    if ok:
        obl, obh = _o(I64, BANDLO, 8), _o(I64, BANDHI, 8)
        near = False
        face = False
        for a in range(m):
            v = res[ro + a]
            if not (A64[obl + a] < v < A64[obh + a]):
                near = True
            if v <= A64[olo + a] or v >= A64[ohi + a]:
                face = True
        if near and d > A64[op + _P_EDGE]:  # the edge test (inf: none)
            ok = False
        if face and d > A64[op + _P_FACE]:  # the face test (inf: none)
            ok = False
    if ok and use_rr and A64[op + _P_HASRR] != 0.0:
        ok = A64[op + _P_RLO] <= residual <= A64[op + _P_RHI]
    res[ro + m + _INRANGE] = ok
    res[ro + m + _RESID] = residual
    return res


# ---------------------------------------------------------------- the Python face
# the arguments _locate does not use on each path (one compiled signature for both)
_NO_IMAGE = np.zeros((1, 1), np.uint8)
_U8 = np.dtype(np.uint8)
_NO_F = np.zeros(1)

#: Deepest KD-tree the kernel searches (its stack of pending nodes is this long).
MAX_TREE_DEPTH = 200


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
        self._manifold_q = model.manifold_q
        self._floor = model._floor_variance
        self._scale = model.covariance_scale
        self._covariance_at = model.covariance_at
        self._status = k + m + _STATUS  # where res says the image's energy is out of bounds
        ti, tf, perm = tree or (np.full((5, 1), -1, np.int64), np.zeros(1), np.zeros(1, np.int64))
        f8, i8 = np.float64, np.int64
        segments = {
            ROWS: rows, WEIGHTS: weights.astype(np.float32), SCALES: scales,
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

    def locate(self, image: np.ndarray, search: int) -> Location | None:
        """The Location of a uint8 (H, W) image (:meth:`accepts`; int16 eigenvectors, float32
        prefilter); None when its energy is out of bounds (the general path raises the error)."""
        res = _locate(image, _NO_F, 0.0, self.arena, search, True, True)
        v = res.tolist()
        if v[self._status]:
            return None
        return self._location(res, v, res[: self.dims], v[self._status - _STATUS + _RESID])

    def locate_point(self, f: np.ndarray, residual: float | None, search: int) -> Location:
        """The Location of f (K,) float64: search, refinement and in-range tests
        (``residual``: the image's feature residual; None: no residual test)."""
        if not (f.flags.writeable and f.flags.c_contiguous):
            f = f.copy()  # one compiled signature: writable f
        r = math.nan if residual is None else float(residual)
        res = _locate(_NO_IMAGE, f, r, self.arena, search, False, residual is not None)
        return self._location(res, res.tolist(), f, residual)

    def _location(self, res: np.ndarray, v: list[float], f: np.ndarray,
                  residual: float | None) -> Location:  # fmt: skip
        """The Location of the kernel's ``res`` (its values ``v``) for point f: few calls,
        every one of them costs memory accesses right after a render."""
        k, m = self.dims, self.m
        d, index, d0, iterations, _, in_range, table, no_jtj = v[k + m : k + m + _MEANP]
        i = int(index)
        q = res[k : k + m]
        if table:  # (J^T J)^-1 J^T of the step table's row: J^T J on demand
            cov: Any = functools.partial(_table_covariance, self.table, i, d, k, self._floor,
                                         self._scale)  # fmt: skip
        elif no_jtj:
            cov = functools.partial(self._covariance_at, q, d)
        else:
            cov = functools.partial(_jtj_covariance, res, k + m + _NSCALAR, m, d, self._floor,
                                    self._scale)  # fmt: skip
        return Location.of(q, d, in_range != 0.0, f, self._manifold_q[i], d0, int(iterations),
                           cov, residual)  # fmt: skip

    def warm_up(self) -> None:
        """Compile (or load from numba's disk cache) both entry points, once per process."""
        image = np.zeros(self.image_shape, np.uint8)
        image[0, 0] = 1
        if self.kind >= 0:
            self.locate(image, SEARCH_GRID)
        self.locate_point(np.zeros(self.dims), None, SEARCH_GRID)


def _table_covariance(table: Any, i: int, d: float, dims: int, floor: float,
                      scale: np.ndarray | None) -> np.ndarray:  # fmt: skip
    """:func:`eigenspace.fastlocate.covariance_from_pinv` of the step table's row i."""
    return covariance_from_pinv(table[i], d, dims, floor, scale)


def _jtj_covariance(res: np.ndarray, o: int, m: int, d: float, floor: float,
                    scale: np.ndarray | None) -> np.ndarray:  # fmt: skip
    """:func:`eigenspace.uncertainty.gauss_newton_covariance` of the J^T J at res[o:]."""
    k = o - m - _NSCALAR
    return gauss_newton_covariance(res[o : o + m * m].reshape(m, m), d, k, floor, scale)


def quantized_rows(
    eigenvectors: np.ndarray, mean: np.ndarray, image_shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The eigenvectors and the mean as int16 rows with one scale each, for :func:`_project_u8`.

    Row k is round(e_k / s_k) with s_k = max |e_k| / 32767: an error of at most 1.5e-5 of
    the row's largest entry per pixel.  On the pcb and hole-slot bench models f stays within
    3e-6 of float64 relative to its largest entry (the float32 locate: 1e-6 and 1.7e-6) and
    q within 3e-6 and 2e-5 learning steps (float32: 6e-7 and 2.5e-5), at half the bytes of
    float32 (the projection reads them from memory after every render).

    Returns
    -------
    rows : ndarray of shape (H, K + 1, W), int16
        Image row first, so the projection reads them in one sequential pass.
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


def _blocks(coefficients: np.ndarray, cells: Sequence[int]) -> np.ndarray:
    """The (3^m, K) coefficient block of every cell, (n_cells, 3^m, K), C order over cells."""
    m = len(cells)
    k = coefficients.shape[-1]
    out = np.empty([*cells, 3**m, k])
    for cell in np.ndindex(*cells):
        out[cell] = coefficients[tuple(slice(c, c + 3) for c in cell)].reshape(3**m, k)
    return out.reshape(-1, 3**m, k)
