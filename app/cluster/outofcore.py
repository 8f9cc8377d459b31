"""The eigenspace fit out of core: PCA over a Dask array of images chunked along the image axis.

Each chunk (a block of consecutive learning images) is validated, prefiltered
and normalised to unit energy by ``eigenspace``'s own functions
(``as_image_stack``, ``normalize``: eq. 3), row by row the same arithmetic as
``eigenspace.fit``.  The solver follows ``eigenspace.pca``'s rule, so a model
fitted here equals the in-memory one to round-off:

* M < ``eigenspace.pca.RANDOMIZED_MIN_IMAGES`` (10^4): the exact Gram route of
  the paper (eq. 9-10), float64.  The M x M matrix P^T P is assembled from
  panels X_A X_B^T of groups of chunks (one task per pair of groups, a SYRK on
  the diagonal), centred analytically (X_A X_B^T - u_A 1^T - 1 u_B^T + c.c with
  u = X c), so the rows are never centred or copied; the eigenvectors
  e_k = lambda_k^-1/2 (X^T e~_k - (1.e~_k) c) are summed group-wise.
* M >= 10^4: the randomised range finder of ``eigenspace.pca`` (Halko,
  Martinsson & Tropp; same seed, same Omega, four power iterations, float32),
  streamed: every product with P (``P Omega``, ``P^T Y``, ``P Z``, ``Y^T P``) is
  one task per group of chunks (centred chunk by chunk in float32, as
  ``eigenspace.pca`` centres), its partial sums added on the workers; only the
  thin M x (K + 10) and N x (K + 10) factors are orthonormalised in the driver.

The normalising pass runs where each image chunk is (the worker that rendered
it, or any worker for shards) and keeps its rows there; a group is one
worker's chunks, so a product task reads only local rows (the Gram panels of
two workers' groups move one of them).  The projections f_j (eq. 11), the
per-pixel residual rms and the block projections are computed group-wise from
float64 rows in a last pass (the Gram route's kept rows; the randomised route
normalises the images again in float64, as ``eigenspace.fit`` projects).

Memory (M images of N pixels, K eigenvectors, b x b blocks, c images per chunk,
g <= 128 MiB per group):

* driver: Gram route 8 M^2 (the Gram matrix; 0.8 GB at M = 10^4) + 8 K N;
  randomised route 4 (M + 2 N)(K + 10) + 8 K N; both + 8 M K (1 + b^2) for the
  projections.  Independent of M N: 20,000 windows of 256 px (5.2 GB as float32)
  need about 0.2 GB here.
* workers: the normalised rows kept between passes (the Gram route 8 M N, the
  randomised route 4 M N bytes over the whole cluster), in worker memory or,
  with a ``work_dir``, as ``.npy`` shards on disk read back for each pass; plus
  per task one group (two for a Gram panel, 2 g) and its result.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import eigenspace
from eigenspace.atomic import write_atomic
from eigenspace.basis import from_basis
from eigenspace.errors import EigenspaceError
from eigenspace.learning import block_projections
from eigenspace.manifold import validate_axes
from eigenspace.normalize import Prefilter, as_image_stack, as_prefilter, normalize
from eigenspace.pca import (
    POWER_ITERATIONS,
    RANDOMIZED_MIN_IMAGES,
    PcaMethod,
    check_dims,
    finish_eigenspace,
    gram_eigenpairs,
    gram_eigenvectors,
    randomized_eigenpairs,
)

from ..experiments.events import Cancelled

__all__ = ["POWER_ITERATIONS", "fit_chunked", "solver_for"]


def solver_for(n_images: int) -> str:
    """``"gram"`` below ``eigenspace.pca.RANDOMIZED_MIN_IMAGES`` images, else ``"randomized"``."""
    return "randomized" if n_images >= RANDOMIZED_MIN_IMAGES else "gram"


def _normalize_block(block: np.ndarray, shape: tuple[int, int], pf: Prefilter | None,
                     dtype: type) -> np.ndarray:  # fmt: skip
    x = normalize(as_image_stack(block.reshape(-1, *shape)), pf)
    return x.astype(dtype, copy=False)


def _rows(item: Any) -> np.ndarray:
    """The rows of one chunk: the array itself, or the ``.npy`` shard it was saved to."""
    return np.load(item, mmap_mode="r") if isinstance(item, str) else item


def _normalize_store(block: np.ndarray, shape: tuple[int, int], pf: Prefilter | None,
                     dtype: type, path: str | None) -> Any:  # fmt: skip
    x = _normalize_block(block, shape, pf, dtype)
    if path is None:
        return x
    write_atomic(path, lambda fh: np.save(fh, x))
    return path


def _column_sum(items: Sequence[Any]) -> np.ndarray:
    return np.sum([_rows(it).sum(axis=0, dtype=np.float64) for it in items], axis=0)


def _gram_panel(a_items: Sequence[Any], b_items: Sequence[Any] | None,
                mean: np.ndarray) -> np.ndarray:  # fmt: skip
    """A panel of P^T P from uncentred rows: X_A X_B^T - u_A 1^T - 1 u_B^T + c.c (u = X c).

    The rows are never centred (no copy of them): (x_i - c).(x_j - c) expanded.  The
    rows have unit energy and c is their mean, so the terms are O(1) and the centred
    entries lose at most a digit or two of float64 to the cancellation, far inside
    eigenspace.fit's 1e-5 / 1e-4 agreement.  ``b_items`` None: the diagonal panel
    A = B, one SYRK (numpy calls it for ``a @ a.T``).
    """
    a = np.concatenate([_rows(it) for it in a_items])
    ua = a @ mean
    if b_items is None:
        g, ub = a @ a.T, ua
    else:
        b = np.concatenate([_rows(it) for it in b_items])
        g, ub = a @ b.T, b @ mean
    g -= ua[:, np.newaxis]
    g -= ub[np.newaxis, :]
    g += float(mean @ mean)
    return g


def _vt_times(items: Sequence[Any], vt_rows: Sequence[np.ndarray]) -> np.ndarray:
    """sum over the group's chunks of vt_c^T X_c, (K, N) (uncentred: the caller corrects)."""
    acc: np.ndarray | None = None
    for it, v in zip(items, vt_rows, strict=True):
        part = v.T @ _rows(it)
        acc = part if acc is None else acc + part
    assert acc is not None
    return acc


