"""Principal component analysis of the normalised image set (eq. 4-10).

Two solvers:

* ``"gram"`` — the implicit covariance method of the paper: eigen-decompose the
  M x M matrix P^T P (eq. 9) instead of the N x N covariance P P^T, and map its
  eigenvectors back to image space (eq. 10).  Exact, float64.  Memory: the
  centred image matrix (M x N float64, 8 M N bytes) plus the M x M Gram
  matrix; e.g. M = 4096 images of 128 x 128 take 0.5 GiB + 0.13 GiB.
* ``"randomized"`` — a randomised range finder with power iterations (Halko,
  Martinsson & Tropp 2011) in float32 on the same centred matrix, for
  M >= 10^4 images: memory 4 M N bytes plus M x (K + 10) workspace; e.g.
  M = 65 536 images of 128 x 128 take 4 GiB.  Accurate to ~1e-5 relative in
  the leading eigenvalues for the smooth spectra of displacement images.

``"auto"`` picks ``"gram"`` for M < 10^4, else ``"randomized"``.

Both solvers touch the centred images only through products with them, so
their steps are also public for a caller whose images are not one array
(an out-of-core PCA over chunks): :func:`check_dims`, :func:`gram_eigenpairs`
and :func:`gram_eigenvectors` (eq. 9-10), :func:`randomized_eigenpairs` (the
range finder over caller-supplied products) and :func:`finish_eigenspace`
(the spectrum check and the sign convention).  :func:`pca` is these steps on
an in-memory matrix, so such a caller gets the same eigenspace to round-off.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import EigenspaceError

PcaMethod = Literal["auto", "gram", "randomized"]
RANDOMIZED_MIN_IMAGES = 10_000
#: Power iterations and oversampling of the randomised solver.
POWER_ITERATIONS = 4
OVERSAMPLE = 10


@dataclass(frozen=True, eq=False)
class Eigenspace:
    """The result of :func:`pca`.

    Attributes
    ----------
    mean : ndarray of shape (N,)
        c, the average of the normalised images (eq. 4).
    eigenvectors : ndarray of shape (K, N)
        e_1..e_K as orthonormal rows, by decreasing eigenvalue.
    eigenvalues : ndarray of shape (K,)
        lambda_1 >= ... >= lambda_K of P^T P (eq. 9), no 1/M factor.
    total_variance : float
        trace(P^T P) = sum of all M eigenvalues; explained fractions use it.
    """

    mean: np.ndarray
    eigenvectors: np.ndarray
    eigenvalues: np.ndarray
    total_variance: float


def _fix_signs(vectors: np.ndarray) -> np.ndarray:
    """Make each row's largest-magnitude component positive (deterministic output)."""
    idx = np.argmax(np.abs(vectors), axis=1)
    signs = np.sign(vectors[np.arange(vectors.shape[0]), idx])
    signs[signs == 0] = 1.0
    return vectors * signs[:, np.newaxis]


def check_dims(dims: int, m: int, n: int) -> int:
    """K as an int, checked against M images of N pixels (1 <= K < M, K <= N).

    Raises
    ------
    EigenspaceError
    """
    if isinstance(dims, bool) or not isinstance(dims, int | np.integer):
        raise EigenspaceError(f"dims must be an integer, got {dims!r}")
    dims = int(dims)
    if dims < 1:
        raise EigenspaceError(f"dims must be >= 1, got {dims}")
    if dims >= m:
        raise EigenspaceError(
            f"dims = {dims} must be smaller than the number of images M = {m} "
            "(the centred image set has rank at most M - 1)"
        )
    if dims > n:
        raise EigenspaceError(f"dims = {dims} exceeds the number of pixels N = {n}")
    return dims


def pca(
    normalized: np.ndarray,
    dims: int,
    *,
    method: PcaMethod = "auto",
    seed: int = 0,
) -> Eigenspace:
    """Compute a K-dimensional eigenspace of unit-energy images.

    Parameters
    ----------
    normalized : ndarray of shape (M, N)
        One normalised image per row (eq. 3).
    dims : int
        K, the number of eigenvectors, 1 <= K < M.
    method : {"auto", "gram", "randomized"}
        Solver; see the module docstring for what fits in memory.
    seed : int
        Seed of the randomised solver.

    Returns
    -------
    Eigenspace
    """
    m, n = normalized.shape
    dims = check_dims(dims, m, n)
    if method == "auto":
        method = "randomized" if m >= RANDOMIZED_MIN_IMAGES else "gram"
    if method == "gram":
        return _pca_gram(normalized, dims)
    if method == "randomized":
        return _pca_randomized(normalized, dims, seed)
    raise EigenspaceError(f"pca method must be 'auto', 'gram' or 'randomized', got {method!r}")


