"""Learning: :func:`fit` builds an :class:`~eigenspace.EigenspaceModel` from images.

eq. (3) normalisation, eq. (4-10) PCA, eq. (11) learning projections, the
per-pixel residual the robust projection standardises by, the block shares of
the robust block method, and the out-of-range threshold.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from . import stack_filter
from .errors import AxesError, EigenspaceError, ImageError
from .location import BOX_TOLERANCE_STEPS, block_index
from .manifold import validate_axes
from .model import EigenspaceModel
from .normalize import Prefilter, as_image_stack, as_prefilter, normalize
from .pca import PcaMethod, pca
from .registered import Registration, WindowFinder, reference_of, register_images
from .scattered import (
    InverseNetwork,
    PoseError,
    RbfManifold,
    scattered_threshold,
    validate_poses,
)

__all__ = ["block_projections", "calibrate_threshold", "default_density", "fit"]

#: Default dense resampling per axis, by number of degrees of freedom m
#: (paper: 251 x 251 for 2 DOF, 65^3 for 3 DOF).
DEFAULT_DENSITY = {1: 251, 2: 251, 3: 65, 4: 21}


def default_density(m: int) -> int:
    """Dense samples per axis used when ``density`` is not given (P ~ 2e5 at most)."""
    return DEFAULT_DENSITY.get(m, max(3, round(2e5 ** (1.0 / m))))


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
    axes: Sequence[Any] | None = None,
    *,
    poses: Any = None,
    dims: int = 15,
    order: int = 2,
    density: int | Sequence[int] | None = None,
    prefilter: Prefilter | Mapping[str, Any] | None = None,
    image_shape: tuple[int, int] | None = None,
    pca_method: PcaMethod = "auto",
    threshold: float | None = None,
    threshold_factor: float = 0.5,
    box_tolerance: float = BOX_TOLERANCE_STEPS,
    metadata: Mapping[str, Any] | None = None,
    seed: int = 0,
    blocks: int = 8,
    smoothing: float | None = None,
    timings: dict[str, float] | None = None,
    registration: Registration | None = None,
) -> EigenspaceModel:
    """Learn a parametric eigenspace from images taken over a grid or at scattered poses.

    Give exactly one of ``axes`` (a tensor grid; the manifold is a B-spline,
    eq. 12) or ``poses`` (any set of displacements; the manifold is a
    regularization network, :mod:`eigenspace.scattered`).

    Parameters
    ----------
    images : array_like of shape (M, H, W) or (M, N)
        uint8 or float; grid: in C order over the learning grid (the last axis
        varies fastest); scattered: one per row of ``poses``.
    axes : sequence of m strictly increasing 1-D arrays, optional
        Displacement samples per degree of freedom (caller's units), with
        M = prod(len(axis)).  m = 1..8 (defaults tuned for 1..4).
    poses : array_like of shape (M, m), optional
        Scattered displacements, m = 1..6, caller's units, any order, no
        duplicates (e.g. :func:`eigenspace.scattered.sobol_poses`).  The learned
        box is their bounding box.  ``order``, ``density`` and ``blocks`` do not
        apply (the robust locate uses its pixel method).  Memory and time of
        the networks: see :mod:`eigenspace.scattered` (M = 8192: ~170 MB and
        tens of seconds beyond the PCA).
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
        How far beyond the box (in learning steps) the optimum may lie and still be
        in range (see :data:`eigenspace.location.BOX_TOLERANCE_STEPS`).
    metadata : dict, optional
        JSON-serialisable data stored verbatim in the model file.
    seed : int
        Seed of the randomised PCA.
    blocks : int
        Also store the projections of b x b image blocks of every learning
        image (``block_points``, M x b^2 x K) for the occlusion-tolerant
        :func:`eigenspace.locate_robust`; 0 (or an image smaller than b) = none.
    smoothing : float, optional
        Scattered only: the forward network's ridge (:meth:`RbfManifold.fit`; None:
        its default, which nearly interpolates).  Over a small box the learning
        images' sensor noise is a fair part of their differences, and an
        interpolating network reproduces it: on the six-axis arm's fourth cascade
        stage (512 poses, +-0.4 mm, +-0.2 deg along x - ry) a ridge of 1 halves
        the held-out error.
    timings : dict, optional
        Scattered only: filled with the wall time [s] of each step, ``"normalize"``
        (eq. 3 with the prefilter), ``"pca"``, ``"project"`` (eq. 11 and the residual)
        and ``"manifold"`` (the forward and inverse networks); registered, also
        ``"register"``.
    registration : Registration, optional
        Scattered only: the window follows the object (:mod:`eigenspace.registered`).
        ``images`` are then larger than ``registration.window_px`` (the window plus a
        margin on each side), the poses include q = 0, and the model's
        :meth:`~EigenspaceModel.locate` takes images of that larger shape.  Registering
        costs ~5-7 ms per image on one core (:mod:`eigenspace.registration`).

    Returns
    -------
    EigenspaceModel

    Raises
    ------
    ImageError, AxesError, EigenspaceError
        With a message naming the problem.
    """
    if (axes is None) == (poses is None):
        raise EigenspaceError(
            "give exactly one of axes (a tensor grid) or poses= (an (M, m) array of scattered "
            "displacements)"
        )
    if poses is not None:
        return _fit_scattered(
            images,
            poses,
            dims=dims,
            prefilter=prefilter,
            image_shape=image_shape,
            pca_method=pca_method,
            threshold=threshold,
            threshold_factor=threshold_factor,
            box_tolerance=box_tolerance,
            metadata=metadata,
            seed=seed,
            smoothing=smoothing,
            timings=timings,
            registration=registration,
        )
    if registration is not None:
        raise EigenspaceError("a registered window needs scattered poses (poses=...), not a grid")
    if smoothing is not None:
        raise EigenspaceError("smoothing applies to scattered poses (poses=...), not a grid")
    assert axes is not None
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or not 1 <= order <= 5:
        raise EigenspaceError(f"order must be an integer between 1 and 5, got {order!r}")
    axes_t = validate_axes(axes, int(order))
    grid_shape = tuple(a.size for a in axes_t)
    m_expected = math.prod(grid_shape)
    arr = _image_array(images)
    if arr.ndim == 2 and image_shape is None and arr.shape[0] == m_expected:
        image_shape = (1, arr.shape[1])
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
        axes=axes_t,
        order=int(order),
        **_eigenspace_fields(es, pf, (stack.shape[1], stack.shape[2])),
        grid_points=grid_points,
        density=dens,
        threshold=threshold,
        threshold_factor=threshold_factor,
        box_tolerance=box_tolerance,
        metadata=meta,
        residual_rms=residual_rms,
        block_points=block_points,
    )


def _fit_scattered(
    images: Any,
    poses: Any,
    *,
    dims: int,
    prefilter: Prefilter | Mapping[str, Any] | None,
    image_shape: tuple[int, int] | None,
    pca_method: PcaMethod,
    threshold: float | None,
    threshold_factor: float,
    box_tolerance: float,
    metadata: Mapping[str, Any] | None,
    seed: int,
    smoothing: float | None = None,
    timings: dict[str, float] | None = None,
    registration: Registration | None = None,
) -> EigenspaceModel:
    """:func:`fit` with ``poses``: PCA, projections, then the networks."""
    clock = _Clock(timings)
    q = validate_poses(poses, dims if isinstance(dims, int | np.integer) else None)
    arr = _image_array(images)
    if arr.shape[0] != q.shape[0]:
        raise PoseError(
            f"got {arr.shape[0]} images but {q.shape[0]} poses; give one pose per image"
        )
    if arr.ndim == 2 and image_shape is None:
        image_shape = (1, arr.shape[1])
    pf = as_prefilter(prefilter)
    meta = _as_metadata(metadata)
    side: np.ndarray | None = None
    registered: dict[str, Any] = {}
    if registration is not None:
        arr, side, registered, pf = _registered(arr, q, registration, pf)
        clock.lap("register")
    n_pixels = math.prod(arr.shape[1:])
    if arr.shape[0] * n_pixels * 8 <= LEAN_BYTES:
        stack = as_image_stack(arr, image_shape)
        x = normalize(stack, pf)  # eq. (3)
        hw = (stack.shape[1], stack.shape[2])
    else:
        # large sets (8192 images of 256 x 256 are 4 GiB in float64, and each full-size
        # temporary another 4): validate and normalise in chunks into one float32 matrix,
        # and let the randomised float32 PCA work on it
        x, hw = _normalized_float32(arr, image_shape, pf)
        if pca_method == "auto":
            pca_method = "randomized"
    if smoothing is not None and not (math.isfinite(smoothing) and smoothing > 0):
        raise EigenspaceError(f"smoothing must be a positive number, got {smoothing!r}")
    clock.lap("normalize")
    es = pca(x, dims, method=pca_method, seed=seed)
    clock.lap("pca")
    if x.dtype == np.float32:  # a large set: eq. (11) and the residual in one float32 pass
        points, residual_rms = stack_filter.project_and_residual(x, es.eigenvectors, es.mean)
    else:
        e64 = es.eigenvectors.astype(np.float64, copy=False)
        points = _project_rows(x, e64, es.mean)  # eq. (11)
        residual_rms = _residual_rms(x, es.mean, e64, points)
    del x
    if side is not None:  # the warp's parameters after the K coordinates (eigenspace.registered)
        points = np.hstack([points, registration.weight * side])  # type: ignore[union-attr]
    clock.lap("project")
    # the networks here rather than in the model's constructor: the same arrays, timed apart
    manifold = (RbfManifold.fit(q, points) if smoothing is None
                else RbfManifold.fit(q, points, smoothing=float(smoothing)))  # fmt: skip
    networks = {**manifold.arrays(), **InverseNetwork.fit(points, q).arrays()}
    clock.lap("manifold")
    return _assemble_scattered(
        networks=networks,
        poses=q,
        **_eigenspace_fields(es, pf, hw),
        grid_points=points,
        threshold=threshold,
        threshold_factor=threshold_factor,
        box_tolerance=box_tolerance,
        metadata=meta,
        residual_rms=residual_rms,
        **registered,
    )


def _registered(
    arr: np.ndarray, q: np.ndarray, registration: Registration, pf: Prefilter | None
) -> tuple[np.ndarray, np.ndarray, dict[str, Any], Prefilter | None]:
    """The learning windows through their warps, the warps' parameters, the model's
    registration fields (the reference: the centred window of the image at q = 0), and
    the prefilter of the windows (none when the registration blurred them)."""
    if arr.ndim != 3:
        raise ImageError(f"a registered window needs (M, H, W) images, got shape {arr.shape}")
    outer = (int(arr.shape[1]), int(arr.shape[2]))
    reg = registration.resolved(None if pf is None else pf.sigma_px, outer)
    # image by image (the finder validates each): 8192 images of 384 x 384 in float64
    # would be 9.7 GB at once
    ref = reference_of(arr, q, reg.window_px, int(reg.subsample or 1))
    windows, side = register_images(WindowFinder(reg, ref, outer), arr)
    fields = {"registration": {**reg.to_dict(), "outer_shape": list(outer)}, "reference": ref}
    return windows, side, fields, (pf if reg.subsample == 1 else None)


class _Clock:
    """Wall time of consecutive steps into ``timings`` (nothing when it is None)."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.timings is not None:
            now = time.perf_counter()
            self.timings[name] = self.timings.get(name, 0.0) + now - self.t
            self.t = now


