"""Summary statistics for the JSON reports."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["summary"]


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
