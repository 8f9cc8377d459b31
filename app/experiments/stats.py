"""Summary statistics for the JSON reports."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["axis_error", "summary"]


def summary(values: Any) -> dict[str, float | None]:
    """``{"mean", "std", "median", "p95", "max"}`` of ``values`` (None for an empty set)."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "median": None, "p95": None, "max": None}
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def axis_error(
    errors: Any, dofs: tuple[str, ...] | list[str]
) -> dict[str, dict[str, float | None]]:
    """Per-DOF :func:`summary` of the absolute errors, keyed by DOF name.

    Parameters
    ----------
    errors : array_like of shape (n, m)
        Signed errors over ``dofs`` in SI units (metres; radians for the angle
        DOFs theta, rx, ry, rz).
    dofs : sequence of m str
        DOF names (``app.experiments.config.DOF_NAMES``).

    Returns
    -------
    dict
        DOF name -> summary of |error| in mm (lengths) or deg (angles).
    """
    from .config import ANGLE_DOFS

    e = np.asarray(errors, dtype=float).reshape(-1, len(dofs))
    return {
        d: summary(np.degrees(np.abs(e[:, j])) if d in ANGLE_DOFS else np.abs(e[:, j]) * 1e3)
        for j, d in enumerate(dofs)
    }
