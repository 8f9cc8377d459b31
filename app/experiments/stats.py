"""Summary statistics for the JSON reports."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["axis_error", "axis_means", "in_report_units", "summary"]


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
    e = np.asarray(errors, dtype=float).reshape(-1, len(dofs))
    return {d: summary(in_report_units(np.abs(e[:, j]), d)) for j, d in enumerate(dofs)}


def in_report_units(values: Any, dof: str) -> Any:
    """Displacements along ``dof`` from metres / radians to the reports' mm / deg."""
    from .config import ANGLE_DOFS

    return np.degrees(values) if dof in ANGLE_DOFS else np.multiply(values, 1e3)


def axis_means(axes: dict[str, dict[str, float | None]], digits: int) -> str:
    """``"x 0.0031 mm, ..., rz 0.0092 deg"``: the means of an :func:`axis_error` ("–" for
    None), for the lines that report a run (the norms hide which DOF is off)."""
    from .config import ANGLE_DOFS

    return ", ".join(
        f"{d} {'–' if v.get('mean') is None else format(v['mean'], f'.{digits}f')} "
        f"{'deg' if d in ANGLE_DOFS else 'mm'}"
        for d, v in axes.items()
    )
