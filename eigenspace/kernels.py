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


# ---------------------------------------------------------------- eq. (3), (14)
@_jit(fastmath=_SUMS)
def _project_u8(image, weights, rows, scales, kind):  # pragma: no cover - compiled
    """eq. (3) and (14)'s products of a uint8 (H, W) image: (g (K + 1,), energy).

    The prefilter (kind 1: the separable Gaussian of ``weights`` with "nearest" edges,
    as ``Prefilter.apply``; 0: none) in float32, the horizontal pass over the whole
    image, then per output row the vertical pass, its energy and its products with
    the rows (H, K + 1, W) int16 of the eigenvectors and the mean (row k times
    ``scales[k]``: :func:`quantized_rows`), so that the 0.5 MB of rows stream from
    memory while the filter computes.  Sums in float32 per image row, then float64.
    """
    h, wd = image.shape
    nk = rows.shape[1]
    r = (weights.size - 1) // 2 if kind == 1 else 0
    y = np.empty((h, wd), np.float32)
    x = np.empty(wd + 2 * r, np.float32)
    for i in range(h):
        src = image[i]
        yi = y[i]
        if kind != 1:
            for j in range(wd):
                yi[j] = src[j]
            continue
        for j in range(wd):
            x[r + j] = src[j]
        for j in range(r):
            x[j] = x[r]
            x[r + wd + j] = x[r + wd - 1]
        for j in range(wd):
            yi[j] = 0.0
        for t in range(2 * r + 1):
            wt = weights[t]
            for j in range(wd):
                yi[j] += wt * x[j + t]
    z = np.empty(wd, np.float32)
    acc = np.zeros(nk)
    energy = 0.0
    for i in range(h):
        if kind == 1:
            for j in range(wd):
                z[j] = 0.0
            for t in range(2 * r + 1):
                wt = weights[t]
                yi = y[min(max(i + t - r, 0), h - 1)]
                for j in range(wd):
                    z[j] += wt * yi[j]
        else:
            z[:] = y[i]
        s = np.float32(0.0)
        for j in range(wd):
            s += z[j] * z[j]
        energy += np.float64(s)
        ri = rows[i]
        for k in range(nk):
            e = ri[k]
            s = np.float32(0.0)
            for j in range(wd):
                s += np.float32(e[j]) * z[j]
            acc[k] += np.float64(s)
    for k in range(nk):
        acc[k] *= scales[k]
    return acc, energy


# ---------------------------------------------------------------- nearest dense sample
@_jit()
def _nearest_grid(
    f, coarse, coarse_hsq, dense, dense_hsq, ranges, grid_shape, density
):  # pragma: no cover
    """:meth:`eigenspace.fastlocate.GridSearch._nearest_flat`: the nearest learning
    projection, then the nearest dense sample in its window."""
    m_rows, k = coarse.shape
    best = np.inf
    j = 0
    for r in range(m_rows):
        s = 0.0
        for c in range(k):
            s += coarse[r, c] * f[c]
        v = coarse_hsq[r] - s
        if v < best:
            best = v
            j = r
    m = grid_shape.size
    start = np.empty(m, np.int64)
    size = np.empty(m, np.int64)
    stride = np.empty(m, np.int64)
    rem = j
    for a in range(m - 1, -1, -1):
        ja = rem % grid_shape[a]
        rem //= grid_shape[a]
        start[a] = ranges[a, ja, 0]
        size[a] = ranges[a, ja, 1] - ranges[a, ja, 0]
    st = 1
    for a in range(m - 1, -1, -1):
        stride[a] = st
        st *= density[a]
    total = 1
    for a in range(m):
        total *= size[a]
    best = np.inf
    win = 0
    for w in range(total):
        flat = 0
        rem = w
        for a in range(m - 1, -1, -1):
            flat += (start[a] + rem % size[a]) * stride[a]
            rem //= size[a]
        s = 0.0
        for c in range(k):
            s += dense[flat, c] * f[c]
        v = dense_hsq[flat] - s
        if v < best:
            best = v
            win = flat
    return win


