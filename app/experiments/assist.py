"""The coarse locate with an assist: some DOFs taken from a second model of the same box.

A coarse model over a large box is a compromise of its prefilter.  On the six-axis
arm (``bench dof``'s arm6 case: 8192 poses over +-5 mm, +-3 deg tilts, +-5 deg roll,
256 px) a 4 px Gaussian keeps the perspective detail that tells x from ry and y from
rx, but leaves z and rz between the samples: single-shot mean |error| z 2.36 mm, rz
0.55 deg, x / y 1.84 / 1.86 mm.  The same poses blurred by 8 px resolve z and rz
(0.66 mm, 0.19 deg) and lose the diagonals (x / y 2.42 / 2.30 mm; 200 starts at seed
1).  An :class:`AssistedModel` locates the image with both and takes each DOF from
the model that resolves it; the base model's tests decide whether the image is in
range.  Taking z and rz so, the first move of the arm's cascade leaves z at 0.67 mm
instead of 2.5 on the mean (500 starts at seed 1), so the next stage's box, shaped on
the move's residuals, can be smaller.

The move gain (:data:`app.experiments.positioning.MOVE_GAIN_KEY`) of the combined
estimate is not the base model's: ``bench dof`` measures the combined estimate's
held-out error and stores its gain in the assist model's metadata under
:data:`ASSIST_KEY`, with the DOFs it was measured for.  An assist without one (or
with other DOFs) moves by the whole combined estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from eigenspace.location import Location

from .errors import ConfigError

__all__ = ["ASSIST_KEY", "AssistedModel", "assist_record"]

#: Metadata key of an assist model: ``{"dofs": [...], "move_gain": (m, m) or None}``, the
#: DOFs it gives and the move gain of the combined estimate with them (``bench dof``).
ASSIST_KEY = "assist"


def assist_record(dofs: Sequence[str], gain: np.ndarray | None) -> dict[str, Any]:
    """The :data:`ASSIST_KEY` metadata for an assist of ``dofs`` with the move gain ``gain``."""
    return {"dofs": list(dofs), "move_gain": None if gain is None else np.asarray(gain).tolist()}


class AssistedModel:
    """A model whose located q takes ``dofs`` from an assist model (see the module docstring).

    Everything but the locate (the box, the tests' settings, the manifold for display)
    is the base model's; ``metadata`` is the base's with the combined estimate's move
    gain.

    Parameters
    ----------
    base, assist : eigenspace models
        Learned over the same DOFs (``learned``) and box.
    learned : sequence of str
        The DOFs of both models, in their order.
    dofs : sequence of str
        The DOFs the assist gives (a non-empty proper subset of ``learned``).

    Raises
    ------
    ConfigError
        ``dofs`` empty, not all learned, or all of them.
    """

    def __init__(self, base: Any, assist: Any, learned: Sequence[str], dofs: Sequence[str]) -> None:
        from .positioning import MOVE_GAIN_KEY

        learned, dofs = tuple(learned), tuple(dofs)
        unknown = [d for d in dofs if d not in learned]
        if not dofs or unknown or len(set(dofs)) == len(learned):
            raise ConfigError(
                f"assist_dofs={','.join(dofs) or '(none)'} is invalid: one or more of the "
                f"learned DOFs {','.join(learned)}, not all of them"
            )
        self.base, self.assist = base, assist
        self.dofs = dofs
        self._take = np.array([learned.index(d) for d in dofs])
        meta = dict(getattr(base, "metadata", None) or {})
        meta.pop(MOVE_GAIN_KEY, None)
        rec = (getattr(assist, "metadata", None) or {}).get(ASSIST_KEY) or {}
        if tuple(rec.get("dofs") or ()) == dofs and rec.get("move_gain") is not None:
            meta[MOVE_GAIN_KEY] = rec["move_gain"]
        self.metadata = meta

    def __getattr__(self, name: str) -> Any:
        return getattr(self.base, name)

    def warm_up(self) -> AssistedModel:
        """Both models' compiled locate, before the first timed one."""
        self.base.warm_up()
        self.assist.warm_up()
        return self

    def _combined(self, loc: Location, other: Location) -> Location:
        q = np.array(loc.q, dtype=float)
        q[self._take] = np.asarray(other.q, dtype=float)[self._take]
        take = self._take

        def covariance() -> np.ndarray | None:
            a, b = loc.covariance, other.covariance
            if a is None or b is None:
                return None
            c = np.array(a, dtype=float)
            c[take, :] = 0.0
            c[:, take] = 0.0
            c[np.ix_(take, take)] = np.asarray(b)[np.ix_(take, take)]
            return c

        return Location.of(
            q, loc.distance, loc.in_range, loc.point, loc.q_nearest, loc.distance_nearest,
            loc.iterations, covariance, loc.feature_residual,
        )  # fmt: skip

    def locate(self, image: Any, **kwargs: Any) -> Location:
        """The base model's location with ``dofs`` of q from the assist's locate."""
        return self._combined(
            self.base.locate(image, **kwargs), self.assist.locate(image, **kwargs)
        )

    def locate_robust(self, image: Any, **kwargs: Any) -> Any:
        """The base model's robust location with ``dofs`` from the assist's robust locate."""
        rb = self.base.locate_robust(image, **kwargs)
        ra = self.assist.locate_robust(image, **kwargs)
        return replace(rb, location=self._combined(rb.location, ra.location))
