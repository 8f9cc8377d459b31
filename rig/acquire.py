"""Learning acquisition: render the window at many displacements, in a process pool.

One :class:`rig.World` per worker process, built once in the pool initializer
(``spawn`` context: pybullet clients must not be forked). Results come back in
the order of ``qs``; images are bit-identical to a single-process run because
rendering and noise are pure functions of (config, pose).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import threading
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import Cancelled, RigConfig
from .world import World

__all__ = ["acquire", "check_reachable", "render_block"]

_WORLD: World | None = None


def _init_worker(config: RigConfig) -> None:
    global _WORLD
    _WORLD = World(config)


def render_block(world: World, qs: ArrayLike) -> NDArray[np.uint8]:
    """Render the window at each displacement of ``qs`` in ``world`` (teleporting).

    The one rendering loop of every acquisition path (this process, the process
    pool, the Dask workers of ``app.cluster``): an image depends only on
    (config, pose), so any split of ``qs`` into blocks gives the same bytes.

    Parameters
    ----------
    world : an open :class:`World`.
    qs : (B, 4) or (B, m) displacements [m, rad].

    Returns
    -------
    (B, H, W) uint8 windows, in the order of ``qs``.
    """
    q = np.asarray(qs, dtype=np.float64)
    out = np.empty((len(q), *world.config.window_shape), np.uint8)
    for i in range(len(q)):
        world.move_to(q[i], teleport=True)
        out[i] = world.window()
    return out


def check_reachable(config: RigConfig, qs: ArrayLike) -> None:
    """Raise :class:`rig.Unreachable` (or ValueError) if a displacement cannot be reached.

    Checked in the caller's process before rendering elsewhere, so that a bad q
    raises its own clear error rather than a worker traceback.
    """
    q = np.asarray(qs, dtype=np.float64)
    with World(config) as probe:
        for i in range(len(q)):
            probe.move_to(q[i], teleport=True)


def _render_chunk(qs: NDArray[np.float64]) -> NDArray[np.uint8]:
    assert _WORLD is not None, "worker not initialised"
    return render_block(_WORLD, qs)


def default_workers() -> int:
    """Cores available to this process (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def acquire(
    config: RigConfig,
    qs: ArrayLike,
    *,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
    chunk: int = 16,
) -> NDArray[np.uint8]:
    """Render the window at each displacement of ``qs`` (teleporting the robot).

    Parameters
    ----------
    config : the rig.
    qs : (M, 4) or (M, m) displacements (m = the scene's dofs, see ``World.full_q``) [m, rad].
    workers : processes; default = available cores; 1 renders in this process.
    progress : called as ``progress(done, total)`` after each chunk (from this thread).
    cancel : when set, stop and raise :class:`rig.Cancelled`.
    chunk : displacements per task.

    Returns
    -------
    (M, H, W) uint8 windows, in the order of ``qs``.

    Raises
    ------
    rig.Unreachable : a displacement is outside the workspace (checked before rendering).
    rig.Cancelled : ``cancel`` was set.
    """
    q = np.asarray(qs, dtype=np.float64)
    if q.ndim != 2 or len(q) == 0:
        raise ValueError(f"qs must be a non-empty (M, m) array, got shape {q.shape}")
    n = len(q)
    if workers is None:
        workers = default_workers()
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    workers = min(workers, max(1, n // chunk))
    done = 0
    if workers == 1:
        out = np.empty((n, *config.window_shape), np.uint8)
        with World(config) as world:
            for i in range(n):
                world.full_q(q[i])
            for start in range(0, n, chunk):
                if cancel is not None and cancel.is_set():
                    raise Cancelled(f"acquisition cancelled after {done} of {n} images")
                out[start : start + chunk] = render_block(world, q[start : start + chunk])
                done = min(n, start + chunk)
                if progress is not None:
                    progress(done, n)
        return out
    ctx = mp.get_context("spawn")
    out = np.empty((n, *config.window_shape), np.uint8)
    pool = cf.ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(config,)
    )
    try:
        futs = {pool.submit(_render_chunk, q[s : s + chunk]): s for s in range(0, n, chunk)}
        # while the workers start, check every q here (shape, reachability)
        check_reachable(config, q)
        pending = set(futs)
        while pending:
            finished, pending = cf.wait(pending, timeout=0.1, return_when=cf.FIRST_COMPLETED)
            if cancel is not None and cancel.is_set():
                for f in pending:
                    f.cancel()
                raise Cancelled(f"acquisition cancelled after {done} of {n} images")
            for f in finished:
                s = futs[f]
                try:
                    imgs = f.result()
                except cf.process.BrokenProcessPool as exc:
                    raise RuntimeError(
                        "a rig worker process died; scripts that call rig.acquire with workers > 1 "
                        "must guard their entry point with `if __name__ == '__main__':` (spawn context)"
                    ) from exc
                out[s : s + len(imgs)] = imgs
                done += len(imgs)
                if progress is not None:
                    progress(done, n)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return out
