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
        ok = res.in_range  # a bool, distance a float, iterations an int (Location's types)
        info: dict = {"distance": res.distance, "iterations": res.iterations}
        if not ok:
            info["reason"] = "eigenspace distance above threshold or optimum outside the box"
        # the frozen record without its generated __init__ (three __setattr__ calls): right
        # after a render every call costs cache misses, and this is the timed estimate; q
        # is the Location's own (a slice of the array each locate returns afresh), no copy
        out = _new(Estimate)
        _set(out, "__dict__", {"q": res.q, "ok": ok, "info": info})
        return out


class ReferenceEigenspace:
    """The locate the compiled one is tested against, written from its definitions, as an
    :class:`app.peers.base.Estimator`: the accuracy the speed work must keep.

    eq. (3) and (14) in float64 (``eigenspace.normalize``: the prefilter by
    ``ndimage``, unit energy; then ``E i_hat - E c``), the exact nearest dense
    manifold sample (exhaustive search), eq. (15) by ``eigenspace.search.refine``
    (Levenberg-Marquardt on the spline) and the model's in-range tests (distance,
    box, edge and face, residual range).  No float32, int16 rows, window search or
    step table.

    Parameters
    ----------
    model : eigenspace.EigenspaceModel
        A fitted grid model (axes in metres / radians, in ``dofs`` order).
    dofs : sequence of str
    """

    name = "eigenspace_reference"

    def __init__(self, model: Any, *, dofs: Sequence[str]) -> None:
        if len(model.axes) != len(dofs):
            raise ValueError(f"model has {len(model.axes)} axes but dofs is {tuple(dofs)}")
        if model.layout != "grid":
            raise ValueError("the reference locate is written for grid models")
        self.model = model
        self.dofs = tuple(dofs)
        self._rows = np.vstack([model.eigenvectors_flat, model.mean[np.newaxis]]).astype(np.float64)
        self._sqnorms = np.einsum("ij,ij->i", model.manifold_points, model.manifold_points)

    def estimate(self, image: np.ndarray) -> Estimate:
        """Locate ``image`` by the reference; see the class docstring."""
        from eigenspace.normalize import as_image_stack, normalize
        from eigenspace.search import nearest_exhaustive, refine

        m = self.model
        xn = normalize(as_image_stack(image, m.image_shape, single=True), m.prefilter)[0]
        g = self._rows @ xn
        f = g[: m.dims] - m.mean_projection
        residual = m.feature_residual(f, float(g[m.dims]))
        i, d0 = nearest_exhaustive(m.manifold_points, f, self._sqnorms)
        res = refine(m.manifold, f, m.manifold_q[i], step=m.learning_step,
                     box_tolerance=m.box_tolerance)  # fmt: skip
        # the in-range tests are the model's own (not part of the speed work): one rule
        loc = m._location(res, f, m.manifold_q[i], d0, None, residual)
        return Estimate(
            q=loc.q, ok=loc.in_range, info={"distance": loc.distance, "iterations": loc.iterations}
        )
