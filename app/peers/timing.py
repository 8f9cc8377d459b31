"""Fair per-estimate timing on a shared machine: every method single-threaded.

Multithreaded BLAS under CPU contention is catastrophic for sub-millisecond
calls: with two cores shared by other processes, an OpenBLAS matrix-vector
product that takes 0.2 ms alone took 15-25 ms, because its worker threads
wait for each other when one is descheduled.  The benchmark therefore runs
every method (numpy/OpenBLAS and OpenCV alike) on one thread, which is also
what a servo loop pinned to one core would see.

``single_threaded()`` sets the thread count of every OpenBLAS loaded in this
process (numpy's and scipy's, found in ``/proc/self/maps``) and of OpenCV
to 1, and restores them on exit.  Where a library cannot be controlled it
is left as is and named in the returned list.
"""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Iterator
from pathlib import Path

_SET = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads",
)
_GET = (
    "scipy_openblas_get_num_threads64_",
    "scipy_openblas_get_num_threads",
    "openblas_get_num_threads",
)


def _openblas_libraries() -> list[str]:
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    paths = {line.split()[-1] for line in maps.splitlines() if "openblas" in line and "/" in line}
    return sorted(paths)


@contextlib.contextmanager
def single_threaded() -> Iterator[list[str]]:
    """Run the block with OpenBLAS and OpenCV on one thread; yields what could not be limited."""
    import cv2

    restore: list[tuple[object, int]] = []
    uncontrolled: list[str] = []
    for path in _openblas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            uncontrolled.append(path)
            continue
        setter = next((getattr(lib, s) for s in _SET if hasattr(lib, s)), None)
        getter = next((getattr(lib, g) for g in _GET if hasattr(lib, g)), None)
        if setter is None or getter is None:
            uncontrolled.append(path)
            continue
        getter.restype = ctypes.c_int
        restore.append((setter, int(getter())))
        setter(ctypes.c_int(1))
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield uncontrolled
    finally:
        cv2.setNumThreads(cv_threads)
        for setter, n in restore:
            setter(ctypes.c_int(n))  # type: ignore[operator]
