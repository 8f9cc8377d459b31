"""The manifold over scattered samples: regularization networks forward and inverse.

The paper interpolates the learning projections f_j over a tensor grid of
displacements (eq. 12); a grid of n samples per axis costs n^m images, 1.8
million for 11 per axis in 6 DOF.  Here the displacements q_j (M, m) are
anywhere in the box (e.g. :func:`sobol_poses`) and f(q) is a radial-basis
network in the sense of Poggio and Girosi (1990), the paper's own suggestion:

    f(q) = sum_c w_c phi(||u - u_c||) + a_0 + A u,   u = ((q - offset) @ axes) / scale,

with the polyharmonic kernel phi(r) = r^3 (valid in every dimension,
scale-free, C^2, so its gradient is analytic and continuous) on coordinates
scaled to the box [-1, 1]^m, and a linear polynomial.  ``axes`` is the identity
for a box whose sides are the DOFs; for a pose cloud whose DOFs are correlated
(a box along other directions, e.g. a cascade stage shaped by the previous
stage's error, which lies along x - ry and y - rx on the six-axis arm) it
whitens the cloud (:func:`pose_frame`), so that the kernel sees a box of the
same extent in every direction instead of a thin slab along a diagonal.
Centres u_c:

* M <= ``max_centers``: every sample, the network interpolates the f_j (a
  small smoothing ``smoothing`` on the diagonal keeps the system regular);
* M > ``max_centers``: ``max_centers`` centres spread by farthest-point
  sampling (starting at q = 0), weights by regularised least squares over all
  M samples (a generalized RBF network, fewer centres than examples).

:meth:`RbfManifold.jet` gives f(q) and df/dq at any q, so the continuous
refinement of :mod:`eigenspace.search` (Gauss-Newton / Levenberg-Marquardt
with analytic gradients) runs on it unchanged.

The paper's alternative to a search is the inverse map: :class:`InverseNetwork`
is a Gaussian regularization network trained on (f_j -> q_j) that gives the
starting point of the refinement in one evaluation, without a dense index.

Memory and cost (C = min(M, max_centers) centres, K = dims, m DOF):

* fit: interpolation (C = M) solves one (M + m + 1)^2 system, 8 M^2 bytes and
  ~M^3 / 3 flops (M = 2048: 34 MB, ~3e9 flops, about a second); regression
  (C < M) a least-squares problem of (M + C) x C, 8 (M + C) C bytes and
  ~2 (M + C) C^2 flops (M = 8192, C = 2048: 170 MB, ~9e10 flops, tens of
  seconds on 2 cores).  M = 10^5 fits in about 2 GB with C = 2048; the
  time grows linearly in M beyond C, and cubically in C.
* locate: one evaluation is O(C (m + K)) (jet: O(C m K)), independent of M
  beyond C; the KD-tree start is O(log M) over the M learning projections.
* m enters only through the sample count needed: the density of samples
  per axis is M^(1/m) (8192 samples: 90 per axis in 2 DOF, 4.5 in 6 DOF),
  and the interpolation error falls with the fill distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from .errors import EigenspaceError

__all__ = [
    "InverseNetwork",
    "PoseError",
    "RbfManifold",
    "farthest_points",
    "pose_frame",
    "sobol_poses",
    "validate_poses",
]

#: Centres of the forward network at most (beyond: regression, see the module docstring).
MAX_CENTERS = 2048
#: Centres of the inverse network at most.
MAX_INVERSE_CENTERS = 1024


class PoseError(EigenspaceError):
    """A scattered pose array is unusable: shape, NaN, duplicates, too few samples."""


def validate_poses(poses: object, dims: int | None = None) -> np.ndarray:
    """Check scattered learning displacements and return them as float64 (M, m).

    Raises
    ------
    PoseError
        Not a 2-D numeric array with 1..6 columns, NaN or inf, duplicate rows,
        a DOF that does not vary, or fewer samples than the network needs
        (m + 2, and more than ``dims`` so that K < M).
    """
    try:
        q = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PoseError(f"poses must be a numeric (M, m) array: {exc}") from None
    if q.ndim == 1:
        raise PoseError(
            f"poses must have shape (M, m) (one row per image, one column per DOF), got {q.shape}; "
            "for one DOF use poses[:, None]"
        )
    if q.ndim != 2 or not 1 <= q.shape[1] <= 6:
        raise PoseError(f"poses must have shape (M, m) with m = 1..6 DOF, got {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.flatnonzero(~np.all(np.isfinite(q), axis=1))
        raise PoseError(f"poses contain NaN or inf (rows {bad[:5].tolist()})")
    m_samples, m = q.shape
    need = max(m + 2, (dims or 0) + 1)
    if m_samples < need:
        raise PoseError(
            f"{m_samples} poses are too few: a {m}-DOF network with K = {dims} needs at least {need}"
        )
    _, first, counts = np.unique(q, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        dup = np.sort(first[counts > 1])[:5].tolist()
        raise PoseError(
            f"poses contain {int(np.sum(counts - 1))} duplicate rows (first at rows {dup}); "
            "each pose must be learned once"
        )
    span = q.max(axis=0) - q.min(axis=0)
    if np.any(span <= 0):
        raise PoseError(f"pose column(s) {np.flatnonzero(span <= 0).tolist()} do not vary")
    return q


def sobol_poses(
    n: int, half_range: Sequence[float], *, seed: int = 0, include_zero: bool = True
) -> np.ndarray:
    """Scrambled Sobol points over the box [-r, r]^m, with q = 0 first.

    Parameters
    ----------
    n : int
        Number of poses (a power of two keeps the Sobol balance properties;
        other counts are allowed).
    half_range : sequence of m floats
        Half-width of the box per DOF, in the caller's units.
    seed : int
        Scrambling seed.
    include_zero : bool
        Replace the point nearest the centre by q = 0 (the desired pose).

    Returns
    -------
    ndarray of shape (n, m)
    """
    r = np.asarray(half_range, dtype=np.float64).reshape(-1)
    if not (1 <= r.size <= 6 and np.all(np.isfinite(r)) and np.all(r > 0)):
        raise PoseError(f"half_range must be 1..6 positive numbers, got {list(half_range)}")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise PoseError(f"n must be an integer >= 2, got {n!r}")
    from scipy.stats import qmc  # here: scipy.stats takes 0.4 s to import, locate needs none of it

    sampler = qmc.Sobol(d=r.size, scramble=True, seed=seed)
    m_pow = math.ceil(math.log2(n))
    u = sampler.random_base2(m_pow)[:n]
    q = (2.0 * u - 1.0) * r
    if include_zero:
        i = int(np.argmin(np.sum((q / r) ** 2, axis=1)))
        q[i] = 0.0
        q[[0, i]] = q[[i, 0]]
    return q


def farthest_points(u: np.ndarray, count: int, start: int = 0) -> np.ndarray:
    """Indices of ``count`` rows of u (M, d) spread by greedy farthest-point sampling."""
    n = u.shape[0]
    if count >= n:
        return np.arange(n)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = start
    d2 = np.sum((u - u[start]) ** 2, axis=1)
    for i in range(1, count):
        j = int(np.argmax(d2))
        chosen[i] = j
        d2 = np.minimum(d2, np.sum((u - u[j]) ** 2, axis=1))
    return chosen


#: A pose cloud is whitened (:func:`pose_frame`) when the determinant of its DOFs'
#: correlation matrix is below this: a Sobol box along the DOFs has |corr| ~ 1 / M
#: (det ~ 1), a box along x - ry and y - rx of aspect 5 about 0.1 per pair.
WHITEN_BELOW_DET = 0.5


def pose_frame(
    poses: np.ndarray, whiten: bool | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(offset, axes, scale) of the network's coordinates u = ((q - offset) @ axes) / scale.

    For poses whose DOFs are uncorrelated (a box along the DOFs, a grid): axes
    is the identity and offset, scale the bounding box's centre and half-width,
    so u spans [-1, 1] per DOF.  Otherwise the cloud is whitened: axes =
    V diag(lambda^-1/2) from the eigen-decomposition of its covariance, offset
    its mean and one common scale (the largest |coordinate|), so that the cloud
    is isotropic in u (a box along any directions becomes a rotated cube, which
    the radial kernel and the linear term treat as the axis-aligned one).

    Parameters
    ----------
    poses : ndarray of shape (M, m)
    whiten : bool or None
        Force the choice; None: whiten when the determinant of the DOFs'
        correlation matrix is below :data:`WHITEN_BELOW_DET`.

    Returns
    -------
    offset : ndarray of shape (m,)
    axes : ndarray of shape (m, m)
    scale : ndarray of shape (m,)
    """
    _, _, offset, scale = _box(poses)
    m = poses.shape[1]
    if whiten is None and m > 1 and poses.shape[0] > m:
        corr = np.corrcoef(poses, rowvar=False)
        whiten = bool(np.all(np.isfinite(corr)) and float(np.linalg.det(corr)) < WHITEN_BELOW_DET)
    if whiten:
        mean = poses.mean(axis=0)
        lam, vec = np.linalg.eigh(np.cov(poses, rowvar=False))
        axes = vec / np.sqrt(np.maximum(lam, 1e-300 * max(float(lam.max()), 1e-300)))
        p = (poses - mean) @ axes
        return mean, axes, np.full(m, float(np.max(np.abs(p))))
    return offset, np.eye(m), scale


