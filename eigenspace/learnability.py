"""What a window can tell apart: the Cramer-Rao bound of q from the learning images.

The learning images sample the appearance manifold F(q) on a grid.  Central
differences of neighbouring images give its Jacobian dF/dq (pixels per unit
of q); with the sensor's per-pixel noise variance var(F) the Fisher information
of one image about q is

    I(q) = J^T diag(1 / var) J,     (m, m)

and no unbiased estimator from that image has a covariance below I^-1 (the
Cramer-Rao bound).  The learning images are themselves noisy, so each squared
difference carries the noise of the two images it subtracts: for the central
difference along DOF j that adds sum_p (var_a + var_b) / (var * 4 step_j^2) to
I_jj (about P / (2 step_j^2), P the pixel count; the noise of distinct images
is independent, so off-diagonal terms get none), which is removed.
A featureless window then has I ~ 0 (an unobservable q) instead of the
information of its own noise.

The Jacobian's component along the image itself (a change of brightness alone)
is removed first: the eigenspace normalises every image to unit energy (eq. 3),
so it cannot use it.  The bound is computed in pixel space, not in the eigenspace: what it says is
what the window's pixels hold, independent of K, the prefilter and the
B-spline (an eigenspace estimator is at best as good; its interpolation error
comes on top).  Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Learnability", "learnability"]

#: Grid points per Fisher-information chunk (bounds the memory of the differences).
_CHUNK_IMAGES = 64
#: Share of the removed noise term an eigen-direction's information must exceed.
_NOISE_MODEL_MARGIN = 0.05
#: A DOF whose share (component) in an uninformed direction reaches this is unobservable.
_UNSEEN_SHARE = 0.1


@dataclass(frozen=True)
class Learnability:
    """The Cramer-Rao bound of q over the learned box and at q = 0.

    Attributes
    ----------
    dofs : tuple of str
        DOF names, in the order of q.
    units : tuple of str
        Report unit per DOF (e.g. "mm", "deg"); ``scale`` converts axis units to them.
    scale : ndarray of shape (m,)
        Axis unit -> report unit factors (1e3 for metres -> mm).
    step : ndarray of shape (m,)
        Learning step per DOF [axis units].
    fisher : ndarray of shape (m, m)
        Fisher information of one image, averaged over the box [1 / axis units^2].
    fisher_q0 : ndarray of shape (m, m)
        The same around q = 0 (the grid points next to the centre).
    predicted_std : ndarray of shape (m,)
        sqrt(diag(fisher^-1)) [report units]; inf for a DOF the window cannot see.
    predicted_std_q0 : ndarray of shape (m,)
        The same at q = 0 [report units].
    weakest_direction : ndarray of shape (m,)
        Unit vector in q (report units) along which the bound is largest: the
        eigenvector of the smallest eigenvalue of the Fisher information (sign:
        largest component positive).
    condition : float
        sqrt(largest / smallest Fisher eigenvalue) in report units: how many times
        worse the weakest direction is known than the best (inf if unobservable).
    """

    dofs: tuple[str, ...]
    units: tuple[str, ...]
    scale: np.ndarray
    step: np.ndarray
    fisher: np.ndarray
    fisher_q0: np.ndarray
    predicted_std: np.ndarray
    predicted_std_q0: np.ndarray
    weakest_direction: np.ndarray
    condition: float

    @property
    def weak_dofs(self) -> tuple[str, ...]:
        """DOFs whose predicted std exceeds half a learning step (cannot be positioned)."""
        half = 0.5 * self.step * self.scale
        return tuple(d for d, s, h in zip(self.dofs, self.predicted_std, half, strict=True)
                     if not s <= h)  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """The JSON report: ``predicted_std``, ``units``, ``weakest_direction``, ``condition``
        (``predicted_std_q0`` too); an unobservable value is None."""

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "predicted_std": {
                d: num(v) for d, v in zip(self.dofs, self.predicted_std, strict=True)
            },
            "predicted_std_q0": {
                d: num(v) for d, v in zip(self.dofs, self.predicted_std_q0, strict=True)
            },
            "units": dict(zip(self.dofs, self.units, strict=True)),
            "weakest_direction": {
                d: round(float(v), 4)
                for d, v in zip(self.dofs, self.weakest_direction, strict=True)
            },
            "condition": num(self.condition),
            "weak_dofs": list(self.weak_dofs),
        }

    def describe(self) -> str:
        """One line per DOF and the weakest direction, for a terminal."""
        parts = []
        for d, s, u in zip(self.dofs, self.predicted_std, self.units, strict=True):
            parts.append(f"{d} {s:.2g} {u}" if np.isfinite(s) else f"{d} unobservable")
        w = " ".join(f"{c:+.2f} {d}" for d, c in zip(self.dofs, self.weakest_direction,
                                                      strict=True) if abs(c) >= 0.05)  # fmt: skip
        cond = f"{self.condition:.1f}" if np.isfinite(self.condition) else "inf"
        return (
            f"predicted std (Cramer-Rao, sensor noise) {', '.join(parts)}; "
            f"weakest direction {w} (condition {cond})"
        )


def _bound(
    points: np.ndarray, noise: np.ndarray, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """(std [report units], weakest unit direction, condition) from per-point Fisher matrices.

    ``points`` (N, m, m) are the bias-corrected Fisher matrices of N grid points; their
    mean is the information of one image; ``noise`` (m,) the mean noise term removed
    from each diagonal.  An eigen-direction carries no information when its mean
    information is not above three standard errors of that mean (over the points; each
    image enters two differences, so N / 2 independent terms) or not above
    ``_NOISE_MODEL_MARGIN`` of the noise term removed along it: the learning images'
    noise alone could have made it (a sensor-noise model a few percent off leaves that
    much behind on a featureless window).
    """
    s_inv = 1.0 / scale
    pts = points * s_inv[None, :, None] * s_inv[None, None, :]  # report units
    f = pts.mean(axis=0)
    f = 0.5 * (f + f.T)
    lam, vec = np.linalg.eigh(f)
    top = float(lam[-1])
    weak = vec[:, 0] * np.sign(vec[np.argmax(np.abs(vec[:, 0])), 0])
    along = np.einsum("ji,njk,ki->ni", vec, pts, vec)  # (N, m) information along each direction
    n_ind = max(len(pts) / 2.0, 1.0)
    se = along.std(axis=0) / np.sqrt(n_ind) if len(pts) > 1 else np.zeros_like(lam)
    floor = np.einsum("ji,j->i", vec**2, noise * s_inv**2) * _NOISE_MODEL_MARGIN
    seen = (lam > 3.0 * se) & (lam > floor) & (lam > max(top, 0.0) * 1e-10)
    if not seen.all():
        var = (vec[:, seen] ** 2 / lam[None, seen]).sum(axis=1)
        # a DOF is unobservable when it takes part in an uninformed direction; the
        # estimated Fisher matrix is noisy, so a small share of it is not counted
        share = np.abs(vec[:, ~seen]).max(axis=1)
        var = np.where(share >= _UNSEEN_SHARE, np.inf, var)
        return np.sqrt(var), weak, float("inf")
    cov = (vec / lam[None, :]) @ vec.T
    return np.sqrt(np.diag(cov)), weak, float(np.sqrt(top / lam[0]))


def learnability(
    images: np.ndarray,
    axes: Sequence[np.ndarray],
    noise_var: Callable[[np.ndarray], np.ndarray],
    *,
    dofs: Sequence[str],
    units: Sequence[str] | None = None,
    scale: Sequence[float] | None = None,
    noisy: bool = True,
) -> Learnability:
    """The Cramer-Rao bound of q from learning images on a grid.

    Parameters
    ----------
    images : ndarray of shape (M, H, W)
        Learning images (grey levels), C order over ``axes`` (last DOF fastest),
        M = prod(len(a) for a in axes).
    axes : sequence of m ndarrays
        The grid's samples per DOF, evenly spaced, at least 3 each.
    noise_var : callable
        ``noise_var(images (n, H, W) float) -> (n, H, W)`` the sensor noise variance
        per pixel [grey levels^2] at those grey levels (shot + read + quantisation).
    dofs : sequence of str
        DOF names.
    units, scale : sequence, optional
        Report unit name and axis-to-report factor per DOF (default: the axis units).
    noisy : bool
        The images carry the sensor noise ``noise_var`` describes (independent per
        image); its contribution to the squared differences is then removed.

    Returns
    -------
    Learnability
    """
    axes_t = tuple(np.asarray(a, dtype=np.float64) for a in axes)
    m = len(axes_t)
    shape = tuple(len(a) for a in axes_t)
    imgs = np.asarray(images)
    if imgs.ndim != 3 or imgs.shape[0] != int(np.prod(shape)):
        raise ValueError(
            f"images must be (M, H, W) with M = {int(np.prod(shape))} (the grid {shape}), "
            f"got shape {imgs.shape}"
        )
    if len(dofs) != m:
        raise ValueError(f"{len(dofs)} dof names for {m} axes")
    if any(n < 3 for n in shape):
        raise ValueError(
            f"every axis needs at least 3 samples for central differences, got {shape}"
        )
    step = np.array([(a[-1] - a[0]) / (len(a) - 1) for a in axes_t])
    if not np.all(step > 0):
        raise ValueError("axes must increase")
    scale_a = np.ones(m) if scale is None else np.asarray(scale, dtype=np.float64)
    units_t = tuple(units) if units is not None else ("",) * m
    grid = imgs.reshape(*shape, -1)
    n_pix = grid.shape[-1]
    interior = [np.arange(1, n - 1) for n in shape]
    centre = [np.arange(max(1, n // 2 - 1), min(n - 1, n // 2 + 2)) for n in shape]
    per_point = np.empty((0, m, m))
    noise_terms = np.empty((0, m))
    idx = np.stack(np.meshgrid(*interior, indexing="ij"), -1).reshape(-1, m)
    near0 = np.all([np.isin(idx[:, j], centre[j]) for j in range(m)], axis=0)
    for start in range(0, len(idx), _CHUNK_IMAGES):
        sel = idx[start : start + _CHUNK_IMAGES]
        mid = grid[tuple(sel.T)].astype(np.float64)
        w = 1.0 / np.maximum(noise_var(mid.reshape(len(sel), *imgs.shape[1:])), 1e-12)
        w = w.reshape(len(sel), n_pix)
        d = np.empty((len(sel), m, n_pix))
        f = np.zeros((len(sel), m, m))
        nt = np.zeros((len(sel), m))
        for j in range(m):
            up, dn = sel.copy(), sel.copy()
            up[:, j] += 1
            dn[:, j] -= 1
            a, b = grid[tuple(up.T)].astype(np.float64), grid[tuple(dn.T)].astype(np.float64)
            d[:, j] = (a - b) / (2 * step[j])
            if noisy:  # the two images' own noise in the squared difference (see the module doc)
                var_ab = noise_var(np.concatenate([a, b]).reshape(-1, *imgs.shape[1:]))
                var_ab = var_ab.reshape(2, len(sel), n_pix)
                nt[:, j] = ((var_ab[0] + var_ab[1]) * w).sum(axis=1) / (4 * step[j] ** 2)
                f[:, j, j] -= nt[:, j]
        # eq. (3) normalises every image to unit energy: a change of brightness alone
        # (the image scaled) tells the eigenspace nothing, so that direction is removed
        gw = mid * w
        coef = np.einsum("njp,np->nj", d, gw) / np.maximum((mid * gw).sum(axis=1), 1e-300)[:, None]
        d -= coef[:, :, None] * mid[:, None, :]
        f += np.einsum("njp,nkp,np->njk", d, d, w)
        per_point = np.concatenate([per_point, f])
        noise_terms = np.concatenate([noise_terms, nt])
    fisher = per_point.mean(axis=0)
    fisher_q0 = per_point[near0].mean(axis=0)
    std, weak, cond = _bound(per_point, noise_terms.mean(axis=0), scale_a)
    std0, _, _ = _bound(per_point[near0], noise_terms[near0].mean(axis=0), scale_a)
    return Learnability(
        dofs=tuple(dofs),
        units=units_t,
        scale=scale_a,
        step=step,
        fisher=fisher,
        fisher_q0=fisher_q0,
        predicted_std=std,
        predicted_std_q0=std0,
        weakest_direction=weak,
        condition=cond,
    )
