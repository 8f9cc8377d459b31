"""The data layout the compiled locate (:mod:`eigenspace.kernels`) shares between its modules.

One arena (a uint8 buffer) holds every array a locate reads, as segments found through
a header of (byte offset, count) pairs (:func:`_o`); the refinement's state lives in
one float and one int scratch array per locate (:func:`_scratch`); the result is one
float array whose slots are named here.  ``_jit`` is numba's ``njit`` (cached on disk,
no GIL, numpy's error model), or nothing when numba is missing (then the model keeps
the numpy path and nothing here is called).

numba's disk cache is keyed on the file of the function called: after editing
:mod:`eigenspace.kernel_refine` or :mod:`eigenspace.kernel_locate`'s callees, delete
``eigenspace/__pycache__/kernel*.nb*`` so that ``_locate`` is compiled anew.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

_numba: Any
try:  # numba is a dependency; the numpy path stays for environments without it
    import numba as _numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    _numba = None


def available() -> bool:
    """Whether the compiled locate is used: numba importable and ``EIGENSERVO_KERNELS`` not "0"."""
    return _numba is not None and os.environ.get("EIGENSERVO_KERNELS", "1") != "0"


def _jit(fastmath: Any = False) -> Any:
    if _numba is None:
        return lambda fn: fn
    return _numba.njit(cache=True, nogil=True, fastmath=fastmath, error_model="numpy")


def _prefetch_intrinsic() -> Any:
    """``_prefetch(a, i)``: a hint to fetch the cache line of ``a[i]`` (1-D array, no bounds
    check needed: a prefetch never faults), compiled to one prefetch instruction."""
    from llvmlite import ir
    from numba.core import cgutils, types
    from numba.extending import intrinsic

    @intrinsic
    def _prefetch(typingctx: Any, arr: Any, idx: Any) -> Any:
        if not (isinstance(arr, types.Array) and arr.ndim == 1 and isinstance(idx, types.Integer)):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            ary = context.make_array(signature.args[0])(context, builder, args[0])
            i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
            fn = cgutils.get_or_insert_function(
                builder.module,
                ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                "llvm.prefetch.p0",
            )
            ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), i8p)
            builder.call(fn, [ptr, i32(0), i32(3), i32(1)])  # read, keep in all levels, data
            return context.get_dummy_value()

        return types.void(arr, idx), codegen

    return _prefetch


_prefetch: Any = None if _numba is None else _prefetch_intrinsic()

#: Image rows the projection filters and multiplies at a time (:func:`eigenspace.kernel_locate._project`;
#: its rows are stored in these blocks, :func:`eigenspace.kernels.blocked_rows`).
BLOCK_ROWS = 16

# reassociation (SIMD sums) and contraction only; NaN and inf keep their meaning
_SUMS = {"reassoc", "contract", "nsz"}

#: Deepest KD-tree the kernel searches (its stack of pending nodes is this long).
MAX_TREE_DEPTH = 200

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
