"""The status line's texts: estimates, errors and summaries, formatted for the page."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.experiments.stats import axis_means

__all__ = [
    "DOF_INDEX",
    "StatusLine",
    "batch_summary",
    "fmt_q",
    "fmt_value",
    "insert_status",
    "pick",
    "position_status",
    "robust_note",
    "short",
    "track_done_status",
    "track_step_status",
]


class StatusLine:
    """The page's status line, written by jobs directly and by the view thread from frames.

    A frame carries the status of the moment it was made, numbered; a job's own
    message (``set``) bumps the number, and a frame's text is written only if its
    number is still current. Check and write happen under one lock: the view
    thread spends milliseconds to seconds (under load) drawing a frame's images, and
    a job's "Tracking stopped" written meanwhile must not be overwritten by the
    frame's older "Tracking: estimate ..." afterwards.
    """

    def __init__(self, markdown: Any) -> None:
        self._markdown = markdown
        self._lock = threading.Lock()
        self._seq = 0
        self.text = ""

    @property
    def seq(self) -> int:
        """The current status number (a frame made now carries it)."""
        return self._seq

    def set(self, text: str) -> None:
        """Show ``text``; frames made before this call no longer write their status."""
        with self._lock:
            self._seq += 1
            self.text = text
            self._markdown.content = text

    def offer(self, text: str, seq: int) -> bool:
        """Show a frame's ``text`` if no newer status was set since ``seq``; True if shown."""
        with self._lock:
            if seq != self._seq:
                return False
            self.text = text
            self._markdown.content = text
            return True


#: Index of each DOF in the engine's full pose q = (x, y, z, theta[, rx, ry, rz]).
DOF_INDEX = {"x": 0, "y": 1, "z": 2, "theta": 3, "rx": 4, "ry": 5, "rz": 6}
#: The DOFs that are angles (rad in the engine, deg on the page).
ANGLES = ("theta", "rx", "ry", "rz")


def pick(q_full: NDArray[np.float64], dofs: tuple[str, ...]) -> NDArray[np.float64]:
    """The entries of a full pose (4,) or (7,) for ``dofs``."""
    return np.array([q_full[DOF_INDEX[d]] for d in dofs])


def fmt_q(q: NDArray[np.floating], dofs: tuple[str, ...]) -> list[str]:
    """``["x = +1.234 mm", "θ = -0.500 deg"]`` for a pose in metres and radians."""
    out = []
    for d, v in zip(dofs, np.asarray(q, dtype=np.float64), strict=False):
        name = "θ" if d == "theta" else d
        if not np.isfinite(v):
            out.append(f"{name} = –")
        elif d in ANGLES:
            out.append(f"{name} = {math.degrees(v):+.3f} deg")
        else:
            out.append(f"{name} = {v * 1e3:+.3f} mm")
    return out


def fmt_value(v: Any) -> str:
    """A number with three decimals, or a dash for None."""
    return "–" if v is None else f"{float(v):.3f}"


def robust_note(fraction: float, qualifier: str = "") -> str:
    """The status-line note of a robust locate, e.g. "robust: 12% of the window rejected"."""
    if fraction <= 0:
        return "robust: no pixels rejected"
    return f"robust: {qualifier}{100 * fraction:.0f}% of the window rejected"


def short(summary: Any, limit: int = 400) -> str:
    """``str(summary)`` cut to ``limit`` characters."""
    text = str(summary)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def position_status(rec: Any, dofs: tuple[str, ...]) -> str:
    """The status of one positioning trial (:class:`app.experiments.positioning.TrialRecord`)."""
    first = rec.steps[0] if rec.steps else None
    lines = []
    if first is not None:
        est = ", ".join(fmt_q(first.q_estimate, dofs))
        start = ", ".join(fmt_q(pick(rec.q_start, dofs), dofs))
        lines.append(f"Start: {start}")
        lines.append(
            f"Estimate: {est} · d = {first.distance:.4g} · "
            f"{'in range' if first.in_range else '**out of learned range** (not acted on)'}"
        )
    err = f"Error after {rec.iterations} move(s): **{rec.translation_error_m * 1e3:.3f} mm**"
    if any(d in ANGLES for d in dofs):
        err += f", {math.degrees(rec.rotation_error_rad):.3f} deg"
    lines.append(err)
    if rec.rejected_fractions:
        lines.append(robust_note(rec.rejected_fractions[0]))
    return "  \n".join(lines)


