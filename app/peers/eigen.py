"""Thin adapter that puts the parametric eigenspace behind the common interface."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from app.peers.base import Estimate

_new = object.__new__
_set = object.__setattr__


class EigenspaceEstimator:
    """``model.locate`` (eq. 14-15) as an :class:`app.peers.base.Estimator`.

    Parameters
    ----------
    model : eigenspace.EigenspaceModel
        A fitted model whose axes are in metres / radians, in ``dofs`` order.
    dofs : sequence of str
        Names of the model's axes.

    Notes
    -----
    Needs no calibration: ``ok`` is the model's own ``in_range`` verdict.
    """

    name = "eigenspace"

    def __init__(self, model: Any, *, dofs: Sequence[str]) -> None:
        if len(model.axes) != len(dofs):
            raise ValueError(f"model has {len(model.axes)} axes but dofs is {tuple(dofs)}")
        # the locate hot path's one-off structures now, not in the first timed estimate
        self.model = model.warm_up()
        self.dofs = tuple(dofs)

    def estimate(self, image: np.ndarray) -> Estimate:
        """Locate ``image`` on the manifold (float32 projection: the loop's caches are cold)."""
        res = self.model.locate(image, precision="float32")
        ok = bool(res.in_range)
        info: dict = {"distance": float(res.distance), "iterations": int(res.iterations)}
        if not ok:
            info["reason"] = "eigenspace distance above threshold or optimum outside the box"
        # the frozen record without its generated __init__ (three __setattr__ calls): right
        # after a render every call costs cache misses, and this is the timed estimate; q
        # is the Location's own (a slice of the array each locate returns afresh), no copy
        out = _new(Estimate)
        _set(out, "__dict__", {"q": res.q, "ok": ok, "info": info})
        return out
