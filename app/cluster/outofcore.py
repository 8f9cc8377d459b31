"""The eigenspace fit out of core: PCA over a Dask array of images chunked along the image axis.

Each chunk (a block of consecutive learning images) is validated, prefiltered
and normalised to unit energy by ``eigenspace``'s own functions
(``as_image_stack``, ``normalize``: eq. 3), row by row the same arithmetic as
``eigenspace.fit``.  The solver follows ``eigenspace.pca``'s rule, so a model
fitted here equals the in-memory one to round-off:

* M < ``eigenspace.pca.RANDOMIZED_MIN_IMAGES`` (10^4): the exact Gram route of
  the paper (eq. 9-10), float64.  The M x M matrix P^T P is accumulated block
  by block on the workers, eigen-decomposed in the driver, and the eigenvectors
  e_k = lambda_k^-1/2 P e~_k are summed chunk-wise.
* M >= 10^4: the randomised range finder of ``eigenspace.pca`` (Halko,
  Martinsson & Tropp; same seed, same Omega, four power iterations, float32),
  streamed: every product with P (``P Omega``, ``P^T Y``, ``P Z``, ``Y^T P``) is
  a sum or a stack over chunks; only the thin M x (K + 10) and N x (K + 10)
  factors are orthonormalised in the driver.

The projections f_j (eq. 11), the per-pixel residual rms and the block
projections are computed chunk-wise from float64 rows in a last pass.

Memory (M images of N pixels, K eigenvectors, b x b blocks, c images per chunk):

* driver: Gram route 8 M^2 (the Gram matrix; 0.8 GB at M = 10^4) + 8 K N;
  randomised route 4 (M + 2 N)(K + 10) + 8 K N; both + 8 M K (1 + b^2) for the
  projections.  Independent of M N: 20,000 windows of 256 px (5.2 GB as float32)
  need about 0.2 GB here.
* workers: a few chunks of 8 c N bytes each while they work, plus the
  normalised rows kept between passes (the Gram route 8 M N, the randomised
  route 4 M N bytes over the whole cluster), in worker memory or, with a
  ``work_dir``, as ``.npy`` shards on disk read back for each pass.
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
from eigenspace.basis import from_basis
from eigenspace.errors import EigenspaceError
from eigenspace.learning import block_projections
from eigenspace.manifold import validate_axes
from eigenspace.normalize import Prefilter, as_image_stack, as_prefilter, normalize
from eigenspace.pca import (
    POWER_ITERATIONS,
    RANDOMIZED_MIN_IMAGES,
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


def _final_block(x: np.ndarray, e64: np.ndarray, mean64: np.ndarray, shape: tuple[int, int],
                 nb: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:  # fmt: skip
    f = x @ e64.T - e64 @ mean64  # eq. (11): f_j = E^T (i_hat_j - c)
    r = x - mean64 - f @ e64
    sq = np.einsum("ij,ij->j", r, r)
    bp = block_projections(x, e64, shape, nb) if nb else None
    return f, sq, bp


class _Work:
    """The normalised rows kept between passes: persisted on the workers or as .npy shards."""

    def __init__(self, client: Any, x: Any, work_dir: Path | None) -> None:
        import dask.array as da

        self._dir: Path | None = None
        if work_dir is None:
            self.array = client.persist(x)
        else:
            work_dir.mkdir(parents=True, exist_ok=True)
            self._dir = Path(tempfile.mkdtemp(prefix="pca-", dir=work_dir))
            da.to_npy_stack(self._dir, x, axis=0)
            self.array = da.from_npy_stack(self._dir, mmap_mode="r")

    def close(self, client: Any) -> None:
        if self._dir is None:
            client.cancel(self.array)
        else:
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
    axes, dims, order, density, prefilter, metadata, seed, blocks, threshold_factor, box_tolerance
        As :func:`eigenspace.fit` (its defaults).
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
    import dask.array as da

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
    solver = solver_for(m)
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

    flat = images.reshape(m, n)
    rows = flat.chunks[0]
    dtype = np.float64 if solver == "gram" else np.float32
    x = flat.map_blocks(_normalize_block, shape, pf, dtype, dtype=dtype)  # eq. (3)
    work = _Work(client, x, Path(work_dir) if work_dir is not None else None)
    try:
        xw = work.array
        _tick()
        # the solvers' steps are eigenspace.pca's; only the products with P are chunk-wise here
        if solver == "gram":
            mean = xw.mean(axis=0).compute()  # eq. (4): c
            p = xw - mean
            gram = (p @ p.T).compute()  # eq. (9): P^T P, M x M
            _tick()
            lam, vt = gram_eigenpairs(gram, k)
            total = float(np.trace(gram))
            del gram
            # eq. (10): e_k = lambda_k^-1/2 P e~_k
            vt_da = da.from_array(np.ascontiguousarray(vt.T), chunks=(k, rows))
            vecs = gram_eigenvectors((vt_da @ p).compute(), lam)
            _tick()
        else:
            mean = xw.mean(axis=0, dtype=np.float64).compute().astype(np.float32)
            _tick()
            p = xw - mean
            totals: list[float] = []

            def apply_p(a: np.ndarray) -> np.ndarray:
                if not totals:  # the first product's pass also sums ||x_j - c||^2
                    t, y0 = dask.compute(da.einsum("ij,ij->", p, p, dtype=np.float64), p @ a)
                    totals.append(float(t))
                    return np.asarray(y0)
                return np.asarray((p @ a).compute())

            def apply_pt(a: np.ndarray) -> np.ndarray:
                return np.asarray((p.T @ da.from_array(a, chunks=(rows, a.shape[1]))).compute())

            lam, vecs = randomized_eigenpairs(
                apply_p, apply_pt, (m, n), k, seed, power_iters=POWER_ITERATIONS, step=_tick
            )
            total = totals[0]
        es = finish_eigenspace(mean, vecs, lam, total)  # spectrum check, sign convention
        mean, vecs, lam = es.mean, es.eigenvectors, es.eigenvalues
        e64 = vecs.astype(np.float64, copy=False)
        mean64 = np.asarray(mean).astype(np.float64)
        if solver == "gram":
            x64 = xw
        else:
            x64 = flat.map_blocks(_normalize_block, shape, pf, np.float64, dtype=np.float64)
        parts = dask.compute(
            *[dask.delayed(_final_block)(c, e64, mean64, shape, nb) for c in x64.to_delayed()[:, 0]]
        )
        _tick()
    finally:
        work.close(client)
    grid_points = np.concatenate([f for f, _, _ in parts])
    residual_rms = np.sqrt(np.sum([sq for _, sq, _ in parts], axis=0) / m)
    block_points = np.concatenate([bp for _, _, bp in parts]) if nb else None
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