@_jit()
def _nearest_exhaustive(f, dense, dense_sq):  # pragma: no cover
    """:func:`eigenspace.search.nearest_exhaustive` (argmin of |p|^2 - 2 p.f)."""
    p, k = dense.shape
    best = np.inf
    out = 0
    for i in range(p):
        s = 0.0
        for c in range(k):
            s += dense[i, c] * f[c]
        v = dense_sq[i] - 2.0 * s
        if v < best:
            best = v
            out = i
    return out


@_jit()
def _nearest_tree(
    f, points, split_dim, split, lesser, greater, start, end, perm
):  # pragma: no cover
    """Exact nearest neighbour in a KD-tree (the flattened ``cKDTree`` of the dense points).

    Depth first, the nearer child first, the farther one pruned by its rectangle's
    distance (the incremental bound of Arya and Mount: the side distance on the split
    axis replaced by the distance to the split plane).  Ties go to the lower index.
    """
    k = f.size
    depth = MAX_TREE_DEPTH + 1
    st_node = np.empty(depth, np.int64)
    st_rd = np.empty(depth, np.float64)
    st_off = np.empty((depth, k), np.float64)
    off = np.zeros(k, np.float64)
    best = np.inf
    best_i = -1
    top = 0
    st_node[0] = 0
    st_rd[0] = 0.0
    st_off[0, :] = off
    top = 1
    while top > 0:
        top -= 1
        node = st_node[top]
        rd = st_rd[top]
        if rd > best:
            continue
        for c in range(k):
            off[c] = st_off[top, c]
        while split_dim[node] >= 0:
            d = split_dim[node]
            diff = f[d] - split[node]
            if diff < 0.0:
                near, far = lesser[node], greater[node]
            else:
                near, far = greater[node], lesser[node]
            rd_far = rd - off[d] * off[d] + diff * diff
            if rd_far <= best and top < depth:
                st_node[top] = far
                st_rd[top] = rd_far
                for c in range(k):
                    st_off[top, c] = off[c]
                st_off[top, d] = diff
                top += 1
            node = near
        for p in range(start[node], end[node]):
            i = perm[p]
            s = 0.0
            for c in range(k):
                t = points[i, c] - f[c]
                s += t * t
            if s < best or (s == best and i < best_i):
                best = s
                best_i = i
    return best_i


# ---------------------------------------------------------------- the quadratic spline
@_jit()
def _basis(t, n, x):  # pragma: no cover
    """:func:`eigenspace.fastrefine.quadratic_basis` on knot row t (n basis functions)."""
    lo, hi = 0, n + 3  # bisect_right over the len(t) = n + 3 knots
    while lo < hi:
        mid = (lo + hi) // 2
        if x < t[mid]:
            hi = mid
        else:
            lo = mid + 1
    i = lo - 1
    i = min(max(i, 2), n - 1)
    t0, t1, t2, t3 = t[i - 1], t[i], t[i + 1], t[i + 2]
    h = t2 - t1
    u = (t2 - x) / h / (t2 - t0)
    v = (x - t1) / h / (t3 - t1)
    return (i - 2, (t2 - x) * u, (x - t0) * u + (t3 - x) * v, (x - t1) * v,
            -2.0 * u, 2.0 * (u - v), 2.0 * v)  # fmt: skip


