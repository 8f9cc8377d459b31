"""Data for the GUI's plots (uPlot series): spectrum, error histogram, tracking history.

Pure numpy, so the numbers behind each plot are tested without a browser.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "TRACK_SERIES",
    "TrackHistory",
    "histogram_marked",
    "histogram_steps",
    "spectrum_series",
]


def spectrum_series(
    eigenvalues: NDArray[np.floating],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(k, lambda_k / sum lambda) for k = 1..K: the eigenvalue spectrum after training."""
    lam = np.asarray(eigenvalues, dtype=np.float64).ravel()
    if lam.size == 0:
        raise ValueError("no eigenvalues to plot")
    total = float(lam.sum())
    frac = lam / total if total > 0 else lam
    return np.arange(1, lam.size + 1, dtype=np.float64), frac


def histogram_steps(
    values: NDArray[np.floating], *, bins: int = 30
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A histogram as a stepped curve uPlot can draw with a plain line and fill.

    Returns
    -------
    x : (2 * bins + 2,) bin edges, each twice (nudged so x stays increasing)
    y : same length, the count of each bin held across it, 0 at both ends
    counts : (bins,) the counts themselves
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ValueError("no finite values to histogram")
    hi = float(v.max()) if v.max() > 0 else 1.0
    counts, edges = np.histogram(v, bins=bins, range=(0.0, hi))
    eps = (edges[1] - edges[0]) * 1e-6
    x = [edges[0] - eps]
    y = [0.0]
    for i, c in enumerate(counts):
        x += [edges[i], edges[i + 1] - eps]
        y += [float(c), float(c)]
    x.append(edges[-1])
    y.append(0.0)
    return np.asarray(x), np.asarray(y), counts.astype(np.float64)


def histogram_marked(
    values: NDArray[np.floating], *, bins: int = 30
) -> tuple[NDArray[np.float64], ...]:
    """:func:`histogram_steps` with the mean and the 95th percentile drawn as vertical lines.

    Returns
    -------
    x, y : the stepped histogram, with three more points about each mark
    mean, p95 : same length; 0 but a spike to the highest count at their mark
        (uPlot cannot take NaN gaps in a typed array: they spoil its y range)
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    x, y, counts = histogram_steps(v, bins=bins)
    top = float(counts.max()) if counts.size else 1.0
    eps = (x[-1] - x[0]) * 1e-6 or 1e-12
    marks = [float(np.mean(v)), float(np.percentile(v, 95))]
    lines: list[NDArray[np.float64]] = [np.zeros(x.shape) for _ in marks]
    for k, m in enumerate(marks):
        i = int(np.searchsorted(x, m, side="right"))
        h = float(y[i - 1]) if 0 < i <= len(y) else 0.0  # the step's height at m
        x = np.insert(x, i, [m - eps, m, m + eps])
        y = np.insert(y, i, [h, h, h])
        for j in range(len(lines)):
            spike = [0.0, top, 0.0] if j == k else [0.0, 0.0, 0.0]
            lines[j] = np.insert(lines[j], i, spike)
    order = np.argsort(x, kind="stable")  # marks closer than eps: keep x increasing
    return (x[order], y[order], *(line[order] for line in lines))


#: Series of the live tracking plot: (label, unit).
TRACK_SERIES: tuple[tuple[str, str], ...] = (
    ("desired x", "mm"),
    ("actual x", "mm"),
    ("desired y", "mm"),
    ("actual y", "mm"),
    ("desired theta", "deg"),
    ("actual theta", "deg"),
    ("distance error", "mm"),
)


class TrackHistory:
    """The last ``maxlen`` tracking frames, for the live time series (Figure 7(c-f)).

    Appended to by the control loop's event callback (O(1), never blocks for
    long); read as arrays by the viewer.
    """

    def __init__(self, maxlen: int = 900) -> None:
        self._lock = threading.Lock()
        self._rows: deque[tuple[float, ...]] = deque(maxlen=maxlen)

    def clear(self) -> None:
        with self._lock:
            self._rows.clear()

    def __len__(self) -> int:
        with self._lock:
            return len(self._rows)

    def append(
        self,
        t_s: float,
        desired: NDArray[np.floating],
        actual: NDArray[np.floating],
        error_m: float,
    ) -> None:
        """One frame: time [s], desired and actual (x [m], y [m], theta [rad]), x-y error [m]."""
        d = np.asarray(desired, dtype=np.float64)
        a = np.asarray(actual, dtype=np.float64)
        row = (
            float(t_s),
            d[0] * 1e3,
            a[0] * 1e3,
            d[1] * 1e3,
            a[1] * 1e3,
            float(np.degrees(d[2])),
            float(np.degrees(a[2])),
            float(error_m) * 1e3,
        )
        with self._lock:
            self._rows.append(row)

    def arrays(self) -> tuple[NDArray[np.float64], ...]:
        """(t [s], then one array per :data:`TRACK_SERIES` entry), all the same length."""
        with self._lock:
            rows = list(self._rows)
        if not rows:
            return tuple(np.zeros(0) for _ in range(1 + len(TRACK_SERIES)))
        a = np.asarray(rows, dtype=np.float64)
        return tuple(a[:, j].copy() for j in range(a.shape[1]))
