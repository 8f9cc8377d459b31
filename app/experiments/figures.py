"""PNG figures of a run (matplotlib, Agg backend; never shown on screen).

* :func:`plot_position_histogram` — histogram of absolute positioning error
  (mm), as the paper's Fig. 5(c,d) and 6(c,d); a second panel for theta (deg).
* :func:`plot_tracking` — desired vs actual x(t), y(t), theta(t) and the
  distance error (with d(t) and lost frames), as Fig. 7(c-f).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    from .positioning import PositionResult
    from .tracking import TrackResult

__all__ = ["plot_position_histogram", "plot_tracking"]


def plot_position_histogram(
    result: PositionResult, path: str | os.PathLike[str], *, title: str | None = None
) -> Path:
    """Write the error histogram(s) of a positioning run to ``path`` (PNG)."""
    path = Path(path)
    has_theta = result.has_theta
    fig, axes = plt.subplots(1, 2 if has_theta else 1, figsize=(9 if has_theta else 5, 3.6))
    axes = np.atleast_1d(axes)
    e = result.translation_errors_mm
    ax = axes[0]
    if e.size:
        ax.hist(e, bins=40, color="#3b6ea5", edgecolor="white", linewidth=0.4)
        ax.axvline(e.mean(), color="k", ls="--", lw=1, label=f"mean {e.mean():.4f} mm")
        # a fixed corner: matplotlib's "best" searches over every bar and warns when the
        # search takes over a second (a loaded machine, a thousand trials)
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("absolute positioning error [mm]")
    ax.set_ylabel("trials")
    if has_theta:
        r = result.rotation_errors_deg
        ax = axes[1]
        if r.size:
            ax.hist(r, bins=40, color="#a55b3b", edgecolor="white", linewidth=0.4)
            ax.axvline(r.mean(), color="k", ls="--", lw=1, label=f"mean {r.mean():.4f} deg")
            ax.legend(fontsize=8, loc="upper right")
        ax.set_xlabel("absolute rotation error [deg]")
    lc = result.learn_config
    fig.suptitle(
        title
        or (
            f"{lc.scene}: {'x'.join(map(str, lc.grid))} grid, {lc.dims}-D, "
            f"{result.config.mode.replace('_', '-')}, {len(result.records)} trials"
            f" ({result.out_of_range} out of range)"
        ),
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_tracking(
    result: TrackResult, path: str | os.PathLike[str], *, title: str | None = None
) -> Path:
    """Write the tracking plots (desired vs actual x, y, theta; error and d) to ``path``."""
    path = Path(path)
    t = result.t_s
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    for ax, j, name, scale, unit in (
        (axes[0, 0], 0, "x", 1e3, "mm"),
        (axes[0, 1], 1, "y", 1e3, "mm"),
        (axes[1, 0], 2, "theta", 180 / np.pi, "deg"),
    ):
        ax.plot(t, result.desired[:, j] * scale, color="k", lw=1.2, label="desired (object)")
        ax.plot(
            t, result.actual[:, j] * scale, color="#d0552a", lw=1, ls="--", label="actual (robot)"
        )
        ax.set_ylabel(f"{name} [{unit}]")
        ax.legend(fontsize=8, loc="upper left")  # a fixed corner, as the histograms
    ax = axes[1, 1]
    ax.plot(t, result.error_m * 1e3, color="#3b6ea5", lw=1, label="distance error [mm]")
    ax.set_ylabel("distance error [mm]")
    lost = result.lost
    if lost.any():
        ax.plot(t[lost], result.error_m[lost] * 1e3, "rx", ms=4, label="lost frame")
    ax2 = ax.twinx()
    ax2.plot(t, result.distance, color="#888888", lw=0.7, alpha=0.7)
    ax2.axhline(result.lost_threshold, color="#888888", ls=":", lw=0.8)
    ax2.set_ylabel("d (eq. 15), threshold dotted", color="#666666")
    ax.legend(fontsize=8, loc="upper right")
    for a in axes[1]:
        a.set_xlabel("time [s]")
    js = result.to_json(series=False)
    fig.suptitle(
        title
        or (
            f"tracking at {js['speed_mm_s']:.0f} mm/s, {js['frame_rate_hz']:.0f} Hz, "
            f"delay {js['delay_frames']} frame(s), {js['controller']}: "
            f"RMS {js['rms_distance_error_mm']:.3f} mm, lost {js['lost_frames']}"
        ),
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
