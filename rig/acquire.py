"""Learning acquisition: render the window at many displacements, in a process pool.

One :class:`rig.World` per worker process and rig config, the first built in the
pool initializer (``spawn`` context: pybullet clients must not be forked), so several
sets (``acquire_sets``: a learning set and its held-out renders) pay one pool start.
Results come back in the order of ``qs``; images are bit-identical to a
single-process run because rendering and noise are pure functions of (config, pose).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import threading
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import Cancelled, RigConfig
from .world import World

__all__ = ["acquire", "acquire_sets", "check_reachable", "render_block"]

# per worker process: the configs of the sets it may render, and the World of each, built the
# first time a chunk of that set arrives (most calls render one set: one World, built at start)
_CONFIGS: tuple[RigConfig, ...] = ()
_WORLDS: dict[int, World] = {}


def _init_worker(configs: tuple[RigConfig, ...]) -> None:
    global _CONFIGS
    _CONFIGS = configs
    _WORLDS.clear()
    _WORLDS[0] = World(configs[0])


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


def _render_chunk(k: int, qs: NDArray[np.float64]) -> NDArray[np.uint8]:
    assert _CONFIGS, "worker not initialised"
    if k not in _WORLDS:
        _WORLDS[k] = World(_CONFIGS[k])
    return render_block(_WORLDS[k], qs)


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
    return acquire_sets(
        [(config, qs)], workers=workers, progress=progress, cancel=cancel, chunk=chunk
    )[0]


def _check_sets(configs: Sequence[RigConfig], arrays: Sequence[NDArray[np.float64]]) -> None:
    """:func:`check_reachable` for each set, one probe World for the sets whose rigs differ
    only in how they render (supersampling, noise seed): they reach the same poses."""
    done = [False] * len(configs)
    for j, config in enumerate(configs):
        if done[j]:
            continue
        with World(config) as probe:
            for k in range(j, len(configs)):
                if done[k] or replace(configs[k], supersample=config.supersample,
                                      noise_seed=config.noise_seed) != config:  # fmt: skip
                    continue
                for q in arrays[k]:
                    probe.move_to(q, teleport=True)
                done[k] = True


def acquire_sets(
    sets: Sequence[tuple[RigConfig, ArrayLike]],
    *,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
    chunk: int = 16,
) -> list[NDArray[np.uint8]]:
    """:func:`acquire` of several sets ``(config, qs)`` through one pool of processes.

    One pool costs each worker its start (imports, the first World) once: a learning set
    and its held-out renders (another supersampling) go through the same workers, each of
    which builds a set's World when its first chunk of that set arrives.  The images are
    those :func:`acquire` gives for each set alone.  ``progress(done, total)`` counts the
    images of all sets.

    Returns
    -------
    list of (M_k, H_k, W_k) uint8 arrays, one per set, in the order of ``sets``.
    """
    if not sets:
        raise ValueError("sets must name at least one (config, qs)")
    configs = tuple(c for c, _ in sets)
    # equal configs share a World in each worker
    world_of = [configs.index(c) for c in configs]
    arrays = [np.asarray(q, dtype=np.float64) for _, q in sets]
    for q in arrays:
        if q.ndim != 2 or len(q) == 0:
            raise ValueError(f"qs must be a non-empty (M, m) array, got shape {q.shape}")
    n = sum(len(q) for q in arrays)
    if workers is None:
        workers = default_workers()
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    workers = min(workers, max(1, n // chunk))
    outs = [
        np.empty((len(q), *c.window_shape), np.uint8) for c, q in zip(configs, arrays, strict=True)
    ]
    done = 0
    if workers == 1:
        for config, q, out in zip(configs, arrays, outs, strict=True):
            with World(config) as world:
                for i in range(len(q)):
                    world.full_q(q[i])
                for start in range(0, len(q), chunk):
                    if cancel is not None and cancel.is_set():
                        raise Cancelled(f"acquisition cancelled after {done} of {n} images")
                    out[start : start + chunk] = render_block(world, q[start : start + chunk])
                    done += len(out[start : start + chunk])
                    if progress is not None:
                        progress(done, n)
        return outs
    ctx = mp.get_context("spawn")
    pool = cf.ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(configs,)
    )
    try:
        futs = {
            pool.submit(_render_chunk, world_of[k], q[s : s + chunk]): (k, s)
            for k, q in enumerate(arrays)
            for s in range(0, len(q), chunk)
        }
        # while the workers start, check every q here (shape, reachability)
        _check_sets(configs, arrays)
        pending = set(futs)
        while pending:
            finished, pending = cf.wait(pending, timeout=0.1, return_when=cf.FIRST_COMPLETED)
            if cancel is not None and cancel.is_set():
                for f in pending:
                    f.cancel()
                raise Cancelled(f"acquisition cancelled after {done} of {n} images")
            for f in finished:
                k, s = futs[f]
                try:
                    imgs = f.result()
                except cf.process.BrokenProcessPool as exc:
                    raise RuntimeError(
                        "a rig worker process died; scripts that call rig.acquire with workers > 1 "
                        "must guard their entry point with `if __name__ == '__main__':` (spawn context)"
                    ) from exc
                outs[k][s : s + len(imgs)] = imgs
                done += len(imgs)
                if progress is not None:
                    progress(done, n)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return outs
