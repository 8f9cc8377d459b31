"""Acquisition on Dask workers: one rig world per worker, images as a chunked Dask array.

A :class:`RigWorldPlugin` builds one :class:`rig.World` (one pybullet DIRECT
client) per worker process when it is registered or a worker joins, and every
render task reuses it.  Each task renders one block of consecutive
displacements with :func:`rig.acquire.render_block`, the loop of the local
paths, so the images equal theirs bit for bit whatever the block size.

Storage of the rendered blocks:

* ``"memory"``: they stay on the workers (futures); the Dask array's chunks
  are those futures.  The driver never holds more than one block.
* ``"shards"``: each task writes ``<folder>/images-<i>.npy`` (atomically: temp
  file and rename, so a rerun after a lost worker rewrites the same bytes) and
  returns only its path; the chunks load the shards.  Needs a folder every
  worker can reach (always true of a local cluster; a shared filesystem for a
  multi-machine one).
* ``"auto"``: shards for a local cluster past :data:`SHARD_MIN_BYTES` of uint8
  images, else memory.

A worker that dies takes its running tasks (and, in memory mode, its stored
blocks) with it; the scheduler reruns them on the remaining workers, and
because a block is a pure function of (config, poses) the result is unchanged.
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from distributed import WorkerPlugin

import rig
from eigenspace.atomic import write_atomic
from rig.acquire import check_reachable, render_block

__all__ = [
    "SHARD_MIN_BYTES",
    "ImageBlocks",
    "RigWorldPlugin",
    "Storage",
    "block_size",
    "drop_world",
    "ensure_world",
    "render_on_cluster",
]

Storage = Literal["auto", "memory", "shards"]
#: Past this many bytes of uint8 images, a local cluster writes .npy shards
#: (1 GiB: about 16,000 windows of 256 x 256), so a worker's memory holds the
#: blocks it is working on, not its share of the whole set.
SHARD_MIN_BYTES = 1 << 30
#: Target size of one block's normalised float64 rows (the PCA's unit of work) [bytes].
_BLOCK_BYTES = 32 << 20


def block_size(n_images: int, n_pixels: int, workers: int) -> int:
    """Images per block: about 32 MiB of float64 rows, at least 4 blocks per worker, >= 1."""
    by_bytes = max(8, _BLOCK_BYTES // (8 * n_pixels))
    by_balance = math.ceil(n_images / (4 * max(1, workers)))
    return max(1, min(by_bytes, by_balance, n_images))


class RigWorldPlugin(WorkerPlugin):
    """A worker plugin holding one :class:`rig.World` per worker process.

    ``setup`` runs once per worker (at registration, and on every worker that
    joins later, e.g. one a nanny restarted); tasks find the world through
    :func:`_world`.  Registered under a name derived from the config, so runs
    with different configs on one long-lived cluster do not share a world.
    """

    def __init__(self, config: rig.RigConfig) -> None:
        self.config = config
        self.name = "eigenservo-rig-" + hashlib.sha1(repr(config).encode()).hexdigest()[:16]
        self.world: rig.World | None = None

    def setup(self, worker: Any) -> None:
        self.world = rig.World(self.config)

    def teardown(self, worker: Any) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None


def _has_plugin(name: str, dask_worker: Any = None) -> bool:
    return dask_worker is not None and name in dask_worker.plugins


def ensure_world(client: Any, config: rig.RigConfig) -> str:
    """Register the :class:`RigWorldPlugin` of ``config`` unless every worker has it; its name.

    Registering again would tear down and rebuild every worker's world (about a
    second each), so the held-out renders of a run reuse the learning renders' worlds.
    """
    plugin = RigWorldPlugin(config)
    have = client.run(_has_plugin, plugin.name)
    if not have or not all(have.values()):
        client.register_plugin(plugin)
    return plugin.name


def drop_world(client: Any, config: rig.RigConfig) -> None:
    """Unregister the plugin of ``config`` (closing the workers' worlds of a long-lived cluster)."""
    name = RigWorldPlugin(config).name
    try:
        client.unregister_worker_plugin(name)
    except (ValueError, KeyError):  # never registered (e.g. the run failed before rendering)
        pass


def _world(plugin_name: str) -> rig.World:
    from distributed import get_worker

    plugin = get_worker().plugins[plugin_name]
    assert isinstance(plugin, RigWorldPlugin) and plugin.world is not None  # setup ran first
    return plugin.world


def _render_task(plugin_name: str, qs: np.ndarray, shard: str | None) -> Any:
    images = render_block(_world(plugin_name), qs)
    if shard is None:
        return images
    write_atomic(shard, lambda fh: np.save(fh, images))
    return shard


def _load_shard(path: str) -> np.ndarray:
    return np.load(path)


@dataclass(frozen=True, eq=False)
class ImageBlocks:
    """Rendered learning images held by the cluster.

    Attributes
    ----------
    array : dask.array.Array of shape (M, H, W) uint8
        Chunked along the image axis only, one chunk per render block, in the
        order of the displacements.
    storage : {"memory", "shards"}
    shards : tuple of Path
        The shard files (empty in memory mode).
    futures : list
        The render futures (keep the blocks alive on the workers).
    """

    array: Any
    storage: Literal["memory", "shards"]
    shards: tuple[Path, ...]
    futures: list[Any]

    def gather(self, client: Any) -> np.ndarray:
        """All the images in the driver, (M, H, W) uint8 (only for small sets).

        The blocks themselves (or their shards), not ``array.compute()``: no dask.array
        task runs on a worker.
        """
        if self.storage == "shards":
            return np.concatenate([np.load(p) for p in self.shards])
        return np.concatenate(client.gather(self.futures))

    def release(self, *, remove_shards: bool = True) -> None:
        """Drop the blocks from the workers (and delete the shards)."""
        for f in self.futures:
            f.release()
        if remove_shards:
            for p in self.shards:
                p.unlink(missing_ok=True)


def _executing(prefix: str, dask_worker: Any = None) -> int:
    state = getattr(dask_worker, "state", None)
    return sum(str(ts.key).startswith(prefix) for ts in getattr(state, "executing", ()))


def _cancel_all(client: Any, futures: list[Any], shards: list[Path], prefix: str) -> None:
    client.cancel(futures, force=True)
    # a cancelled task that is already running finishes (and may write its shard) anyway:
    # wait for those before removing the shards, so that none is left behind
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        try:
            if not any(client.run(_executing, prefix).values()):
                break
        except OSError:  # a worker went away meanwhile: it writes nothing more
            break
        time.sleep(0.1)
    for p in shards:
        p.unlink(missing_ok=True)
        for tmp in p.parent.glob(p.name + ".*.tmp"):
            tmp.unlink(missing_ok=True)


def render_on_cluster(
    client: Any,
    config: rig.RigConfig,
    qs: np.ndarray,
    *,
    storage: Storage = "auto",
    folder: str | Path | None = None,
    local: bool = True,
    block: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
) -> ImageBlocks:
    """Render the window at every displacement of ``qs`` on the cluster's workers.

    Parameters
    ----------
    client : distributed.Client
    config : rig.RigConfig
    qs : ndarray of shape (M, 4)
        Full displacements (x, y, z [m], theta [rad]).
    storage : {"auto", "memory", "shards"}
        See the module docstring.
    folder : path, optional
        Where shards go (required for ``"shards"``; ``"auto"`` without it keeps memory).
    local : bool
        The cluster runs on this machine (``"auto"`` may use shards).
    block : int, optional
        Images per task; default :func:`block_size`.
    progress : callable, optional
        ``progress(done, total)`` as blocks finish (in this thread).
    cancel : threading.Event, optional
        When set, the tasks are cancelled, the shards removed and :class:`rig.Cancelled` raised.

    Returns
    -------
    ImageBlocks
        Waited for: every block is rendered.

    Raises
    ------
    rig.Unreachable
        A displacement is outside the workspace (checked here before any task runs).
    rig.Cancelled
    """
    import dask.array as da
    from distributed import as_completed

    q = np.asarray(qs, dtype=np.float64)
    if q.ndim != 2 or len(q) == 0:
        raise ValueError(f"qs must be a non-empty (M, m) array, got shape {q.shape}")
    n, (h, w) = len(q), config.window_shape
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    b = block or block_size(n, h * w, n_workers)
    if storage == "auto":
        big = n * h * w >= SHARD_MIN_BYTES
        storage = "shards" if (big and local and folder is not None) else "memory"
    if storage == "shards":
        if folder is None:
            raise ValueError("storage='shards' needs a folder for the .npy shards")
        Path(folder).mkdir(parents=True, exist_ok=True)
    elif storage != "memory":
        raise ValueError(f"storage must be 'auto', 'memory' or 'shards', got {storage!r}")
    check_reachable(config, q)
    plugin_name = ensure_world(client, config)
    starts = list(range(0, n, b))
    shards = [Path(folder, f"images-{i:06d}.npy") for i in range(len(starts))] if folder else []
    token = hashlib.sha1(q.tobytes() + plugin_name.encode()).hexdigest()[:12]
    prefix = f"eigenservo-render-{token}-"
    futures = [
        client.submit(
            _render_task,
            plugin_name,
            q[s : s + b],
            str(shards[i]) if storage == "shards" else None,
            key=f"{prefix}{i:06d}",
            pure=False,
        )
        for i, s in enumerate(starts)
    ]
    done = 0
    sizes = {f.key: min(b, n - s) for f, s in zip(futures, starts, strict=True)}
    # as_completed collects finished futures through callbacks; polling with
    # distributed.wait(..., timeout) instead costs the driver memory on every call that
    # times out (about 2 KB per pending future, never freed: 1.5 GB after 10 min of a
    # 313-block set), so the driver's RSS would grow with the run's length
    ready = as_completed(futures)
    try:
        remaining = len(futures)
        while remaining:
            finished = ready.next_batch(block=False)
            if cancel is not None and cancel.is_set():
                raise rig.Cancelled(f"acquisition cancelled after {done} of {n} images")
            if not finished:
                time.sleep(0.2)
                continue
            remaining -= len(finished)
            for f in finished:
                if f.status == "error":
                    f.result()  # re-raises the task's exception here
                done += sizes[f.key]
            if progress is not None:
                progress(done, n)
    except BaseException:
        _cancel_all(client, futures, shards if storage == "shards" else [], prefix)
        raise
    chunks = []
    for f, s in zip(futures, starts, strict=True):
        shape = (min(b, n - s), h, w)
        if storage == "shards":
            import dask

            chunks.append(da.from_delayed(dask.delayed(_load_shard)(f), shape, np.uint8))
        else:
            chunks.append(da.from_delayed(f, shape, np.uint8))
    arr = da.concatenate(chunks, axis=0)
    return ImageBlocks(arr, storage, tuple(shards) if storage == "shards" else (), futures)
