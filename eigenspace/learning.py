"""Learning: :func:`fit` builds an :class:`~eigenspace.EigenspaceModel` from images.

eq. (3) normalisation, eq. (4-10) PCA, eq. (11) learning projections, the
per-pixel residual the robust projection standardises by, the block shares of
the robust block method, and the out-of-range threshold.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import AxesError, EigenspaceError, ImageError
from .location import block_index
from .manifold import validate_axes
from .model import EigenspaceModel, default_density
from .normalize import Prefilter, as_image_stack, as_prefilter, normalize
from .pca import PcaMethod, pca

__all__ = ["block_projections", "calibrate_threshold", "fit", "from_basis"]


def _as_density(density: int | Sequence[int] | None, m: int) -> tuple[int, ...]:
    if density is None:
        return (default_density(m),) * m
    if isinstance(density, int | np.integer):
        dens = (int(density),) * m
    else:
        dens = tuple(int(d) for d in density)
    if len(dens) != m:
        raise EigenspaceError(f"density needs one value per axis ({m}), got {len(dens)}")
    if any(d < 2 for d in dens):
        raise EigenspaceError(f"density must be >= 2 per axis, got {dens}")
    if math.prod(dens) > 5_000_000:
        raise EigenspaceError(
            f"density {dens} gives {math.prod(dens)} dense points; keep it below 5e6"
        )
    return dens


def _residual_rms(
    x: np.ndarray, mean: np.ndarray, e: np.ndarray, f: np.ndarray, chunk: int = 256
) -> np.ndarray:
    """Per-pixel rms over the images of x - (c + E^T f) (eq. 10 truncated), shape (N,).

    Computed in chunks of rows, so there is no (M, N) temporary.
    """
    acc = np.zeros(x.shape[1])
    c = mean.astype(np.float64)
    for s in range(0, x.shape[0], chunk):
        r = x[s : s + chunk] - c - f[s : s + chunk] @ e
        acc += np.einsum("ij,ij->j", r, r)
    return np.sqrt(acc / x.shape[0])


def block_projections(
    x: np.ndarray, e: np.ndarray, image_shape: tuple[int, int], nb: int
) -> np.ndarray:
    """Per-block share of eq. (14)'s E x: P[j, b] = E[:, block b] x_j[block b], (M, nb^2, K).

    Summing over blocks gives E x_j (the projection before subtracting E c).
    """
    idx = block_index(image_shape, nb)
    out = np.empty((x.shape[0], nb * nb, e.shape[0]))
    for b in range(nb * nb):
        sel = idx == b
        out[:, b, :] = x[:, sel] @ e[:, sel].T
    return out


def calibrate_threshold(
    grid_points: np.ndarray, grid_shape: tuple[int, ...], factor: float
) -> float:
    """Out-of-range threshold on d from the learning projections.

    For every axis, take the median distance in eigenspace between learning
    projections that are neighbours along that axis; keep the smallest of
    these medians, s (the eigenspace length of one learning step along the
    axis the appearance is least sensitive to).  The threshold is
    ``factor * s`` (default factor 0.5: half a learning step).

    Why: an image inside the learned box lies on the interpolated manifold up
    to interpolation error and noise, far below half a step (a nearest-sample
    lookup without interpolation would already be within about half a step),
    while an image of another scene, or displaced well beyond the box, is
    farther than half a step from every manifold point.
    """
    f = grid_points.reshape(*grid_shape, -1)
    medians = []
    for a in range(len(grid_shape)):
        diff = np.diff(f, axis=a)
        medians.append(float(np.median(np.linalg.norm(diff, axis=-1))))
    return float(factor * min(medians))


def fit(
    images: Any,
    axes: Sequence[Any],
    *,
    dims: int = 15,
    order: int = 2,
    density: int | Sequence[int] | None = None,
    prefilter: Prefilter | Mapping[str, Any] | None = None,
    image_shape: tuple[int, int] | None = None,
    pca_method: PcaMethod = "auto",
    threshold: float | None = None,
    threshold_factor: float = 0.5,
    box_tolerance: float = 0.25,
    metadata: Mapping[str, Any] | None = None,
    seed: int = 0,
    blocks: int = 8,
) -> EigenspaceModel:
    """Learn a parametric eigenspace from images taken over a grid of displacements.

    Parameters
    ----------
    images : array_like of shape (M, H, W) or (M, N)
        uint8 or float, in C order over the learning grid (the last axis varies fastest).
    axes : sequence of m strictly increasing 1-D arrays
        Displacement samples per degree of freedom (caller's units), with
        M = prod(len(axis)).  m = 1..8 (defaults tuned for 1..4).
    dims : int
        K, eigenspace dimension, 1 <= K < M.
    order : int
        B-spline degree of the manifold (2: quadratic, as in the paper).
    density : int or sequence of int, optional
        Dense resampling per axis; default 251 (m <= 2), 65 (m = 3), 21 (m = 4).
    prefilter : Prefilter or dict, optional
        Applied identically at learning and locate time; stored in the model.
    image_shape : (H, W), optional
        Needed only for flattened (M, N) input; default (1, N).
    pca_method : {"auto", "gram", "randomized"}
        See :mod:`eigenspace.pca`.  Memory: ``fit`` holds the normalised images
        as float64 (8 M N bytes) plus the solver's centred copy (8 M N for
        "gram", 4 M N for "randomized", chosen automatically for M >= 10^4);
        e.g. 10^4 images of 128 x 128 need about 2 GiB, 10^5 about 20 GiB.
    threshold : float, optional
        Out-of-range threshold on d; default calibrated by :func:`calibrate_threshold`.
    threshold_factor : float
        Factor of the calibration (half a learning step by default).
    box_tolerance : float
        How far beyond the box (in learning steps) the optimum may lie and still be in range.
    metadata : dict, optional
        JSON-serialisable data stored verbatim in the model file.
    seed : int
        Seed of the randomised PCA.
    blocks : int
        Also store the projections of b x b image blocks of every learning
        image (``block_points``, M x b^2 x K) for the occlusion-tolerant
        :func:`eigenspace.locate_robust`; 0 (or an image smaller than b) = none.

    Returns
    -------
    EigenspaceModel

    Raises
    ------
    ImageError, AxesError, EigenspaceError
        With a message naming the problem.
    """
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or not 1 <= order <= 5:
        raise EigenspaceError(f"order must be an integer between 1 and 5, got {order!r}")
    axes_t = validate_axes(axes, int(order))
    grid_shape = tuple(a.size for a in axes_t)
    m_expected = math.prod(grid_shape)
    arr = np.asarray(images)
    if arr.ndim == 2 and image_shape is None and arr.shape[0] == m_expected:
        image_shape = (1, arr.shape[1])
    if arr.ndim not in (2, 3):
        raise ImageError(
            f"images must have shape (M, H, W) or (M, N), got an array of shape {arr.shape}"
        )
    if arr.shape[0] != m_expected:
        raise AxesError(
            f"got {arr.shape[0]} images but the axes {grid_shape} define a grid of {m_expected}; "
            "images must be in C order over the grid, one per grid point"
        )
    stack = as_image_stack(arr, image_shape)
    pf = as_prefilter(prefilter)
    meta = _as_metadata(metadata)
    dens = _as_density(density, len(axes_t))
    x = normalize(stack, pf)  # eq. (3)
    es = pca(x, dims, method=pca_method, seed=seed)  # pca validates dims (an integer)
    # eq. (11): f_j = E^T (i_hat_j - c)
    e64 = es.eigenvectors.astype(np.float64, copy=False)
    grid_points = x @ e64.T - e64 @ es.mean.astype(np.float64)  # no (M, N) temporary
    residual_rms = _residual_rms(x, es.mean, e64, grid_points)
    if isinstance(blocks, bool) or not isinstance(blocks, int | np.integer) or blocks < 0:
        raise EigenspaceError(f"blocks must be an integer >= 0, got {blocks!r}")
    nb = int(blocks)
    block_points = (
        block_projections(x, e64, stack.shape[1:], nb)
        if nb >= 2 and min(stack.shape[1:]) >= nb
        else None
    )
    return _assemble(
        image_shape=(stack.shape[1], stack.shape[2]),
        axes=axes_t,
        order=int(order),
        prefilter=pf,
        mean=es.mean,
        eigenvectors=es.eigenvectors,
        eigenvalues=es.eigenvalues,
        total_variance=es.total_variance,
        grid_points=grid_points,
        density=dens,
        threshold=threshold,
        threshold_factor=threshold_factor,
        box_tolerance=box_tolerance,
        metadata=meta,
        residual_rms=residual_rms,
        block_points=block_points,
    )


def _assemble(
    *,
    axes: tuple[np.ndarray, ...],
    grid_points: np.ndarray,
    threshold: float | None,
    threshold_factor: float,
    box_tolerance: float,
    **fields: Any,
) -> EigenspaceModel:
    """The threshold (calibrated or given), the box tolerance, then the model."""
    grid_shape = tuple(a.size for a in axes)
    if threshold is None:
        if not (np.isfinite(threshold_factor) and threshold_factor > 0):
            raise EigenspaceError(f"threshold_factor must be > 0, got {threshold_factor!r}")
        thr = calibrate_threshold(grid_points, grid_shape, threshold_factor)
        source = (
            f"calibrated: {threshold_factor:g} x min over axes of median adjacent-sample distance"
        )
    else:
        if not (np.isfinite(threshold) and threshold > 0):
            raise EigenspaceError(f"threshold must be a finite number > 0, got {threshold!r}")
        thr, source = float(threshold), "override"
    if not (np.isfinite(box_tolerance) and box_tolerance >= 0):
        raise EigenspaceError(f"box_tolerance must be >= 0, got {box_tolerance!r}")
    return EigenspaceModel(
        axes=axes,
        grid_points=grid_points,
        threshold=thr,
        threshold_source=source,
        box_tolerance=float(box_tolerance),
        **fields,
    )


def _as_metadata(metadata: Mapping[str, Any] | None) -> dict[str, Any]:
    try:
        out: dict[str, Any] = json.loads(json.dumps(dict(metadata or {}), allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise EigenspaceError(f"metadata must be a JSON-serialisable dict: {exc}") from None
    return out


def _finite_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "fiu":
        raise EigenspaceError(f"{name} must be a numeric array, got dtype {a.dtype}")
    if a.shape != shape:
        raise EigenspaceError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise EigenspaceError(f"{name} contains NaN or inf")
    return a


def from_basis(
    *,
    axes: Sequence[Any],
    image_shape: tuple[int, int],
    mean: Any,
    eigenvectors: Any,
    eigenvalues: Any,
    total_variance: float,
    projections: Any,
    prefilter: Prefilter | Mapping[str, Any] | None = None,
    order: int = 2,
    density: int | Sequence[int] | None = None,
    threshold: float | None = None,
    threshold_factor: float = 0.5,
    box_tolerance: float = 0.25,
    residual_rms: Any = None,
    block_points: Any = None,
    metadata: Mapping[str, Any] | None = None,
) -> EigenspaceModel:
    """Build a model from an eigenspace computed elsewhere (e.g. an out-of-core PCA).

    :func:`fit` is this function after its own PCA.  The caller computes, over
    the M learning images normalised exactly as the model will normalise
    images at locate time (``x = eigenspace.normalize.normalize(stack,
    prefilter)``: the prefilter, then unit energy, eq. 3; it works on any
    chunk of images), the mean c, the K leading eigenvectors of the centred
    set, and the projections f_j = E (x_j - c) (eq. 11).

    Parameters
    ----------
    axes : sequence of m strictly increasing 1-D arrays
        The learning grid (caller's units); M = prod(len(axis)), the
        projections in C order over it (the last axis varies fastest).
    image_shape : (H, W)
        Window size; N = H * W.
    mean : array_like of shape (N,)
        c (eq. 4) of the normalised images.
    eigenvectors : array_like of shape (K, N)
        Orthonormal rows, float64 or float32 (kept as given).
    eigenvalues : array_like of shape (K,)
        Non-increasing, >= 0: the eigenvalues of the centred set's scatter
        matrix, sum_j (x_j - c)(x_j - c)^T (not divided by M).
    total_variance : float
        sum_j ||x_j - c||^2 (>= the sum of the eigenvalues): explained
        variance fractions and the residual the robust projection expects
        derive from it.
    projections : array_like of shape (M, K)
        f_j = E (x_j - c), the learning projections.
    prefilter : Prefilter or dict, optional
        The prefilter that was applied before normalisation (stored in the model).
    order, density, threshold, threshold_factor, box_tolerance, metadata
        As :func:`fit`.
    residual_rms : array_like of shape (N,), optional
        Per pixel, the rms over the learning images of x_j - (c + E^T f_j);
        without it :func:`eigenspace.locate_robust` assumes a uniform residual.
    block_points : array_like of shape (M, b*b, K), optional
        Block shares for the robust block method (see :func:`block_projections`).

    Returns
    -------
    EigenspaceModel
        Locates exactly as a model from :func:`fit` on the same eigenspace.

    Raises
    ------
    EigenspaceError, AxesError
        A shape, a non-finite value, eigenvectors that are not orthonormal
        (to 1e-3), eigenvalues that increase or are negative.
    """
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or not 1 <= order <= 5:
        raise EigenspaceError(f"order must be an integer between 1 and 5, got {order!r}")
    axes_t = validate_axes(axes, int(order))
    grid_shape = tuple(a.size for a in axes_t)
    m_images = math.prod(grid_shape)
    try:
        h, w = (int(v) for v in image_shape)
    except (TypeError, ValueError):
        raise EigenspaceError(f"image_shape must be (H, W), got {image_shape!r}") from None
    if h < 1 or w < 1:
        raise EigenspaceError(f"image_shape must be positive, got {image_shape!r}")
    n = h * w
    ev = np.asarray(eigenvectors)
    if ev.ndim != 2 or ev.shape[1] != n:
        raise EigenspaceError(f"eigenvectors must have shape (K, {n}), got {ev.shape}")
    k = ev.shape[0]
    if not 1 <= k < m_images:
        raise EigenspaceError(f"need 1 <= K < M = {m_images} eigenvectors, got K = {k}")
    ev = _finite_array("eigenvectors", ev, (k, n))
    if ev.dtype not in (np.float32, np.float64):
        ev = ev.astype(np.float64)
    gram = ev.astype(np.float64) @ ev.astype(np.float64).T
    if not np.allclose(gram, np.eye(k), atol=1e-3, rtol=0.0):
        raise EigenspaceError(
            "eigenvectors must be orthonormal rows (E E^T = I to 1e-3); "
            f"largest deviation {float(np.max(np.abs(gram - np.eye(k)))):.3g}"
        )
    mean_a = _finite_array("mean", mean, (n,)).astype(np.float64)
    lam = _finite_array("eigenvalues", eigenvalues, (k,)).astype(np.float64)
    if np.any(lam < 0) or np.any(np.diff(lam) > 1e-9 * max(float(lam[0]), 1e-300)):
        raise EigenspaceError("eigenvalues must be >= 0 and non-increasing")
    if not (math.isfinite(total_variance) and total_variance >= float(lam.sum()) * (1 - 1e-6)):
        raise EigenspaceError(
            f"total_variance ({total_variance!r}) must be finite and >= the sum of the "
            f"eigenvalues ({float(lam.sum()):.6g})"
        )
    proj = np.asarray(projections)
    if proj.ndim != 2 or proj.shape[0] != m_images:
        raise AxesError(
            f"projections must have shape (M, K) = ({m_images}, {k}) for the grid "
            f"{grid_shape}, got {proj.shape}"
        )
    proj = _finite_array("projections", proj, (m_images, k)).astype(np.float64)
    rr = None if residual_rms is None else _finite_array("residual_rms", residual_rms, (n,))
    bp = None if block_points is None else np.asarray(block_points)
    return _assemble(
        image_shape=(h, w),
        axes=axes_t,
        order=int(order),
        prefilter=as_prefilter(prefilter),
        mean=mean_a,
        eigenvectors=ev,
        eigenvalues=lam,
        total_variance=float(total_variance),
        grid_points=proj,
        density=_as_density(density, len(axes_t)),
        threshold=threshold,
        threshold_factor=threshold_factor,
        box_tolerance=box_tolerance,
        metadata=_as_metadata(metadata),
        residual_rms=rr,
        block_points=bp,
    )
