"""Progress and step events, and cooperative cancellation.

The experiment functions never draw or print; they report through two
optional callbacks and stop when asked:

* ``progress(Progress)`` — coarse progress of a stage (acquisition, fitting,
  trials, tracking frames), for a progress bar.
* ``on_step(event)`` — one :class:`TrialStep` per positioning trial or one
  :class:`TrackStep` per tracking frame, for a live view.
* ``cancel`` — a :class:`threading.Event`; when it is set the function raises
  :class:`Cancelled` at the next check (between images, trials or frames).

Callbacks run on the experiment's own thread; a slow callback slows the
experiment, so a GUI should hand the event to its own loop and return.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "Cancelled",
    "Progress",
    "ProgressFn",
    "Stage",
    "StepFn",
    "TrackStep",
    "TrialStep",
    "check_cancel",
    "emit",
]

Stage = Literal["acquire", "fit", "save", "trials", "track", "bench"]


class Cancelled(Exception):
    """The experiment was cancelled through its ``cancel`` event."""


@dataclass(frozen=True)
class Progress:
    """Progress of one stage.

    Attributes
    ----------
    stage : {"acquire", "fit", "save", "trials", "track", "bench"}
    done, total : int
        Units of work finished and in all (images, trials, frames, experiments).
    message : str
        Short human-readable detail (e.g. the experiment name in a bench).
    """

    stage: Stage
    done: int
    total: int
    message: str = ""

    @property
    def fraction(self) -> float:
        """``done / total`` in [0, 1] (1 when ``total`` is 0)."""
        return 1.0 if self.total <= 0 else min(1.0, self.done / self.total)


@dataclass(frozen=True)
class TrialStep:
    """One iteration of one positioning trial.

    Attributes
    ----------
    trial : int
        Trial index (0-based).
    iteration : int
        0 for the single-shot estimate, then 1, 2, ... in closed loop.
    q_true : ndarray of shape (4,)
        True hand displacement (x, y, z [m], theta [rad]) before this move.
    q_estimate : ndarray of shape (m,)
        The located displacement over the model's DOFs (m, rad).
    distance : float
        d of eq. (15), distance of the projection to the manifold.
    in_range : bool
        False if the image was judged out of the learned range (not acted on).
    q_after : ndarray of shape (4,)
        True hand displacement after the move (= ``q_true`` if not acted on).
    rejected_fraction : float or None
        Robust locate (``PositionConfig.robust``): the fraction of the window's
        pixels rejected as outliers for this estimate, in [0, 1]; None otherwise.
    """

    trial: int
    iteration: int
    q_true: np.ndarray
    q_estimate: np.ndarray
    distance: float
    in_range: bool
    q_after: np.ndarray
    rejected_fraction: float | None = None


@dataclass(frozen=True)
class TrackStep:
    """One camera frame of a tracking run.

    Attributes
    ----------
    frame : int
    t_s : float
        Simulated time of the frame [s].
    desired : ndarray of shape (3,)
        Where the desired pose is (x [m], y [m], theta [rad]), in the rest frame.
    actual : ndarray of shape (3,)
        Where the hand is (x, y, theta), same frame.
    reference : ndarray of shape (3,)
        The reference sent to the joint controller this frame.
    estimate : ndarray of shape (3,)
        The measured desired pose from the (delayed) located image; NaN if none yet.
    distance : float
        d of eq. (15) for the image captured this frame.
    lost : bool
        True if ``distance`` exceeded the lost threshold (the robot holds).
    error_m : float
        Euclidean x-y distance between hand and desired pose [m].
    cycle_s : float
        Wall-clock time of render + locate + control this frame [s].
    window : ndarray of shape (H, W) uint8 or None
        The window captured this frame (not a copy: do not modify).
    rejected_fraction : float or None
        Robust locate (``TrackConfig.robust``): the fraction of this frame's
        window rejected as outliers, in [0, 1]; None otherwise.
    """

    frame: int
    t_s: float
    desired: np.ndarray
    actual: np.ndarray
    reference: np.ndarray
    estimate: np.ndarray
    distance: float
    lost: bool
    error_m: float
    cycle_s: float
    window: np.ndarray | None = None
    rejected_fraction: float | None = None


ProgressFn = Callable[[Progress], None]
StepFn = Callable[[TrialStep], None] | Callable[[TrackStep], None]


def check_cancel(cancel: threading.Event | None) -> None:
    """Raise :class:`Cancelled` if ``cancel`` is set."""
    if cancel is not None and cancel.is_set():
        raise Cancelled("cancelled")


def emit(
    progress: ProgressFn | None, stage: Stage, done: int, total: int, message: str = ""
) -> None:
    """Call ``progress`` with a :class:`Progress` if it is given."""
    if progress is not None:
        progress(Progress(stage, done, total, message))
