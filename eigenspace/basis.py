"""A model from an eigenspace computed elsewhere: :func:`from_basis` (e.g. an out-of-core PCA)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import AxesError, EigenspaceError
from .learning import _as_density, _as_metadata, _assemble, _assemble_scattered
from .location import BOX_TOLERANCE_STEPS
from .manifold import validate_axes
from .model import EigenspaceModel
from .normalize import Prefilter, as_prefilter
from .scattered import validate_poses

__all__ = ["from_basis"]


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
    axes: Sequence[Any] | None = None,
    poses: Any = None,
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
    box_tolerance: float = BOX_TOLERANCE_STEPS,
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
    axes : sequence of m strictly increasing 1-D arrays, optional
        The learning grid (caller's units); M = prod(len(axis)), the
        projections in C order over it (the last axis varies fastest).
    poses : array_like of shape (M, m), optional
        Instead of ``axes``: scattered displacements, one per projection (as
        :func:`fit`'s ``poses``).  Exactly one of ``axes`` and ``poses``.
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
    if (axes is None) == (poses is None):
        raise EigenspaceError("give exactly one of axes (a tensor grid) or poses (scattered)")
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or not 1 <= order <= 5:
        raise EigenspaceError(f"order must be an integer between 1 and 5, got {order!r}")
    if poses is not None:
        q = validate_poses(poses)
        axes_t: tuple[np.ndarray, ...] = ()
        grid_shape: tuple[int, ...] = (q.shape[0],)
    else:
        axes_t = validate_axes(axes if axes is not None else (), int(order))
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
    if poses is not None:
        if bp is not None:
            raise EigenspaceError("block_points need a grid model (axes), not poses")
        return _assemble_scattered(
            image_shape=(h, w),
            poses=q,
            prefilter=as_prefilter(prefilter),
            mean=mean_a,
            eigenvectors=ev,
            eigenvalues=lam,
            total_variance=float(total_variance),
            grid_points=proj,
            threshold=threshold,
            threshold_factor=threshold_factor,
            box_tolerance=box_tolerance,
            metadata=_as_metadata(metadata),
            residual_rms=rr,
        )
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