def finish_eigenspace(
    mean: np.ndarray, vecs: np.ndarray, lam: np.ndarray, total: float
) -> Eigenspace:
    """The :class:`Eigenspace` of a solver's output: spectrum checked, signs fixed.

    Parameters
    ----------
    mean : ndarray of shape (N,)
    vecs : ndarray of shape (K, N)
        Orthonormal rows by decreasing eigenvalue (any sign).
    lam : ndarray of shape (K,)
        Their eigenvalues, non-increasing.
    total : float
        trace(P^T P).

    Raises
    ------
    EigenspaceError
        An eigenvalue below 1e-12 of the first (the set has fewer components than K).
    """
    lam1 = lam[0] if lam.size else 0.0
    tiny = lam <= max(lam1, 1e-300) * 1e-12
    if np.any(tiny):
        k = int(np.argmax(tiny))
        raise EigenspaceError(
            f"the image set has only {k} non-degenerate principal component(s); "
            f"dims = {lam.size} is too large (use dims <= {k})"
        )
    vecs = _fix_signs(vecs)
    return Eigenspace(
        mean=mean,
        eigenvectors=np.ascontiguousarray(vecs),
        eigenvalues=np.ascontiguousarray(lam, dtype=np.float64),
        total_variance=float(total),
    )


def gram_eigenpairs(gram: np.ndarray, dims: int) -> tuple[np.ndarray, np.ndarray]:
    """The K leading eigenpairs of the Gram matrix P^T P (eq. 9), largest first.

    Parameters
    ----------
    gram : ndarray of shape (M, M)
    dims : int
        K.

    Returns
    -------
    lam : ndarray of shape (K,)
    vt : ndarray of shape (M, K)
        The eigenvectors e~_k as columns.
    """
    from scipy.linalg import eigh

    m = gram.shape[0]
    lam, vt = eigh(gram, subset_by_index=[m - dims, m - 1])
    order = np.argsort(lam)[::-1]
    return lam[order], vt[:, order]


def gram_eigenvectors(vt_p: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Image-space eigenvectors from the Gram ones (eq. 10): e_k = lambda_k^-1/2 P e~_k.

    Parameters
    ----------
    vt_p : ndarray of shape (K, N)
        The rows e~_k^T P^T, i.e. ``vt.T @ p`` for the centred rows ``p`` (M, N).
    lam : ndarray of shape (K,)

    Returns
    -------
    ndarray of shape (K, N)
        Unit rows.
    """
    vecs = vt_p / np.sqrt(np.maximum(lam, 1e-300))[:, np.newaxis]
    # Re-normalise to wash out round-off for small eigenvalues.
    vecs /= np.linalg.norm(vecs, axis=1, keepdims=True)
    return vecs


def randomized_eigenpairs(
    apply_p: Callable[[np.ndarray], np.ndarray],
    apply_pt: Callable[[np.ndarray], np.ndarray],
    shape: tuple[int, int],
    dims: int,
    seed: int,
    *,
    power_iters: int = POWER_ITERATIONS,
    step: Callable[[], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The randomised range finder on P^T P's column space, through products with P.

    Y = P (P^T P)^q Omega, orthonormalised after every product; then the SVD of
    B = Y^T P.  Only the thin (M, K + 10) and (N, K + 10) factors are held here.

    Parameters
    ----------
    apply_p : callable
        ``apply_p(a)`` = P a for a of shape (N, l), float32: shape (M, l).
    apply_pt : callable
        ``apply_pt(a)`` = P^T a for a of shape (M, l): shape (N, l).
    shape : (M, N)
    dims : int
        K.
    seed : int
        Seed of Omega.
    power_iters : int
        q.
    step : callable, optional
        Called after each product (2 q + 2 of them).

    Returns
    -------
    lam : ndarray of shape (K,)
        Squared singular values, float64.
    vecs : ndarray of shape (K, N)
        float32 rows (any sign).
    """
    m, n = shape
    rng = np.random.default_rng(seed)
    ell = min(dims + OVERSAMPLE, m, n)

    def _done() -> None:
        if step is not None:
            step()

    omega = rng.standard_normal((n, ell)).astype(np.float32)
    y, _ = np.linalg.qr(apply_p(omega))
    _done()
    for _ in range(power_iters):
        z, _ = np.linalg.qr(apply_pt(y))
        _done()
        y, _ = np.linalg.qr(apply_p(z))
        _done()
    b = apply_pt(y).T  # B = Y^T P, ell x N
    _done()
    _, s, vt = np.linalg.svd(b.astype(np.float64), full_matrices=False)
    return s[:dims] ** 2, vt[:dims].astype(np.float32)


def _pca_gram(x: np.ndarray, dims: int) -> Eigenspace:
    x = np.asarray(x, dtype=np.float64)
    mean = x.mean(axis=0)  # eq. (4): c
    p = x - mean  # rows are i_hat_j - c, i.e. P^T in the paper's column convention
    gram = p @ p.T  # eq. (9): Q~ = P^T P, M x M
    lam, vt = gram_eigenpairs(gram, dims)
    # eq. (10), as rows: e_k = lambda^-1/2 e~_k^T P^T
    vecs = gram_eigenvectors(vt.T @ p, lam)
    return finish_eigenspace(mean, vecs, lam, float(np.trace(gram)))


def _pca_randomized(
    x: np.ndarray, dims: int, seed: int, power_iters: int = POWER_ITERATIONS
) -> Eigenspace:
    x32 = np.asarray(x, dtype=np.float32)
    mean = x32.mean(axis=0, dtype=np.float64).astype(np.float32)
    p = x32 - mean
    total = float(np.einsum("ij,ij->", p, p, dtype=np.float64))
    lam, vecs = randomized_eigenpairs(
        lambda a: p @ a, lambda a: p.T @ a, p.shape, dims, seed, power_iters=power_iters
    )
    return finish_eigenspace(mean, vecs, lam, total)
