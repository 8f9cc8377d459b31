"""Learning on a Dask cluster: the engine's ``learn`` with acquisition and PCA on workers.

The same stages as :func:`app.experiments.learning.learn` (grid -> images ->
eigenspace -> held-out threshold -> model file) and the same result type;
only where the work runs differs.  The model is saved atomically after the
fit (``EigenspaceModel.save``), so a cancelled or failed run leaves no model
file, and the image shards it wrote are removed.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

import rig

from ..experiments.config import LearnConfig, config_to_dict
from ..experiments.errors import ConfigError, ExperimentError
from ..experiments.events import Cancelled, ProgressFn, check_cancel, emit
from ..experiments.learning import (
    METADATA_KEY,
    LearnResult,
    calibrate_on_held_out,
    face_points,
    grid_axes,
    grid_points,
    held_out_points,
    rig_config,
    to_full_q,
)
from .address import ClusterAddress, open_cluster, parse_cluster
from .outofcore import fit_chunked
from .render import Storage, drop_world, render_on_cluster

__all__ = ["learn_on_cluster"]


def _describe(config: LearnConfig) -> str:
    return ", ".join(
        f"{d} +-{np.degrees(h):g} deg" if d == "theta" else f"{d} +-{h * 1e3:g} mm"
        for d, h in zip(config.dofs, config.half_range, strict=True)
    )


def learn_on_cluster(
    config: LearnConfig,
    cluster: ClusterAddress | str,
    *,
    out: str | Path | None = None,
    work_dir: str | Path | None = None,
    storage: Storage = "auto",
    keep_images: bool = False,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
    client: Any = None,
) -> LearnResult:
    """Acquire the learning images and fit the model on a Dask cluster.

    Parameters
    ----------
    config : LearnConfig
        ``config.workers`` is ignored (the cluster's workers render).
    cluster : ClusterAddress or str
        ``local``, ``local:N`` or ``tcp://HOST:PORT`` (see :mod:`app.cluster.address`).
    out : path, optional
        Save the model there (``.npz``), once the fit is complete.
    work_dir : path, optional
        Folder for image shards and the PCA's work shards (the run folder);
        without it everything stays in the workers' memory.
    storage : {"auto", "memory", "shards"}
        Where rendered blocks live (:mod:`app.cluster.render`).
    keep_images : bool
        Gather the (M, H, W) uint8 images into the result (only for small sets).
    progress : callable, optional
        :class:`Progress` events: ``"acquire"`` per block, ``"fit"`` per PCA pass, ``"save"``.
    cancel : threading.Event, optional
        Raises :class:`Cancelled` once set (between render blocks and PCA passes).
    client : distributed.Client, optional
        Use this client instead of opening ``cluster`` (tests, benchmarks).

    Returns
    -------
    LearnResult
        As :func:`app.experiments.learning.learn`.

    Raises
    ------
    ClusterUnreachable, ConfigError, ExperimentError, Cancelled
    """
    if config.scene not in rig.SCENES and not (config.scene == "mesh" and config.mesh_path):
        raise ConfigError(f"unknown scene {config.scene!r} (choose one of {', '.join(rig.SCENES)})")
    if config.windows > 1 or config.window_centers_px is not None:
        raise ConfigError(
            "cluster: learning with several windows runs on the local pool only "
            "(drop --cluster or use one window)"
        )
    if max(config.inbetween_factors) > 1:
        # the synthesised samples are made from every learning image at once, in memory
        raise ConfigError(
            "cluster: --inbetween runs on the local pool only (drop --cluster or --inbetween)"
        )
    addr = parse_cluster(cluster) if isinstance(cluster, str) else cluster
    check_cancel(cancel)
    args = (addr, config, out, work_dir, storage, keep_images, progress, cancel)
    if client is not None:
        return _learn_and_drop(client, *args)
    with open_cluster(addr) as c:
        return _learn_and_drop(c, *args)


def _learn_and_drop(client: Any, *args: Any) -> LearnResult:
    try:
        return _learn(client, *args)
    finally:
        # a long-lived cluster keeps no pybullet client of this run
        drop_world(client, rig_config(args[1]))


def _learn(
    client: Any,
    addr: ClusterAddress,
    config: LearnConfig,
    out: str | Path | None,
    work_dir: str | Path | None,
    storage: Storage,
    keep_images: bool,
    progress: ProgressFn | None,
    cancel: threading.Event | None,
) -> LearnResult:
    rcfg = rig_config(config)
    qs = to_full_q(grid_points(config), config.dofs)
    total = len(qs)
    local = addr.kind == "local"
    shard_dir = Path(work_dir, "images") if work_dir is not None else None
    t0 = time.perf_counter()
    emit(progress, "acquire", 0, total)
    try:
        blocks = render_on_cluster(
            client, rcfg, qs, storage=storage, folder=shard_dir, local=local,
            progress=lambda d, n: emit(progress, "acquire", d, n), cancel=cancel,
        )  # fmt: skip
    except rig.Cancelled as exc:
        raise Cancelled("learning cancelled during acquisition") from exc
    except rig.Unreachable as exc:
        raise ExperimentError(
            f"the learning range {_describe(config)} cannot be reached by the robot ({exc})"
        ) from exc
    acquire_s = time.perf_counter() - t0
    try:
        emit(progress, "acquire", total, total)
        check_cancel(cancel)
        t1 = time.perf_counter()
        prefilter = (
            None
            if config.prefilter is None
            else {"kind": config.prefilter, "sigma_px": config.prefilter_sigma_px}
        )
        emit(progress, "fit", 0, 1)
        model = fit_chunked(
            client,
            blocks.array,
            grid_axes(config),
            dims=config.dims,
            order=2,
            density=config.density,
            prefilter=prefilter,
            metadata={METADATA_KEY: config_to_dict(config), "dofs": list(config.dofs)},
            seed=config.seed,
            work_dir=Path(work_dir)
            if (work_dir is not None and blocks.storage == "shards")
            else None,
            progress=lambda d, n: emit(progress, "fit", d, n + 1),
            cancel=cancel,
        )
        images = blocks.gather(client) if keep_images else None
        if config.threshold_images:
            sets = []
            for pts in (held_out_points(config), face_points(config)):
                hq = to_full_q(pts, config.dofs)
                try:
                    held = render_on_cluster(client, rcfg, hq, storage="memory", cancel=cancel)
                except rig.Cancelled as exc:
                    raise Cancelled("learning cancelled during the held-out renders") from exc
                sets.append(held.gather(client))
                held.release()
            model = calibrate_on_held_out(model, sets[0], sets[1])
        fit_s = time.perf_counter() - t1
        emit(progress, "fit", 1, 1)
        check_cancel(cancel)
    finally:
        blocks.release(remove_shards=True)
    path = None
    if out is not None:
        emit(progress, "save", 0, 1)
        path = Path(model.save(out))
        emit(progress, "save", 1, 1)
    return LearnResult(model, config, path, acquire_s, fit_s, images)
