"""The compiled locate (:mod:`eigenspace.kernels`): projection, nearest dense sample, the
whole locate in :func:`_locate`.
"""

from __future__ import annotations

import math

import numpy as np

from .kernel_layout import (
    _D0,
    _D_H,
    _D_K,
    _D_KIND,
    _D_M,
    _D_NMAX,
    _D_NODES,
    _D_W,
    _DIST,
    _FAST,
    _INRANGE,
    _MEANP,
    _NOJTJ,
    _NSCALAR,
    _OUTSIDE,
    _P_EDGE,
    _P_FACE,
    _P_HASRR,
    _P_MEANSQ,
    _P_RHI,
    _P_RLO,
    _P_RSCALE,
    _P_THR,
    _RESID,
    _SF,
    _SG,
    _SOFF,
    _SR0,
    _SRD,
    _STATUS,
    _SUMS,
    _TNODE,
    _TSIZE,
    _TSTART,
    _TSTRIDE,
    BANDHI,
    BANDLO,
    BLOCK_ROWS,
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
    LO,
    MEANPROJ,
    PARAMS,
    PERM,
    RANGES,
    ROWS,
    SCALES,
    SEARCH_GRID,
    SEARCH_TREE,
    TREEF,
    TREEI,
    WEIGHTS,
    _jit,
    _o,
    _prefetch,
    _scratch,
)
from .kernel_refine import _from_sample


# ---------------------------------------------------------------- eq. (3), (14)
@_jit(fastmath=_SUMS)
def _taps(dst, src, offs, weights, nw, n):  # pragma: no cover - compiled
    """dst[p] = sum_t weights[t] src[p + t offs] for p < n (``nw`` taps, ``src`` long enough).

    Three taps a pass over dst: each pass is a loop the compiler vectorises, with its
    entry cost (alias checks, remainder) and a load and store of dst; one tap a pass
    made the filter three times slower than its arithmetic.
    """
    t = 0
    if nw >= 3:
        w0, w1, w2 = weights[0], weights[1], weights[2]
        a, b, c = src[0:], src[offs:], src[2 * offs :]
        for p in range(n):
            dst[p] = w0 * a[p] + w1 * b[p] + w2 * c[p]
        t = 3
    else:
        w0 = weights[0]
        for p in range(n):
            dst[p] = w0 * src[p]
        t = 1
    while t + 3 <= nw:
        w0, w1, w2 = weights[t], weights[t + 1], weights[t + 2]
        a, b, c = src[t * offs :], src[(t + 1) * offs :], src[(t + 2) * offs :]
        for p in range(n):
            dst[p] += w0 * a[p] + w1 * b[p] + w2 * c[p]
        t += 3
    while t < nw:
        w0 = weights[t]
        a = src[t * offs :]
        for p in range(n):
            dst[p] += w0 * a[p]
        t += 1