#: Above this size of the normalised set in float64 [bytes], scattered learning works
#: in chunks and float32 (see :func:`_fit_scattered`).
LEAN_BYTES = 1 << 30


def _normalized_float32(
    arr: np.ndarray, image_shape: tuple[int, int] | None, pf: Prefilter | None, chunk: int = 256
) -> tuple[np.ndarray, tuple[int, int]]:
    """eq. (3) chunk by chunk into an (M, N) float32 matrix; the window (H, W)."""
    if stack_filter.supported(arr, pf) and image_shape in (None, arr.shape[1:]):
        # camera images: the batched float32 blur, a quarter of the cost
        out = np.empty((arr.shape[0], arr.shape[1] * arr.shape[2]), dtype=np.float32)
        for s in range(0, arr.shape[0], chunk):
            out[s : s + chunk] = stack_filter.normalize_uint8_stack(arr[s : s + chunk], pf)
        return out, (arr.shape[1], arr.shape[2])
    x: np.ndarray | None = None
    hw = (0, 0)
    for s in range(0, arr.shape[0], chunk):
        part = as_image_stack(arr[s : s + chunk], image_shape)
        xs = normalize(part, pf)
        if x is None:
            hw = (part.shape[1], part.shape[2])
            x = np.empty((arr.shape[0], xs.shape[1]), dtype=np.float32)
        x[s : s + chunk] = xs
    assert x is not None
    return x, hw


