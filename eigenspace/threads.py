"""One BLAS thread for sub-millisecond loops (the shared limiter of the project).

Multithreaded OpenBLAS under CPU contention is catastrophic for sub-millisecond
calls: on two cores shared with other processes, a matrix-vector product that
takes 0.2 ms alone took 15-25 ms, because its worker threads wait for each
other when one is descheduled.  Servo loops (locate, tracking, positioning
trials) therefore run with BLAS limited to one thread.  This wraps
``threadpoolctl.threadpool_limits`` so that every caller limits the same pools
in the same way (numpy's and scipy's OpenBLAS, and any OpenMP pool).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from threadpoolctl import ThreadpoolController, threadpool_info, threadpool_limits

_CONTROLLER: list[ThreadpoolController] = []


@contextlib.contextmanager
def blas_threads(n: int = 1) -> Iterator[str]:
    """Run the block with BLAS (and OpenMP) pools limited to ``n`` threads.

    Yields a short description of what was limited (for benchmark reports),
    e.g. ``"1 (threadpoolctl: openblas x2)"``; the previous limits are restored on exit.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"thread count must be an integer >= 1, got {n!r}")
    with threadpool_limits(limits=n):
        pools = [p.get("internal_api", "?") for p in threadpool_info()]
        counts = {api: pools.count(api) for api in sorted(set(pools))}
        what = ", ".join(f"{api} x{c}" for api, c in counts.items()) or "no pools found"
        yield f"{n} (threadpoolctl: {what})"


def limit_process_blas_threads(n: int = 1) -> None:
    """Limit BLAS (and OpenMP) pools to ``n`` threads for the rest of this process.

    For worker processes whose whole life is a sub-millisecond loop (e.g. the
    positioning trials' pool); elsewhere prefer the :func:`blas_threads` context.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"thread count must be an integer >= 1, got {n!r}")
    threadpool_limits(limits=n)


def one_blas_thread() -> Any:
    """A cheap context limiting BLAS (and OpenMP) to one thread, for one call in a loop.

    :func:`blas_threads` inspects the pools on every entry (about a millisecond);
    this reuses one cached ``threadpoolctl.ThreadpoolController``, so the limit
    costs ~0.05 ms and can wrap each robust locate (a chain of 0.01-0.2 ms
    products that multithreaded OpenBLAS under contention made 2-3x slower).
    """
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1)