def _box(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, offset, scale) of the poses' bounding box; u = (q - offset) / scale."""
    lower, upper = poses.min(axis=0), poses.max(axis=0)
    return lower, upper, 0.5 * (lower + upper), 0.5 * (upper - lower)


def _ridge_lstsq(features: np.ndarray, poly: np.ndarray, rhs: np.ndarray, lam: float) -> np.ndarray:
    """min ||G w + P a - Y||^2 + lam^2 ||w||^2 over (w; a): G (n, C), P (n, p), Y (n, k).

    Solved as one stacked least-squares problem (no normal equations: G is
    often ill-conditioned); returns the (C + p, k) solution, w first.
    """
    n, c = features.shape
    a = np.zeros((n + c, c + poly.shape[1]))
    a[:n, :c] = features
    a[:n, c:] = poly
    a[n:, :c] = lam * np.eye(c)
    b = np.vstack([rhs, np.zeros((c, rhs.shape[1]))])
    return linalg.lstsq(a, b, lapack_driver="gelsy", check_finite=False)[0]


def _named(obj: object, names: Sequence[tuple[str, str]]) -> dict[str, np.ndarray]:
    """A network's fields as model-file arrays: (attribute, key) pairs; floats as (1,)."""
    return {key: np.atleast_1d(np.asarray(getattr(obj, attr))) for attr, key in names}


