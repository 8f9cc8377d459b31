"""The common "estimate displacement from image" interface of every method.

Every method the eigenspace is measured against (and the eigenspace itself,
through :class:`app.peers.eigen.EigenspaceEstimator`) answers the same
question: given the window image seen at an unknown hand displacement ``q``,
what is ``q``?  One-shot methods implement :class:`Estimator`; closed-loop
methods (photometric servoing) implement :class:`ClosedLoopEstimator`, which
moves the robot and asks for a new image after each move.

Units: ``q`` is ``(m,)`` in metres and radians, in the order of ``dofs`` (a
subset of ``("x", "y", "z", "theta")``; the 2-D baselines support ``x``,
``y`` and ``theta`` only).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

SUPPORTED_DOFS = ("x", "y", "theta")


@dataclass(frozen=True)
class Estimate:
    """What a method thinks the hand displacement is.

    Attributes
    ----------
    q : ndarray of shape (m,)
        Estimated displacement of the hand from the desired pose, metres and
        radians, in the estimator's ``dofs`` order.  NaN where the method
        produced no estimate at all (e.g. ECC did not converge).
    ok : bool
        The method's own verdict: True when it believes ``q`` and that ``q``
        lies inside the learned range; False flags the image as out of range
        or the estimate as failed.
    info : mapping
        Method-specific diagnostics (``reason`` when not ok, ``iterations``
        for closed-loop methods, correlation scores, ...).
    """

    q: np.ndarray
    ok: bool
    info: Mapping[str, Any] = field(default_factory=dict)


@runtime_checkable
class Estimator(Protocol):
    """One-shot method: one image in, one displacement estimate out."""

    name: str
    dofs: tuple[str, ...]

    def estimate(self, image: np.ndarray) -> Estimate:
        """Estimate ``q`` from a window image of shape (H, W), uint8 or float."""
        ...


MoveFn = Callable[[np.ndarray], np.ndarray]
"""``move(dq) -> image``: move the hand by ``dq`` (m,) [m, rad] relative to
where it is now, and return the new window image (H, W)."""


@runtime_checkable
class ClosedLoopEstimator(Protocol):
    """Closed-loop method: moves the robot and looks again until it converges.

    ``servo(image, move)`` returns an :class:`Estimate` whose ``q`` is the
    displacement the method believes the hand *started* at, i.e. minus the
    sum of all moves it commanded; its error is therefore the residual
    positioning error after servoing.  ``info["iterations"]`` counts images
    processed after the first.
    """

    name: str
    dofs: tuple[str, ...]

    def servo(self, image: np.ndarray, move: MoveFn) -> Estimate:
        """Servo from ``image`` to the desired image; see the class docstring."""
        ...


def as_float_image(image: np.ndarray, *, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Validate a window image and return it as float32 in [0, 1] (uint8) or as given.

    Parameters
    ----------
    image : ndarray of shape (H, W), uint8 or float
    shape : (H, W), optional
        Required shape (the learning images' shape).

    Raises
    ------
    ValueError
        On a wrong number of dimensions, a shape other than ``shape``, an
        empty image or non-finite pixels.
    """
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise ValueError(f"expected a single-channel window image (H, W), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError("empty image")
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(
            f"image shape {arr.shape} differs from the learning images' {tuple(shape)}; "
            "use the same window size for learning and estimation"
        )
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / 255.0
    out = arr.astype(np.float32)
    if not np.all(np.isfinite(out)):
        raise ValueError("image contains NaN or infinite pixels")
    return out


def check_dofs(dofs: Sequence[str]) -> tuple[str, ...]:
    """Validate a dof tuple for the 2-D baselines (x, y, theta; no duplicates)."""
    out = tuple(dofs)
    if not out:
        raise ValueError("dofs must name at least one degree of freedom")
    bad = [d for d in out if d not in SUPPORTED_DOFS]
    if bad:
        raise ValueError(f"the 2-D baselines support dofs {SUPPORTED_DOFS}, got {bad}")
    if len(set(out)) != len(out):
        raise ValueError(f"duplicate dofs in {out}")
    return out


def nan_q(m: int) -> np.ndarray:
    """An all-NaN estimate of length ``m`` (no estimate produced)."""
    return np.full(m, np.nan)


def within_range(q: np.ndarray, half_range: np.ndarray, *, margin: float = 0.05) -> bool:
    """True when every finite component satisfies ``|q_i| <= (1 + margin) half_range_i``.

    The baselines' own out-of-range test: an estimate outside the learned
    box (plus a small margin for estimation noise) is flagged not ok, so all
    methods are judged by the same rule on out-of-range trials.
    """
    q = np.asarray(q, dtype=float)
    finite = np.isfinite(q)
    return bool(np.all(np.abs(q[finite]) <= (1.0 + margin) * np.asarray(half_range)[finite]))
