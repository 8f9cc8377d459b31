"""Fair per-estimate timing on a shared machine: every method single-threaded.

Multithreaded BLAS under CPU contention is catastrophic for sub-millisecond
calls (see :mod:`eigenspace.threads`).  The benchmark therefore runs every
method (numpy/OpenBLAS and OpenCV alike) on one thread, which is also what a
servo loop pinned to one core would see.

``single_threaded()`` limits BLAS by the project's shared helper
(:func:`eigenspace.threads.blas_threads`, threadpoolctl) and OpenCV by
``cv2.setNumThreads(1)``, and restores both on exit.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from eigenspace.threads import blas_threads


@contextlib.contextmanager
def single_threaded() -> Iterator[str]:
    """Run the block with BLAS and OpenCV on one thread; yields a description of the BLAS limit."""
    import cv2

    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with blas_threads(1) as what:
            yield what
    finally:
        cv2.setNumThreads(cv_threads)