@_jit(fastmath=_SUMS)
def _project(image, A32, A16, A64, I64, S, T):  # pragma: no cover - compiled
    """eq. (3) and (14)'s products of a uint8 (H, W) image into S[_SG:] (K + 1); returns
    its energy.

    The prefilter (kind 1: the separable Gaussian of the weights with "nearest" edges, as
    ``Prefilter.apply``; 0: none) in float32, then the energy and the products with the
    int16 rows of the eigenvectors and the mean, ``BLOCK_ROWS`` image rows at a time: the
    block's input rows padded by edge replication (the last 2r rows of a block are the
    first of the next), each pass of the filter over the whole block in one loop, then
    one loop per eigenvector over the block's pixels, the rows stored block by block in
    the order these loops read them (:func:`eigenspace.kernels.blocked_rows`: the 0.5 MB
    are one sequential stream).  A loop of W pixels per image row and eigenvector, each
    with its own sum, costs more in loop entries and reductions than in arithmetic (pcb:
    24 us warm against 13).  The scratch is a block's rows (22 kB on pcb), not an
    (H, W) image.  Sums in float32 per block, then float64.  (Every inner loop indexes a
    1-D view from 0: an index such as ``x[r + j]`` may be negative for all the compiler
    knows, and numba's wraparound for it kept the loop scalar.)
    """
    od = _o(I64, DIMS, 8)
    k1, h, w, kind = I64[od + _D_K] + 1, I64[od + _D_H], I64[od + _D_W], I64[od + _D_KIND]
    ow, orow, osc = _o(I64, WEIGHTS, 4), _o(I64, ROWS, 2), _o(I64, SCALES, 8)
    nw = I64[2 * WEIGHTS + 1]
    weights = A32[ow : ow + nw]
    r = (nw - 1) // 2 if kind == 1 else 0
    wp = w + 2 * r  # a padded row
    nb = BLOCK_ROWS
    one = np.int64(1)  # not the literal 1: numba would compile _taps a second time for it
    xf = np.empty((nb + 2 * r) * wp, np.float32)  # the block's input rows, padded
    v = np.empty(nb * wp, np.float32)  # their vertical pass
    # two buffers, each reused once read (the scratch is written cold after every render):
    zp = xf[: nb * wp]  # the horizontal pass, where the rows the vertical pass read were
    z = v[: nb * w]  # the block's filtered rows, where their vertical pass was
    og = T[_SG]
    for c in range(k1):
        S[og + c] = 0.0
    energy = 0.0
    for i0 in range(0, h, nb):
        bb = min(nb, h - i0)
        if kind == 1:
            u0 = 0
            if i0 > 0:  # only the last block is short: the previous one had nb rows
                tail = xf[nb * wp :]
                for p in range(2 * r * wp):
                    xf[p] = tail[p]
                u0 = 2 * r
            for u in range(u0, bb + 2 * r):  # xf row u: input row i0 - r + u, clamped
                img = image[min(max(i0 - r + u, 0), h - 1)]
                row = xf[u * wp :]
                xr = row[r:]
                for j in range(w):
                    xr[j] = img[j]
                lo, hi = np.float32(img[0]), np.float32(img[w - 1])
                xe = row[r + w :]
                for j in range(r):
                    row[j] = lo
                    xe[j] = hi
            _taps(v, xf, wp, weights, nw, bb * wp)
            # the horizontal pass over the block in one loop too (a padded row's last 2r
            # outputs straddle into the next row: dropped), then the rows without padding
            _taps(zp, v, one, weights, nw, bb * wp - 2 * r)
            for ii in range(bb):
                zr, zs = z[ii * w :], zp[ii * wp :]
                for j in range(w):
                    zr[j] = zs[j]
        else:
            for ii in range(bb):
                img = image[i0 + ii]
                zr = z[ii * w :]
                for j in range(w):
                    zr[j] = img[j]
        n = bb * w
        s = np.float32(0.0)
        for p in range(n):
            s += z[p] * z[p]
        energy += np.float64(s)
        base = orow + i0 * k1 * w
        for c in range(k1):
            rw = A16[base + c * n :]
            s = np.float32(0.0)
            for p in range(n):
                s += np.float32(rw[p]) * z[p]
            S[og + c] += np.float64(s)
    for c in range(k1):
        S[og + c] *= A64[osc + c]
    return energy


# ---------------------------------------------------------------- nearest dense sample
@_jit()
def _run_start(T, t0, t1, t2, m, ri):  # pragma: no cover
    """Flat index of the first dense sample of the ``ri``-th run of the window whose start,
    size and stride per axis are at ``T[t0:]``, ``T[t1:]``, ``T[t2:]`` (runs lie along the
    last axis, in C order over the others)."""
    start = T[t0 + m - 1]
    rem = ri
    for a in range(m - 2, -1, -1):
        start += (T[t0 + a] + rem % T[t1 + a]) * T[t2 + a]
        rem //= T[t1 + a]
    return start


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
    # the window's runs along the last axis are contiguous: ask for all of them at once
    # (27 runs of 3 kB on pcb, each a wait for memory when read one after the other)
    run = T[t1 + m - 1]
    for ri in range(total // run):
        flat = _run_start(T, t0, t1, t2, m, ri)
        for p in range(odn + flat * k, odn + (flat + run) * k, 8):
            _prefetch(A64, p)
        for p in range(odh + flat, odh + flat + run, 8):
            _prefetch(A64, p)
    # in C order over the window, run by run (an integer division per point cost more
    # than its product with f)
    best = np.inf
    win = 0
    for ri in range(total // run):
        start = _run_start(T, t0, t1, t2, m, ri)
        for flat in range(start, start + run):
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


# ---------------------------------------------------------------- the whole locate
@_jit()
def _locate(image, f_in, residual, arena, search, from_image, use_rr):  # pragma: no cover
    """One locate: of the uint8 image (``from_image``: eq. 3, 14, the feature residual)
    or of the point ``f_in`` (K,) with its ``residual``; then the nearest dense sample,
    the refinement and the in-range tests.  Returns res = [f (K), q (m), the scalars
    (``_DIST`` ...), J^T J (m * m), the nearest dense sample's q (m)]; res[K + m + _STATUS]
    1: the image's energy is out of bounds (the general path raises the error)."""
    A64, A32, A16, I64 = (
        arena.view(np.float64),
        arena.view(np.float32),
        arena.view(np.int16),
        arena.view(np.int64),
    )
    od = _o(I64, DIMS, 8)
    m, k = I64[od + _D_M], I64[od + _D_K]
    S, T = _scratch(I64)
    res = np.zeros(k + m + _NSCALAR + m * m + m)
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
    oqn = ro + m + _NSCALAR + m * m
    for a in range(m):
        res[oqn + a] = A64[odq + i * m + a]
    return res
