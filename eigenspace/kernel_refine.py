"""The compiled refinement of eq. (15) on a quadratic tensor B-spline (:mod:`eigenspace.kernels`).

:func:`eigenspace.search.refine`'s Levenberg-Marquardt and
:meth:`eigenspace.fastrefine.FastRefiner.refine_from_sample`'s table step, written out
over the arena and the scratch of :mod:`eigenspace.kernel_layout`: the same arithmetic
and decisions (same iterations, same ``outside``).
"""

from __future__ import annotations

import math

import numpy as np

from .kernel_layout import (
    _D0,
    _D_K,
    _D_LMAX,
    _D_M,
    _D_M3,
    _DIST,
    _FAST,
    _INDEX,
    _ITER,
    _NSCALAR,
    _OUTSIDE,
    _P_BOXTOL,
    _SA,
    _SA2,
    _SB,
    _SD,
    _SDEL,
    _SDR,
    _SF,
    _SGR,
    _SGR2,
    _SJ,
    _SJ2,
    _SL,
    _SQ,
    _SQN,
    _SR0,
    _SV,
    _SW,
    _SY,
    _TABLE,
    BLOCKS,
    CELLS,
    DENSE,
    DENSEQ,
    DIMS,
    HI,
    KNOTS,
    LO,
    MAX_ITER,
    NBASIS,
    ONE_STEP,
    PARAMS,
    REFINE_TOL,
    STP,
    TABLE,
    _jit,
    _o,
)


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
                    # np.int64: one compiled _refine for both calls (a literal is a type)
                    _refine(A64, I64, S, T, np.int64(MAX_ITER - 1), res, ro)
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
    _refine(A64, I64, S, T, np.int64(MAX_ITER), res, ro)