def _unnamed(a: dict[str, np.ndarray], names: Sequence[tuple[str, str]]) -> dict[str, np.ndarray]:
    """Inverse of :func:`_named`: attribute -> float64 array."""
    return {attr: np.asarray(a[key], dtype=np.float64) for attr, key in names}


def _cubic(u: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """phi(||u_i - c_j||) = r^3 for every pair, (len(u), len(centers))."""
    d2 = (
        np.sum(u * u, axis=1)[:, None]
        + np.sum(centers * centers, axis=1)[None, :]
        - 2.0 * (u @ centers.T)
    )
    r = np.sqrt(np.maximum(d2, 0.0))
    return r * r * r


@dataclass(frozen=True, eq=False)
class RbfManifold:
    """f(q) over scattered samples: a polyharmonic (r^3) network plus a linear term.

    Attributes
    ----------
    offset, scale : ndarray of shape (m,)
        u = ((q - offset) @ axes) / scale maps the poses into [-1, 1]^m.
    centers : ndarray of shape (C, m)
        Centres in u.
    weights : ndarray of shape (C, K)
    poly : ndarray of shape (m + 1, K)
        Constant row, then one row per u_a.
    lower, upper : ndarray of shape (m,)
        The learned poses' bounding box (q units).
    axes : ndarray of shape (m, m)
        The identity, or the whitening of a correlated pose cloud (:func:`pose_frame`).
    """

    offset: np.ndarray
    scale: np.ndarray
    centers: np.ndarray
    weights: np.ndarray
    poly: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    axes: np.ndarray

    def to_u(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """The network's coordinates of q (..., m): ((q - offset) @ axes) / scale."""
        return ((np.asarray(q, dtype=np.float64) - self.offset) @ self.axes) / self.scale

    @property
    def m(self) -> int:
        """Degrees of freedom."""
        return int(self.centers.shape[1])

    @property
    def dims(self) -> int:
        """K."""
        return int(self.weights.shape[1])

    @classmethod
    def fit(
        cls,
        poses: np.ndarray,
        points: np.ndarray,
        *,
        max_centers: int = MAX_CENTERS,
        smoothing: float = 1e-10,
        whiten: bool | None = None,
    ) -> RbfManifold:
        """Fit the network to samples f_j = points[j] at q_j = poses[j].

        Parameters
        ----------
        poses : ndarray of shape (M, m)
        points : ndarray of shape (M, K)
        max_centers : int
            C at most (see the module docstring).
        smoothing : float
            Ridge on the kernel weights, relative to the kernel matrix's mean
            diagonal scale (interpolation: the f_j are reproduced to about this).
        whiten : bool or None
            The coordinates' frame (:func:`pose_frame`); None: chosen from the poses.
        """
        lower, upper, _, _ = _box(poses)
        offset, axes, scale = pose_frame(poses, whiten)
        u = ((poses - offset) @ axes) / scale
        m_samples, m = u.shape
        k = points.shape[1]
        p = np.hstack([np.ones((m_samples, 1)), u])  # (M, m + 1)
        start = int(np.argmin(np.sum(poses * poses, axis=1)))  # q = 0 (or nearest) first
        idx = farthest_points(u, max_centers, start=start)
        centers = u[idx]
        phi = _cubic(u, centers)  # (M, C)
        lam = smoothing * float(np.mean(phi * phi)) ** 0.5
        c = centers.shape[0]
        if c == m_samples:
            # interpolation: [[Phi + lam I, P], [P^T, 0]] [w; a] = [F; 0]
            a = np.zeros((c + m + 1, c + m + 1))
            a[:c, :c] = phi + lam * np.eye(c)
            a[:c, c:] = p
            a[c:, :c] = p.T
            rhs = np.vstack([points, np.zeros((m + 1, k))])
            sol = linalg.solve(a, rhs, assume_a="sym", check_finite=False)
        else:
            # regression: min ||Phi w + P a - F||^2 + lam^2 ||w||^2 (fewer centres than samples)
            sol = _ridge_lstsq(phi, p, points, lam)
        return cls(
            offset=offset,
            scale=scale,
            centers=np.ascontiguousarray(centers),
            weights=np.ascontiguousarray(sol[:c]),
            poly=np.ascontiguousarray(sol[c:]),
            lower=lower,
            upper=upper,
            axes=axes,
        )

    def value(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """f(q) at one point, shape (K,)."""
        u = self.to_u(q)
        diff = u - self.centers
        r = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        return (r * r * r) @ self.weights + self.poly[0] + u @ self.poly[1:]

    def jet(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """f(q) and df/dq_a at one point, stacked: shape (m + 1, K).

        d r^3 / du = 3 r (u - c), so the gradient costs one more (m, C) x (C, K) product;
        df/dq = (axes / scale) df/du.
        """
        u = self.to_u(q)
        diff = u - self.centers
        r = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        lhs = np.empty((self.m + 1, r.size))
        lhs[0] = r * r * r
        lhs[1:] = (3.0 * r) * diff.T
        out = lhs @ self.weights
        out[0] += self.poly[0] + u @ self.poly[1:]
        out[1:] += self.poly[1:]
        out[1:] = (self.axes / self.scale[None, :]) @ out[1:]
        return out

    def evaluate(self, q: np.ndarray) -> np.ndarray:
        """f(q) at points q of shape (P, m), shape (P, K)."""
        u = self.to_u(np.atleast_2d(q))
        return _cubic(u, self.centers) @ self.weights + self.poly[0] + u @ self.poly[1:]

    _ARRAYS = tuple(
        (f, "rbf_" + f)
        for f in ("offset", "scale", "centers", "weights", "poly", "lower", "upper", "axes")
    )

    def arrays(self) -> dict[str, np.ndarray]:
        """The network as named arrays (for the model file)."""
        return _named(self, self._ARRAYS)

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> RbfManifold:
        """Inverse of :meth:`arrays` (files without ``rbf_axes``: the identity)."""
        if "rbf_axes" not in a:
            a = {**a, "rbf_axes": np.eye(np.asarray(a["rbf_offset"]).size)}
        return cls(**_unnamed(a, cls._ARRAYS))


@dataclass(frozen=True, eq=False)
class InverseNetwork:
    """q(f): a Gaussian regularization network from eigenspace points to displacements.

    q(f) = offset + scale * (sum_c w_c exp(-||f - f_c||^2 / (2 s^2)) + b_0 + B f),
    centres f_c a farthest-point subset of the learning projections, s the
    median distance from a centre to its nearest other centre (so neighbouring
    Gaussians overlap), weights by ridge regression over all M samples.
    """

    centers: np.ndarray  # (C, K)
    width: float
    weights: np.ndarray  # (C, m)
    linear: np.ndarray  # (K + 1, m)
    offset: np.ndarray  # (m,)
    scale: np.ndarray  # (m,)

    @classmethod
    def fit(
        cls,
        points: np.ndarray,
        poses: np.ndarray,
        *,
        max_centers: int = MAX_INVERSE_CENTERS,
        ridge: float = 1e-6,
    ) -> InverseNetwork:
        """Train on f_j = points[j] (M, K) -> q_j = poses[j] (M, m)."""
        _, _, offset, scale = _box(poses)
        u = (poses - offset) / scale
        start = int(np.argmin(np.sum(poses * poses, axis=1)))
        idx = farthest_points(points, max_centers, start=start)
        centers = points[idx]
        d2c = np.sum((centers[:, None, :] - centers[None, :, :]) ** 2, axis=2)
        np.fill_diagonal(d2c, np.inf)
        width = float(np.median(np.sqrt(d2c.min(axis=1)))) if len(centers) > 1 else 1.0
        g = cls._features(points, centers, width)
        lin = np.hstack([np.ones((len(points), 1)), points])
        c = centers.shape[0]
        sol = _ridge_lstsq(g, lin, u, math.sqrt(ridge))
        # contiguous, as a loaded model's arrays are: the same BLAS path, the same bits
        return cls(
            np.ascontiguousarray(centers),
            width,
            np.ascontiguousarray(sol[:c]),
            np.ascontiguousarray(sol[c:]),
            offset,
            scale,
        )

    @staticmethod
    def _features(f: np.ndarray, centers: np.ndarray, width: float) -> np.ndarray:
        d2 = (
            np.sum(f * f, axis=1)[:, None]
            + np.sum(centers * centers, axis=1)[None, :]
            - 2.0 * (f @ centers.T)
        )
        return np.exp(-np.maximum(d2, 0.0) / (2.0 * width * width))

    def __call__(self, f: np.ndarray) -> np.ndarray:
        """q for one eigenspace point f (K,), shape (m,) (not clamped to the box)."""
        d = f - self.centers
        g = np.exp(-np.einsum("ij,ij->i", d, d) / (2.0 * self.width * self.width))
        u = g @ self.weights + self.linear[0] + f @ self.linear[1:]
        return self.offset + self.scale * u

    _ARRAYS = tuple(
        (f, "inv_" + f) for f in ("centers", "width", "weights", "linear", "offset", "scale")
    )

    def arrays(self) -> dict[str, np.ndarray]:
        """The network as named arrays (for the model file)."""
        return _named(self, self._ARRAYS)

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> InverseNetwork:
        """Inverse of :meth:`arrays`."""
        f = _unnamed(a, cls._ARRAYS)
        width = float(f["width"].reshape(-1)[0])
        return cls(f["centers"], width, f["weights"], f["linear"], f["offset"], f["scale"])


def scattered_threshold(poses: np.ndarray, points: np.ndarray, factor: float) -> float:
    """Out-of-range threshold on d for scattered samples: ``factor`` x a typical step.

    The grid rule (:func:`eigenspace.learning.calibrate_threshold`) takes the
    median eigenspace distance between neighbouring learning samples along the
    least sensitive axis.  Without axes: the median over samples of the
    eigenspace distance to the nearest other sample in the box-scaled q space.
    """
    from scipy.spatial import cKDTree

    _, _, offset, scale = _box(poses)
    u = (poses - offset) / scale
    _, nn = cKDTree(u).query(u, k=2)
    d = np.linalg.norm(points - points[nn[:, 1]], axis=1)
    return float(factor * np.median(d))