@_jit()
def _weights(q, knots, nbasis, cells, with_derivs):  # pragma: no cover
    """Basis products at q: (flat cell index, W (m + 1, 3^m)); row 0 the values,
    row 1 + a the derivative along axis a (C order over the 3^m block, as QuadraticJet)."""
    m = q.size
    vals = np.empty((m, 3))
    ders = np.empty((m, 3))
    cell = 0
    for a in range(m):
        c, n0, n1, n2, d0, d1, d2 = _basis(knots[a], nbasis[a], q[a])
        vals[a, 0], vals[a, 1], vals[a, 2] = n0, n1, n2
        ders[a, 0], ders[a, 1], ders[a, 2] = d0, d1, d2
        cell = cell * cells[a] + c
    nw = 3**m
    rows = m + 1 if with_derivs else 1
    w = np.empty((rows, nw))
    for r in range(rows):
        for idx in range(nw):
            # QuadraticJet's _outer: the product accumulated axis by axis, in order
            digit = idx // 3 ** (m - 1)
            x = ders[0, digit] if r == 1 else vals[0, digit]
            for a in range(1, m):
                digit = (idx // 3 ** (m - 1 - a)) % 3
                x = x * (ders[a, digit] if r == 1 + a else vals[a, digit])
            w[r, idx] = x
    return cell, w


@_jit()
def _jet(q, knots, nbasis, cells, blocks, with_derivs):  # pragma: no cover
    """[f(q); df/dq_a] (m + 1, K), or f(q) alone (1, K); q inside the box."""
    cell, w = _weights(q, knots, nbasis, cells, with_derivs)
    blk = blocks[cell]
    rows, nw = w.shape
    k = blk.shape[1]
    out = np.zeros((rows, k))
    for r in range(rows):
        for idx in range(nw):
            wv = w[r, idx]
            for c in range(k):
                out[r, c] += wv * blk[idx, c]
    return out


# ---------------------------------------------------------------- eq. (15): refinement
@_jit()
def _solve_spd(a, b):  # pragma: no cover
    """:func:`eigenspace.search._solve_spd`: (x, ok)."""
    n = b.size
    x = np.zeros(n)
    if n == 1:
        if a[0, 0] > 0.0:
            x[0] = b[0] / a[0, 0]
            return x, True
        return x, False
    if n == 2:
        a00, a01, a11 = a[0, 0], a[0, 1], a[1, 1]
        det = a00 * a11 - a01 * a01
        if a00 <= 0.0 or det <= 1e-14 * a00 * a11:
            return x, False
        x[0] = (b[0] * a11 - b[1] * a01) / det
        x[1] = (b[1] * a00 - b[0] * a01) / det
        return x, True
    if n == 3:
        a00, a10, a11, a20, a21, a22 = a[0, 0], a[1, 0], a[1, 1], a[2, 0], a[2, 1], a[2, 2]
        if a00 <= 0.0:
            return x, False
        l00 = a00**0.5
        l10 = a10 / l00
        l20 = a20 / l00
        s11 = a11 - l10 * l10
        if s11 <= 0.0:
            return x, False
        l11 = s11**0.5
        l21 = (a21 - l20 * l10) / l11
        s22 = a22 - l20 * l20 - l21 * l21
        if s22 <= 0.0:
            return x, False
        l22 = s22**0.5
        y0 = b[0] / l00
        y1 = (b[1] - l10 * y0) / l11
        y2 = (b[2] - l20 * y0 - l21 * y1) / l22
        x[2] = y2 / l22
        x[1] = (y1 - l21 * x[2]) / l11
        x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00
        return x, True
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for p in range(j):
                s += low[i, p] * low[j, p]
            s = a[i, j] - s
            if i == j:
                if s <= 0.0:
                    return x, False
                low[i, i] = s**0.5
            else:
                low[i, j] = s / low[j, j]
    y = np.zeros(n)
    for i in range(n):
        s = 0.0
        for p in range(i):
            s += low[i, p] * y[p]
        y[i] = (b[i] - s) / low[i, i]
    for i in range(n - 1, -1, -1):
        s = 0.0
        for p in range(i + 1, n):
            s += low[p, i] * x[p]
        x[i] = (y[i] - s) / low[i, i]
    return x, True


@_jit()
def _normal_equations(q, f, ff, knots, nbasis, cells, blocks):  # pragma: no cover
    """refine's normal_equations: (jet, J^T J, g = J^T (f(q) - f), cost) from one Gram matrix."""
    jet = _jet(q, knots, nbasis, cells, blocks, True)
    m1, k = jet.shape
    m = m1 - 1
    gram = np.zeros((m1, m1))
    h = np.zeros(m1)
    for r in range(m1):
        for s in range(m1):
            acc = 0.0
            for c in range(k):
                acc += jet[r, c] * jet[s, c]
            gram[r, s] = acc
        acc = 0.0
        for c in range(k):
            acc += jet[r, c] * f[c]
        h[r] = acc
    jtj = gram[1:, 1:].copy()
    g = np.empty(m)
    for a in range(m):
        g[a] = gram[0, 1 + a] - h[1 + a]
    return jet, jtj, g, max(gram[0, 0] - 2.0 * h[0] + ff, 0.0)


@_jit()
def _refine(
    f, q0, lo, hi, stp, box_tol, max_iter, knots, nbasis, cells, blocks, out
):  # pragma: no cover
    """:func:`eigenspace.search.refine` (tol 1e-4, one_step 0.05) from q0: writes q,
    distance, iterations, outside into out and returns J^T J (m, m)."""
    m = q0.size
    ff = 0.0
    for c in range(f.size):
        ff += f[c] * f[c]
    q = np.empty(m)
    for a in range(m):
        q[a] = min(max(q0[a], lo[a]), hi[a])
    jet, jtj, g, cost = _normal_equations(q, f, ff, knots, nbasis, cells, blocks)
    mu = 0.0
    it = 0
    q_new = np.empty(m)
    while it < max_iter:
        it += 1
        damped = jtj.copy()
        if mu > 0.0:
            for a in range(m):
                damped[a, a] += mu * max(jtj[a, a], 1e-300)
        delta, ok = _solve_spd(damped, -g)
        if not ok:
            if mu == 0.0:
                mu = 1e-3
                continue
            break
        conv = True
        short = mu == 0.0
        for a in range(m):
            q_new[a] = min(max(q[a] + delta[a], lo[a]), hi[a])
            if abs(q_new[a] - q[a]) > REFINE_TOL * stp[a]:
                conv = False
            if abs(delta[a]) > ONE_STEP * stp[a]:
                short = False
        if conv:
            break
        if short:
            val = _jet(q_new, knots, nbasis, cells, blocks, False)
            cost1 = 0.0
            for c in range(f.size):
                t = val[0, c] - f[c]
                cost1 += t * t
            if cost1 <= cost:
                out1 = False
                for a in range(m):
                    lim = box_tol * stp[a]
                    over = q[a] + delta[a] - q_new[a]
                    if (q_new[a] <= lo[a] and over < -lim) or (q_new[a] >= hi[a] and over > lim):
                        out1 = True
                out[:m] = q_new
                out[m + _DIST] = math.sqrt(cost1)
                out[m + _ITER] = it
                out[m + _OUTSIDE] = out1
                return jtj
        jet_n, jtj_n, g_n, cost_n = _normal_equations(q_new, f, ff, knots, nbasis, cells, blocks)
        if cost_n <= cost:
            q[:] = q_new
            jet, jtj, g, cost = jet_n, jtj_n, g_n, cost_n
            mu = 0.0 if mu <= 1e-3 else mu * 0.1
        else:
            mu = 1e-3 if mu == 0.0 else mu * 10.0
            if mu > 1e8:
                break
    outside = False
    clamped = False
    for a in range(m):
        if q[a] <= lo[a] or q[a] >= hi[a]:
            clamped = True
    if clamped:
        delta, ok = _solve_spd(jtj, -g)
        if not ok:
            delta[:] = 0.0
        for a in range(m):
            lim = box_tol * stp[a]
            if (q[a] <= lo[a] and delta[a] < -lim) or (q[a] >= hi[a] and delta[a] > lim):
                outside = True
    d = 0.0
    for c in range(f.size):
        t = jet[0, c] - f[c]
        d += t * t
    out[:m] = q
    out[m + _DIST] = math.sqrt(d)
    out[m + _ITER] = it
    out[m + _OUTSIDE] = outside
    return jtj


@_jit()
def _from_sample(f, i, dense, dense_q, table, lo, hi, stp, box_tol, knots, nbasis, cells,
                 blocks, out):  # pragma: no cover  # fmt: skip
    """The refinement from dense sample i: the step table's first Gauss-Newton step
    (:meth:`eigenspace.fastrefine.FastRefiner.refine_from_sample`) where it applies,
    else refine; writes out[:m + ...] and returns J^T J (used when out[_TABLE] is 0)."""
    m = dense_q.shape[1]
    k = f.size
    q0 = dense_q[i]
    r0 = np.empty(k)
    d0sq = 0.0
    for c in range(k):
        r0[c] = dense[i, c] - f[c]
        d0sq += r0[c] * r0[c]
    d0 = math.sqrt(d0sq)
    out[m + _INDEX] = i
    out[m + _D0] = d0
    out[m + _TABLE] = 0.0
    empty = np.zeros((m, m))
    if table.shape[0] > 0:
        delta = np.empty(m)
        for a in range(m):
            acc = 0.0
            for c in range(k):
                acc += np.float64(table[i, a, c]) * r0[c]
            delta[a] = acc
        if delta[0] == delta[0]:  # not NaN: a table entry
            q_new = np.empty(m)
            conv = True
            short = True
            for a in range(m):
                q_new[a] = min(max(q0[a] - delta[a], lo[a]), hi[a])
                if abs(q_new[a] - q0[a]) > REFINE_TOL * stp[a]:
                    conv = False
                if abs(delta[a]) > ONE_STEP * stp[a]:
                    short = False
            if conv:
                outside = False
                for a in range(m):
                    lim = box_tol * stp[a]
                    if (q0[a] <= lo[a] and -delta[a] < -lim) or (
                        q0[a] >= hi[a] and -delta[a] > lim
                    ):
                        outside = True
                out[:m] = q0
                out[m + _DIST] = d0
                out[m + _ITER] = 1
                out[m + _OUTSIDE] = outside
                out[m + _TABLE] = 1.0
                out[m + _FAST] = 1.0
                return empty
            val = _jet(q_new, knots, nbasis, cells, blocks, False)
            cost1 = 0.0
            for c in range(k):
                t = val[0, c] - f[c]
                cost1 += t * t
            if cost1 <= d0 * d0:
                if not short:  # a long step, accepted: refine on from where it landed
                    jtj = _refine(f, q_new, lo, hi, stp, box_tol, MAX_ITER - 1, knots, nbasis,
                                  cells, blocks, out)  # fmt: skip
                    out[m + _ITER] += 1
                    out[m + _FAST] = 1.0
                    return jtj
                out1 = False
                for a in range(m):
                    lim = box_tol * stp[a]
                    over = q0[a] - delta[a] - q_new[a]
                    if (q_new[a] <= lo[a] and over < -lim) or (q_new[a] >= hi[a] and over > lim):
                        out1 = True
                out[:m] = q_new
                out[m + _DIST] = math.sqrt(cost1)
                out[m + _ITER] = 1
                out[m + _OUTSIDE] = out1
                out[m + _TABLE] = 1.0
                out[m + _FAST] = 1.0
                return empty
    return _refine(f, q0, lo, hi, stp, box_tol, MAX_ITER, knots, nbasis, cells, blocks, out)


# ---------------------------------------------------------------- the arena
# Every array a locate reads lives in one arena (a uint8 buffer on transparent huge
# pages, :func:`_arena`): one argument to unbox (each array argument costs ~1 us of
# dispatch right after a render) and a TLB miss per 2 MB instead of per 4 kB page.
(ROWS, WEIGHTS, SCALES, MEANPROJ, COARSE, COARSEHSQ, DENSE, DENSEHSQ, DENSESQ, DENSEQ, TABLE,
 KNOTS, BLOCKS, LO, HI, STP, BANDLO, BANDHI, PARAMS, TREEF, RANGES, GRIDSHAPE, DENSITY, NBASIS,
 CELLS, TREEI, PERM, DIMS) = range(28)  # fmt: skip
_NSEG = 28
_HEADER = 64 * (-(-(_NSEG * 16) // 64))  # (byte offset, count) per segment, 64-byte aligned
# DIMS[] layout
_D_M, _D_K, _D_H, _D_W, _D_NMAX, _D_LMAX, _D_NODES, _D_CELLS, _D_KIND, _D_M3 = range(10)


@_jit()
def _f64(arena, s):  # pragma: no cover
    hdr = arena[:_HEADER].view(np.int64)
    o = hdr[2 * s]
    return arena[o : o + 8 * hdr[2 * s + 1]].view(np.float64)


@_jit()
def _f32(arena, s):  # pragma: no cover
    hdr = arena[:_HEADER].view(np.int64)
    o = hdr[2 * s]
    return arena[o : o + 4 * hdr[2 * s + 1]].view(np.float32)


@_jit()
def _i64(arena, s):  # pragma: no cover
    hdr = arena[:_HEADER].view(np.int64)
    o = hdr[2 * s]
    return arena[o : o + 8 * hdr[2 * s + 1]].view(np.int64)


@_jit()
def _i16(arena, s):  # pragma: no cover
    hdr = arena[:_HEADER].view(np.int64)
    o = hdr[2 * s]
    return arena[o : o + 2 * hdr[2 * s + 1]].view(np.int16)


# ---------------------------------------------------------------- the whole locate
@_jit()
def _locate_f(f, residual, arena, search, use_rr):  # pragma: no cover
    """Search, refinement and in-range tests of f (K,): out = [q (m), scalars, J^T J (m*m)]."""
    dims = _i64(arena, DIMS)
    m, k, nmax, lmax, nodes = dims[_D_M], dims[_D_K], dims[_D_NMAX], dims[_D_LMAX], dims[_D_NODES]
    dense = _f64(arena, DENSE).reshape((-1, k))
    dense_q = _f64(arena, DENSEQ).reshape((-1, m))
    if search == SEARCH_GRID:
        i = _nearest_grid(f, _f64(arena, COARSE).reshape((-1, k)), _f64(arena, COARSEHSQ),
                          dense, _f64(arena, DENSEHSQ), _i64(arena, RANGES).reshape((m, nmax, 2)),
                          _i64(arena, GRIDSHAPE), _i64(arena, DENSITY))  # fmt: skip
    elif search == SEARCH_TREE:
        ti = _i64(arena, TREEI).reshape((5, nodes))
        i = _nearest_tree(f, dense, ti[0], _f64(arena, TREEF), ti[1], ti[2], ti[3], ti[4],
                          _i64(arena, PERM))  # fmt: skip
    else:
        i = _nearest_exhaustive(f, dense, _f64(arena, DENSESQ))
    lo, hi, stp = _f64(arena, LO), _f64(arena, HI), _f64(arena, STP)
    params = _f64(arena, PARAMS)
    table = _f32(arena, TABLE)
    table = table.reshape((table.size // (m * k) if table.size else 0, m, k))
    out = np.zeros(m + _NSCALAR + m * m)
    jtj = _from_sample(f, i, dense, dense_q, table, lo, hi, stp, params[_P_BOXTOL],
                       _f64(arena, KNOTS).reshape((m, lmax)), _i64(arena, NBASIS),
                       _i64(arena, CELLS), _f64(arena, BLOCKS).reshape((dims[_D_CELLS], dims[_D_M3], k)),
                       out)  # fmt: skip
    d = out[m + _DIST]
    d0 = out[m + _D0]
    if d > d0 and out[m + _FAST] == 0.0:
        # the guard of EigenspaceModel._locate on refine's path (a monotone LM never takes it)
        out[:m] = dense_q[i]
        out[m + _DIST] = d0
        out[m + _NOJTJ] = 1.0
        out[m + _TABLE] = 0.0
        d = d0
    ok = d <= params[_P_THR] and out[m + _OUTSIDE] == 0.0
    if ok:
        band_lo, band_hi = _f64(arena, BANDLO), _f64(arena, BANDHI)
        near = False
        face = False
        for a in range(m):
            v = out[a]
            if not (band_lo[a] < v < band_hi[a]):
                near = True
            if v <= lo[a] or v >= hi[a]:
                face = True
        if near and d > params[_P_EDGE]:  # the edge test (inf: none)
            ok = False
        if face and d > params[_P_FACE]:  # the face test (inf: none)
            ok = False
    if ok and use_rr and params[_P_HASRR] != 0.0:
        ok = params[_P_RLO] <= residual <= params[_P_RHI]
    out[m + _INRANGE] = ok
    out[m + _RESID] = residual
    for a in range(m):
        for b in range(m):
            out[m + _NSCALAR + a * m + b] = jtj[a, b]
    return out


@_jit()
def _locate_image(image, arena, search):  # pragma: no cover
    """eq. (3), (14) and :func:`_locate_f` of a uint8 image: [f (K), out of _locate_f]
    (out[_STATUS] 1: energy out of bounds, the general path raises the error)."""
    dims = _i64(arena, DIMS)
    m, k = dims[_D_M], dims[_D_K]
    g, energy = _project_u8(image, _f32(arena, WEIGHTS),
                            _i16(arena, ROWS).reshape((dims[_D_H], k + 1, dims[_D_W])),
                            _f64(arena, SCALES), dims[_D_KIND])  # fmt: skip
    res = np.zeros(k + m + _NSCALAR + m * m)
    if not 1e-30 < energy < 1e30:
        res[k + m + _STATUS] = 1.0
        return res
    mean_proj = _f64(arena, MEANPROJ)
    params = _f64(arena, PARAMS)
    inv = 1.0 / math.sqrt(energy)
    f = res[:k]
    ff = 0.0
    for c in range(k):
        f[c] = g[c] * inv - mean_proj[c]
        ff += f[c] * f[c]
    mp = g[k] * inv
    r2 = 1.0 - 2.0 * mp + params[_P_MEANSQ] - ff
    residual = math.sqrt(max(r2, 0.0)) / params[_P_RSCALE]
    out = _locate_f(f.copy(), residual, arena, search, True)
    res[k:] = out
    res[k + m + _MEANP] = mp
    return res


# ---------------------------------------------------------------- the Python face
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
        """Whether :meth:`locate` takes ``image``: a C-contiguous uint8 (H, W) array of
        the model's window, and a prefilter the kernel has (none or Gaussian)."""
        return (
            self.kind >= 0
            and type(image) is np.ndarray
            and image.dtype == np.uint8
            and image.shape == self.image_shape
            and image.flags.c_contiguous
        )

    def locate(self, image: np.ndarray, search: int) -> Location | None:
        """The Location of a uint8 (H, W) image (:meth:`accepts`; int16 eigenvectors, float32
        prefilter); None when its energy is out of bounds (the general path raises the error)."""
        if not image.flags.writeable:
            image = image.copy()  # one compiled signature
        res = _locate_image(image, self.arena, search)
        k = self.dims
        v = res.tolist()
        if v[k + self.m + _STATUS] != 0.0:
            return None
        return self._location(res[:k], res[k:], v[k:], v[k + self.m + _RESID])

    def locate_point(self, f: np.ndarray, residual: float | None, search: int) -> Location:
        """The Location of f (K,) float64: search, refinement and in-range tests
        (``residual``: the image's feature residual; None: no residual test)."""
        if not (f.flags.writeable and f.flags.c_contiguous):
            f = f.copy()  # one compiled signature: writable f
        r = math.nan if residual is None else float(residual)
        out = _locate_f(f, r, self.arena, search, residual is not None)
        return self._location(f, out, out.tolist(), residual)

    def _location(self, f: np.ndarray, out: np.ndarray, v: list[float],
                  residual: float | None) -> Location:  # fmt: skip
        """The Location of the kernel's out (its values ``v``) for point f."""
        m = self.m
        (d, index, d0, iterations, _, in_range, table, no_jtj) = v[m : m + _MEANP]
        i = int(index)
        q = out[:m]
        if table:  # (J^T J)^-1 J^T of the step table's row: J^T J on demand
            assert self.table is not None
            cov: Any = functools.partial(covariance_from_pinv, self.table[i], d, self.dims,
                                         self._floor, self._scale)  # fmt: skip
        elif no_jtj:
            cov = functools.partial(self._covariance_at, q, d)
        else:
            cov = functools.partial(gauss_newton_covariance, out[m + _NSCALAR :].reshape(m, m),
                                    d, self.dims, self._floor, self._scale)  # fmt: skip
        return Location.of(q, d, in_range != 0.0, f, self._manifold_q[i], d0, int(iterations),
                           cov, residual)  # fmt: skip

    def warm_up(self) -> None:
        """Compile (or load from numba's disk cache) both entry points, once per process."""
        image = np.zeros(self.image_shape, np.uint8)
        image[0, 0] = 1
        if self.kind >= 0:
            self.locate(image, SEARCH_GRID)
        self.locate_point(np.zeros(self.dims), None, SEARCH_GRID)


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