def _project_rows(
    x: np.ndarray, e64: np.ndarray, mean: np.ndarray, chunk: int = 1024
) -> np.ndarray:
    """f_j = E (x_j - c) (eq. 11) for every row, in chunks (no (M, N) float64 temporary)."""
    mean_proj = e64 @ mean.astype(np.float64)
    out = np.empty((x.shape[0], e64.shape[0]))
    for s in range(0, x.shape[0], chunk):
        out[s : s + chunk] = x[s : s + chunk].astype(np.float64) @ e64.T - mean_proj
    return out


def _image_array(images: Any) -> np.ndarray:
    """``images`` as an array of shape (M, H, W) or (M, N), else :class:`ImageError`."""
    arr = np.asarray(images)
    if arr.ndim not in (2, 3):
        raise ImageError(
            f"images must have shape (M, H, W) or (M, N), got an array of shape {arr.shape}"
        )
    return arr


def _eigenspace_fields(es: Any, pf: Prefilter | None, hw: tuple[int, int]) -> dict[str, Any]:
    """The model fields of the PCA result ``es``, the prefilter and the window (H, W)."""
    return {
        "image_shape": (int(hw[0]), int(hw[1])),
        "prefilter": pf,
        "mean": es.mean,
        "eigenvectors": es.eigenvectors,
        "eigenvalues": es.eigenvalues,
        "total_variance": es.total_variance,
    }


