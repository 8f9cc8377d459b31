"""Fusing the closed loop's successive estimates: the moves are known, the errors independent.

A cascade's finest stages end at the same floor (on the six-axis arm, the render's own
departure from smoothness in their small boxes, not the sensor noise nor the manifold:
their held-out error is the same with the noise off, and a locally linear model does no
better), and that error is a rough function of the pose, nearly independent from one pose
to the next a few micrometres away.  The robot knows what it commanded, so after a move
by u the estimate before it, less u, is a second estimate of the pose after it: with
the deciding stage's held-out error covariance R (measured at learn time on renders
seeded apart from the trials), the pose after the move has the prior N(0, P) (the move
was the fused estimate, so its mean is 0), and the next locate z, with its stage's R, is
fused as a Kalman update: K = P (P + R)^-1, estimate K z, covariance (I - K) P.

The first estimate, and any from a stage without a covariance or with a move gain (a
stage that moves along only the axes it resolves: its error along the others is not
its covariance's), start afresh; so does one the prior contradicts (Mahalanobis
distance over the chi-square's 0.999 quantile): a stage that misjudged its box.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["ERROR_COV_KEY", "STAGE_FUSION_RATIO", "MoveFusion", "error_cov_of", "fuse_stages"]

#: Model metadata key of a stage's held-out error second moment R (m, m) [m, rad].
ERROR_COV_KEY = "error_cov"
#: A fused estimate is dropped when the prior puts it beyond this quantile.
GATE_QUANTILE = 0.999
#: :func:`fuse_stages` takes a stage before the deciding one while the trace of its error
#: covariance is at most this many times the decider's.  Chosen on the six-axis arm's
#: fifth moves, apart from the reported seed 0: 400 starts each at seeds 1 and 3, every
#: stage's estimate logged on each fifth image, and the pose after the move judged
#: (within target: the decider alone 98.5 / 97.5 %; ratio 4 the same; 8 99.0 / 98.3 %;
#: 16 99.0 / 98.5 %; 32 99.0 / 98.0 %; every stage 99.0 / 98.3 %).  Run with it, fusing
#: every move's stages, with the first stage's slack (positioning.locate_cascade): 99.0
#: and 99.0 % of those starts (bench dof --seed 1 and 3 on the same models; 98.0 and
#: 97.5 % without either).
STAGE_FUSION_RATIO = 16.0


def error_cov_of(model: Any) -> np.ndarray | None:
    """R (m, m) of a model's metadata, or None (none stored, or a move gain)."""
    from .positioning import MOVE_GAIN_KEY

    meta = getattr(model, "metadata", None) or {}
    cov = meta.get(ERROR_COV_KEY)
    if cov is None or meta.get(MOVE_GAIN_KEY) is not None:
        return None
    return np.asarray(cov, dtype=float)


def fuse_stages(estimates: Sequence[tuple[np.ndarray, Any]]) -> np.ndarray:
    """One image's estimate from the cascade stages that passed their tests on it.

    ``estimates``: (q (m,), model) of each stage that passed, coarse to fine, the
    last the deciding one.  The decider's q, fused with those of the stages before it
    whose held-out error covariance R_k has a trace of at most
    :data:`STAGE_FUSION_RATIO` times the decider's, weighted by R_k^-1:
    (sum R_k^-1)^-1 sum R_k^-1 q_k.  The stages learned different images in different
    boxes, and on the same image their errors are correlated (0.3-0.85 between the
    arm's stages 4-7 along x) but not the same, so the weighted mean is closer than the
    finest alone more often than not.  A stage without a covariance is left out; the
    decider's q alone when it has none or nothing else qualifies.
    """
    q_dec, model_dec = estimates[-1]
    q_dec = np.asarray(q_dec, dtype=float)
    r_dec = error_cov_of(model_dec)
    if r_dec is None or len(estimates) < 2:
        return q_dec
    limit = STAGE_FUSION_RATIO * float(np.trace(r_dec))
    weights, sums = [], []
    for q, model in estimates:
        r = error_cov_of(model)
        if r is None or float(np.trace(r)) > limit:
            continue
        try:
            w = np.linalg.inv(r)
        except np.linalg.LinAlgError:
            continue
        weights.append(w)
        sums.append(w @ np.asarray(q, dtype=float))
    if len(weights) < 2:
        return q_dec
    try:
        fused = np.linalg.solve(sum(weights), sum(sums))
    except np.linalg.LinAlgError:
        return q_dec
    return fused if np.all(np.isfinite(fused)) else q_dec


class MoveFusion:
    """The pose's estimate over one trial's moves (see the module docstring).

    ``update(z, model)`` gives the estimate to act on; ``moved()`` says the robot moved
    by it (the covariance carries over as the next prior); without it the next update
    starts afresh.
    """

    def __init__(self, m: int) -> None:
        self.m = m
        self.gate = float(stats.chi2.ppf(GATE_QUANTILE, m))
        self._prior: np.ndarray | None = None
        self._post: np.ndarray | None = None
        self.fused = 0  # estimates fused with a prior in this trial

    def update(self, z: np.ndarray, model: Any) -> np.ndarray:
        """The estimate to act on for a locate ``z`` (m,) by ``model`` [m, rad]."""
        z = np.asarray(z, dtype=float)
        r = error_cov_of(model)
        prior, self._prior = self._prior, None
        self._post = r
        if r is None or prior is None:
            return z
        s = prior + r
        try:
            d2 = float(z @ np.linalg.solve(s, z))
            k = np.linalg.solve(s.T, prior.T).T  # prior s^-1 (both symmetric)
        except np.linalg.LinAlgError:
            return z
        if not np.isfinite(d2) or d2 > self.gate:
            return z
        self._post = (np.eye(self.m) - k) @ prior
        self._post = (self._post + self._post.T) / 2
        self.fused += 1
        return k @ z

    def moved(self) -> None:
        """The robot moved by the last estimate: its covariance is the next prior."""
        self._prior = self._post
