"""Timing of sub-millisecond calls for the benchmarks."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["median_time"]


def median_time(fn: Callable[[int], Any], calls: int) -> float:
    """Median wall time of ``fn(i)`` over ``calls`` single calls, in ms."""
    for i in range(min(20, calls)):  # warm up caches
        fn(i)
    times = np.empty(calls)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(calls):
            t0 = time.perf_counter()
            fn(i)
            times[i] = time.perf_counter() - t0
    finally:
        if gc_was:
            gc.enable()
    return float(np.median(times) * 1e3)