def insert_status(result: Any, task: Any, clearance_m: float) -> str:
    """The status of one insertion (:class:`rig.insertion.InsertionResult` of ``task``)."""
    words = {
        "success": "**inserted**", "jam": "**jammed**", "miss": "**missed the hole** (on its rim)",
        "top_face": "**landed on the top face**", "no_contact": "**touched nothing**",
    }  # fmt: skip
    off = math.hypot(*result.lateral_offset_m) * 1e3
    return "  \n".join([
        f"Insert the {task.name} at {clearance_m * 1e3:g} mm clearance: "
        f"{words.get(result.outcome, result.outcome)}",
        f"Offset from the axis {off:.3f} mm · depth {result.depth_m * 1e3:.2f} of "
        f"{task.depth_m * 1e3:.1f} mm · peak force {result.peak_force_n:.1f} N · "
        f"{result.wall_s:.2f} s",
    ])  # fmt: skip


def batch_summary(report: dict[str, Any]) -> str:
    """The summary of a batch of trials (``PositionResult.to_json()``)."""
    t = report["translation_error_mm"]
    text = (
        f"**{report['trials']} trials** ({report['mode'].replace('_', '-')}): error "
        f"mean {fmt_value(t.get('mean'))} mm, p95 {fmt_value(t.get('p95'))} mm, "
        f"std {fmt_value(t.get('std'))} mm, median {fmt_value(t.get('median'))} mm, "
        f"max {fmt_value(t.get('max'))} mm; out of range {report['out_of_range']}; "
        f"locate {fmt_value(report['locate_ms'].get('median'))} ms"
    )
    if "rotation_error_deg" in report:
        r = report["rotation_error_deg"]
        # |theta| on the SCARA; on the arm the norm of its rotations (rx, ry, rz and theta)
        name = (
            "theta"
            if [d for d in report.get("dofs", ()) if d in ANGLES] == ["theta"]
            else "rotation"
        )
        text += f"; {name} mean {fmt_value(r.get('mean'))} deg, std {fmt_value(r.get('std'))} deg"
    axes = report.get("axis_error") or {}
    if len(axes) > 1 and t.get("mean") is not None:
        # the norms hide which DOF is off (in 6 DOF, the x - ry and y - rx diagonals)
        text += "; mean per DOF " + axis_means(axes, 3)
    rej = report.get("rejected_fraction")
    if rej and rej.get("mean") is not None:
        text += f"; {robust_note(rej['mean'], 'on average ')}"
    return text


def track_step_status(step: Any, loop_hz: float) -> str:
    """The status of one tracking frame (:class:`app.experiments.tracking.TrackStep`)."""
    est = ", ".join(fmt_q(np.asarray(step.estimate), ("x", "y", "theta")))
    return (
        f"Tracking: estimate {est} · d = {step.distance:.4g} · "
        f"{'**LOST: out of learned range** (holding)' if step.lost else 'in range'} · "
        f"error {step.error_m * 1e3:.3f} mm · loop {loop_hz:.1f} Hz"
    )


def track_done_status(summary: dict[str, Any], loop_hz: float) -> str:
    """The status at the end of a tracking run (``TrackResult.to_json()``)."""
    done = (
        f"Tracking done: RMS error {fmt_value(summary.get('rms_distance_error_mm'))} mm, "
        f"lost frames {summary.get('lost_frames')}, loop {loop_hz:.1f} Hz"
    )
    rej = summary.get("rejected_fraction")
    if rej:
        done += f"; {robust_note(rej['mean'], 'on average ')}"
    return done