def _check_threshold(
    threshold: float | None, threshold_factor: float, box_tolerance: float
) -> None:
    if threshold is None:
        if not (np.isfinite(threshold_factor) and threshold_factor > 0):
            raise EigenspaceError(f"threshold_factor must be > 0, got {threshold_factor!r}")
    elif not (np.isfinite(threshold) and threshold > 0):
        raise EigenspaceError(f"threshold must be a finite number > 0, got {threshold!r}")
    if not (np.isfinite(box_tolerance) and box_tolerance >= 0):
        raise EigenspaceError(f"box_tolerance must be >= 0, got {box_tolerance!r}")


def _assemble_scattered(
    *,
    poses: np.ndarray,
    grid_points: np.ndarray,
    threshold: float | None,
    threshold_factor: float,
    box_tolerance: float,
    **fields: Any,
) -> EigenspaceModel:
    """The threshold (calibrated on the scattered samples or given), then the model."""
    _check_threshold(threshold, threshold_factor, box_tolerance)
    if threshold is None:
        thr = scattered_threshold(poses, grid_points, threshold_factor)
        source = (
            f"calibrated: {threshold_factor:g} x median distance to the nearest learning sample"
        )
    else:
        thr, source = float(threshold), "override"
    return EigenspaceModel(
        axes=None,
        poses=poses,
        grid_points=grid_points,
        order=2,
        density=(),
        threshold=thr,
        threshold_source=source,
        box_tolerance=float(box_tolerance),
        **fields,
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
    _check_threshold(threshold, threshold_factor, box_tolerance)
    if threshold is None:
        grid_shape = tuple(a.size for a in axes)
        thr = calibrate_threshold(grid_points, grid_shape, threshold_factor)
        source = (
            f"calibrated: {threshold_factor:g} x min over axes of median adjacent-sample distance"
        )
    else:
        thr, source = float(threshold), "override"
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