def _p_times(items: Sequence[Any], mean: np.ndarray, a: np.ndarray,
             with_total: bool) -> tuple[np.ndarray, float]:  # fmt: skip
    """(P_c a for the group's chunks, stacked; sum of ||p_j||^2 if ``with_total``)."""
    out, total = [], 0.0
    for it in items:
        p = _rows(it) - mean
        out.append(p @ a)
        if with_total:
            total += float(np.einsum("ij,ij->", p, p, dtype=np.float64))
    return np.concatenate(out), total


def _pt_times(items: Sequence[Any], mean: np.ndarray, a_rows: Sequence[np.ndarray]) -> np.ndarray:
    """sum over the group's chunks of P_c^T a_c, (N, l)."""
    acc: np.ndarray | None = None
    for it, a in zip(items, a_rows, strict=True):
        part = (_rows(it) - mean).T @ a
        acc = part if acc is None else acc + part
    assert acc is not None
    return acc


def _sum(*parts: np.ndarray) -> np.ndarray:
    acc = parts[0].copy()
    for p in parts[1:]:
        acc += p
    return acc


def _final_block(x: np.ndarray, e64: np.ndarray, mean64: np.ndarray, shape: tuple[int, int],
                 nb: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:  # fmt: skip
    f = x @ e64.T - e64 @ mean64  # eq. (11): f_j = E^T (i_hat_j - c)
    r = x - mean64 - f @ e64
    sq = np.einsum("ij,ij->j", r, r)
    bp = block_projections(x, e64, shape, nb) if nb else None
    return f, sq, bp


def _final_group(items: Sequence[Any], e64: np.ndarray, mean64: np.ndarray,
                 shape: tuple[int, int], nb: int, raw: bool, pf: Prefilter | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:  # fmt: skip
    """:func:`_final_block` over a group: stacked projections, summed squares, stacked blocks.

    ``raw``: the items are image chunks, normalised here in float64 (prefilter ``pf``);
    otherwise they are the normalised float64 rows.
    """
    fs: list[np.ndarray] = []
    bps: list[np.ndarray] = []
    sq = np.zeros(e64.shape[1])
    for it in items:
        if not raw:
            f, s, bp = _final_block(np.asarray(_rows(it)), e64, mean64, shape, nb)
        else:
            x = _normalize_block(np.asarray(it), shape, pf, np.float64)
            f, s, bp = _final_block(x, e64, mean64, shape, nb)
        fs.append(f)
        sq += s
        if bp is not None:
            bps.append(bp)
    return np.concatenate(fs), sq, (np.concatenate(bps) if nb else None)


#: Largest group of chunks one PCA task reads [bytes]; a Gram task holds two groups.
GROUP_BYTES = 128 << 20


def _groups(client: Any, items: list[Any], rows: Sequence[int], row_bytes: int,
            workers: int) -> list[list[int]]:  # fmt: skip
    """Chunk indices in groups, one task each: a worker's own chunks together.

    At least 4 groups per worker (balance), none over :data:`GROUP_BYTES`.  Chunks
    held in worker memory are grouped by the worker that holds them, so that a
    product task reads only its own worker's rows; shards (any worker reads any
    file) are grouped in order.
    """
    by_worker: dict[str, list[int]] = {}
    if items and not isinstance(items[0], str):
        who = client.who_has(items)
        for i, f in enumerate(items):
            w = sorted(who.get(f.key, ()))
            by_worker.setdefault(w[0] if w else "", []).append(i)
    else:
        by_worker[""] = list(range(len(items)))
    total = sum(rows) * row_bytes
    n_groups = max(4 * workers, math.ceil(total / GROUP_BYTES))
    groups: list[list[int]] = []
    for idx in by_worker.values():
        share = max(1, round(n_groups * len(idx) / len(items)))
        per = math.ceil(len(idx) / share)
        cap = max(1, GROUP_BYTES // max(1, row_bytes * max(rows)))
        per = max(1, min(per, cap))
        groups.extend(idx[s : s + per] for s in range(0, len(idx), per))
    return groups


class _Work:
    """Rows kept between passes: futures of in-memory chunks, or ``.npy`` shards under a folder."""

    def __init__(self, client: Any, work_dir: Path | None) -> None:
        self._client = client
        self._dir: Path | None = None
        if work_dir is not None:
            work_dir.mkdir(parents=True, exist_ok=True)
            self._dir = Path(tempfile.mkdtemp(prefix="pca-", dir=work_dir))
        self._held: list[Any] = []

    def path(self, stage: str, i: int) -> str | None:
        return None if self._dir is None else str(self._dir / f"{stage}-{i:06d}.npy")

    def keep(self, futures: list[Any]) -> list[Any]:
        """Wait for the futures; their results (arrays on the workers, or shard paths)."""
        from distributed import wait

        wait(futures)
        for f in futures:
            if f.status == "error":
                f.result()
        self._held.extend(futures)
        if self._dir is None:
            return futures
        return list(self._client.gather(futures))

    def drop(self, items: list[Any]) -> None:
        # released, not cancelled: cancelling would cancel what was computed from them too
        if self._dir is None:
            for f in items:
                f.release()
        else:
            for p in items:
                Path(p).unlink(missing_ok=True)

    def close(self) -> None:
        for f in self._held:
            f.release()  # the scheduler forgets (or stops) what nobody holds
        self._held.clear()
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)


def fit_chunked(
    client: Any,
    images: Any,
    axes: Sequence[Any],
    *,
    dims: int = 15,
    order: int = 2,
    density: int | Sequence[int] | None = None,
    prefilter: Prefilter | Mapping[str, Any] | None = None,
    metadata: Mapping[str, Any] | None = None,
    seed: int = 0,
    pca_method: PcaMethod = "auto",
    blocks: int = 8,
    threshold_factor: float = 0.5,
    box_tolerance: float = 0.25,
    work_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
) -> eigenspace.EigenspaceModel:
    """``eigenspace.fit`` on a Dask array of images, never holding the images in the driver.

    Parameters
    ----------
    client : distributed.Client
    images : dask.array.Array of shape (M, H, W), uint8 or float
        C order over the grid of ``axes``, chunked along the image axis only.
    axes, dims, order, density, prefilter, metadata, seed, pca_method, blocks, threshold_factor, box_tolerance
        As :func:`eigenspace.fit` (its defaults; ``pca_method`` "auto" picks the solver by M).
    work_dir : path, optional
        Keep the normalised rows between passes as ``.npy`` shards under this
        folder (removed afterwards) instead of in the workers' memory.
    progress : callable, optional
        ``progress(done, total)`` over the passes.
    cancel : threading.Event, optional
        Checked between passes; raises :class:`Cancelled`.

    Returns
    -------
    eigenspace.EigenspaceModel
        With the spacing-calibrated threshold, as ``eigenspace.fit``.
    """
    import dask

    if images.ndim != 3:
        raise EigenspaceError(f"images must have shape (M, H, W), got {images.shape}")
    if len(images.chunks[1]) != 1 or len(images.chunks[2]) != 1:
        raise EigenspaceError("images must be chunked along the image axis only")
    m, h, w = (int(s) for s in images.shape)
    n = h * w
    shape = (h, w)
    axes_t = validate_axes(axes, int(order))
    grid_shape = tuple(a.size for a in axes_t)
    if math.prod(grid_shape) != m:
        raise EigenspaceError(f"got {m} images but the axes {grid_shape} define another grid")
    k = check_dims(dims, m, n)
    pf = as_prefilter(prefilter)
    meta = json.loads(json.dumps(dict(metadata or {}), allow_nan=False))
    nb = int(blocks) if blocks >= 2 and min(shape) >= blocks else 0
    if pca_method not in ("auto", "gram", "randomized"):
        raise EigenspaceError(
            f"pca method must be 'auto', 'gram' or 'randomized', got {pca_method!r}"
        )
    solver = solver_for(m) if pca_method == "auto" else pca_method
    # the normalising pass, then gram: the Gram matrix, the eigenvectors; randomised: the mean,
    # P Omega, two products per power iteration, Y^T P; both end with the projections
    passes = 4 if solver == "gram" else 5 + 2 * POWER_ITERATIONS
    step = 0

    def _tick() -> None:
        nonlocal step
        if cancel is not None and cancel.is_set():
            raise Cancelled("learning cancelled during the eigenspace fit")
        step += 1
        if progress is not None:
            progress(step, passes)

    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    rows = [int(r) for r in images.chunks[0]]
    offs = np.concatenate([[0], np.cumsum(rows)])
    dtype = np.float64 if solver == "gram" else np.float32
    blocks_in = list(images.to_delayed()[:, 0, 0])
    work = _Work(client, Path(work_dir) if work_dir is not None else None)

    def _sum_on_workers(parts: list[Any]) -> np.ndarray:
        # partial sums added where they are, eight at a time, so the driver receives a few
        while len(parts) > 1:
            parts = [client.submit(_sum, *parts[i : i + 8]) for i in range(0, len(parts), 8)]
        return np.asarray(parts[0].result())

    try:
        # eq. (3), chunk-wise where each image chunk is; the rows stay there (or in shards)
        x_items = work.keep(
            client.compute(
                [dask.delayed(_normalize_store)(b, shape, pf, dtype, work.path("rows", i))
                 for i, b in enumerate(blocks_in)]
            )
        )  # fmt: skip
        _tick()
        groups = _groups(client, x_items, rows, n * np.dtype(dtype).itemsize, n_workers)
        col = _sum_on_workers([client.submit(_column_sum, [x_items[i] for i in g]) for g in groups])
        # the solvers' steps are eigenspace.pca's; only the products with P are chunk-wise here
        if solver == "gram":
            mean = col / m  # eq. (4): c
            mean_f = client.scatter(mean, broadcast=True)
            gram = np.empty((m, m))
            idx = [np.concatenate([np.arange(offs[i], offs[i + 1]) for i in g]) for g in groups]
            pairs = [(a, b) for a in range(len(groups)) for b in range(a, len(groups))]
            futs = [
                client.submit(
                    _gram_panel,
                    [x_items[i] for i in groups[a]],
                    None if a == b else [x_items[i] for i in groups[b]],
                    mean_f,
                )
                for a, b in pairs
            ]
            for (a, b), f in zip(pairs, futs, strict=True):
                blk = f.result()  # eq. (9): a panel of P^T P
                gram[np.ix_(idx[a], idx[b])] = blk
                if a != b:
                    gram[np.ix_(idx[b], idx[a])] = blk.T
                f.release()
            _tick()
            lam, vt = gram_eigenpairs(gram, k)
            total = float(np.trace(gram))
            del gram
            # eq. (10): e_k = lambda_k^-1/2 P e~_k, summed over chunks; P = X - 1 c^T
            vt_x = _sum_on_workers(
                [client.submit(_vt_times, [x_items[i] for i in g],
                               [vt[offs[i] : offs[i + 1]] for i in g]) for g in groups]
            )  # fmt: skip
            vecs = gram_eigenvectors(vt_x - np.outer(vt.sum(axis=0), mean), lam)
            _tick()
        else:
            mean = (col / m).astype(np.float32)
            mean_f = client.scatter(mean, broadcast=True)
            _tick()
            totals: list[float] = []

            def apply_p(a: np.ndarray) -> np.ndarray:
                a_f = client.scatter(a, broadcast=True)
                first = not totals  # the first product's pass also sums ||x_j - c||^2
                futs = [client.submit(_p_times, [x_items[i] for i in g], mean_f, a_f, first)
                        for g in groups]  # fmt: skip
                out = np.empty((m, a.shape[1]), np.float32)
                total = 0.0
                for g, f in zip(groups, futs, strict=True):
                    y, t = f.result()
                    total += t
                    r = 0
                    for i in g:
                        out[offs[i] : offs[i + 1]] = y[r : r + rows[i]]
                        r += rows[i]
                if first:
                    totals.append(total)
                return out

            def apply_pt(a: np.ndarray) -> np.ndarray:
                return _sum_on_workers(
                    [client.submit(_pt_times, [x_items[i] for i in g], mean_f,
                                   [a[offs[i] : offs[i + 1]] for i in g]) for g in groups]
                )  # fmt: skip

            lam, vecs = randomized_eigenpairs(
                apply_p, apply_pt, (m, n), k, seed, power_iters=POWER_ITERATIONS, step=_tick
            )
            total = totals[0]
        es = finish_eigenspace(mean, vecs, lam, total)  # spectrum check, sign convention
        mean, vecs, lam = es.mean, es.eigenvectors, es.eigenvalues
        e64 = vecs.astype(np.float64, copy=False)
        mean64 = np.asarray(mean).astype(np.float64)
        e_f, m_f = client.scatter([e64, mean64], broadcast=True)
        if solver == "gram":  # the float64 rows kept since the normalising pass
            finals = [client.submit(_final_group, [x_items[i] for i in g], e_f, m_f, shape, nb,
                                    False, None) for g in groups]  # fmt: skip
        else:  # the products used float32 rows; the projections, like eigenspace.fit's, float64
            work.drop(x_items)
            finals = client.compute(
                [dask.delayed(_final_group)([blocks_in[i] for i in g], e_f, m_f, shape, nb, True, pf)
                 for g in groups]
            )  # fmt: skip
        grid_points = np.empty((m, k))
        sq = np.zeros(n)
        block_points = np.empty((m, nb * nb, k)) if nb else None
        for g, f in zip(groups, finals, strict=True):
            fs, s_g, bps = f.result()
            sq += s_g
            r = 0
            for i in g:
                grid_points[offs[i] : offs[i + 1]] = fs[r : r + rows[i]]
                if block_points is not None:
                    block_points[offs[i] : offs[i + 1]] = bps[r : r + rows[i]]
                r += rows[i]
            f.release()
        _tick()
    finally:
        work.close()
    residual_rms = np.sqrt(sq / m)
    # the public constructor from a precomputed basis: the same checks, spacing-calibrated
    # threshold and manifold as eigenspace.fit after its own PCA
    return from_basis(
        axes=axes_t,
        image_shape=shape,
        mean=np.asarray(mean),
        eigenvectors=vecs,
        eigenvalues=lam,
        total_variance=es.total_variance,
        projections=grid_points,
        prefilter=pf,
        order=int(order),
        density=density,
        threshold_factor=threshold_factor,
        box_tolerance=float(box_tolerance),
        residual_rms=residual_rms,
        block_points=block_points,
        metadata=meta,
    )
