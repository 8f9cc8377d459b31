"""Positioning trials (the paper's "Positioning Experiments", Fig. 5(c,d), 6(c,d)).

One trial: displace the robot by a random q uniform in the learned box, take
the window image, locate it on the manifold (eq. 14-15), move by minus the
estimate, and measure where the hand ends relative to the desired pose.
Single-shot mode makes one estimate and one move (the paper's protocol);
closed-loop mode repeats until the estimate is below a tolerance or
``max_iterations`` moves were made.  An image judged out of the learned range
(d above the model's threshold, or the optimum clamped at the box edge) is
reported and never acted on.  With ``config.robust`` the occlusion-tolerant
``model.locate_robust`` is used, and a result it does not trust counts as out
of range.

Trials run on a pool of worker processes, each with its own ``rig.World`` and
the model loaded from file; trial i draws its displacement from
``default_rng([seed, i])`` so the displacements do not depend on the pool.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import tempfile
import threading
import time
import weakref
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import rig
from app.devices import Camera, DeviceError, Robot, Unreachable
from app.devices.simulated import SimulatedRig
from eigenspace.location import BOX_TOLERANCE_STEPS
from eigenspace.threads import blas_threads, limit_process_blas_threads

from .config import ANGLE_DOFS, LearnConfig, PositionConfig, Precision, config_to_dict
from .errors import ConfigError, ModelMismatch
from .events import ProgressFn, TrialStep, check_cancel, emit
from .learning import (
    DOF_INDEX,
    LEARNABILITY_KEY,
    LoadedModel,
    box_matrix,
    config_of,
    load_model,
    rig_config,
    to_full_q,
    weak_warning,
)
from .move_fusion import MoveFusion, fuse_stages
from .stats import axis_error, in_report_units, summary

__all__ = [
    "PositionResult",
    "TrialRecord",
    "in_learned_range",
    "locate",
    "position",
    "run_trial",
    "trial_displacement",
]

_CHUNK = 20


@dataclass(frozen=True)
class TrialRecord:
    """One trial.

    Attributes
    ----------
    index : int
    q_start : ndarray of shape (4,) or (7,)
        Initial true displacement (m, rad): x, y, z, theta (and rx, ry, rz on the arm).
    q_end : ndarray of shape (4,) or (7,)
        Final true displacement after the moves (m, rad): the positioning error.
    translation_error_m : float
        ||(x, y, z)|| of ``q_end`` [m].
    rotation_error_rad : float
        |theta| of ``q_end`` [rad] (the norm of theta, rx, ry, rz on the arm).
    iterations : int
        Moves made (0 if the first image was out of range).
    out_of_range : bool
        An image of this trial was out of range; the robot held there.
    locate_s : tuple of float
        Wall-clock time of each locate call [s].
    distances : tuple of float
        d of each located image.
    steps : tuple of TrialStep
    rejected_fractions : tuple of float
        Robust mode: the fraction of the window rejected as outliers, per
        locate call (empty otherwise).
    """

    index: int
    q_start: np.ndarray
    q_end: np.ndarray
    translation_error_m: float
    rotation_error_rad: float
    iterations: int
    out_of_range: bool
    locate_s: tuple[float, ...]
    distances: tuple[float, ...]
    steps: tuple[TrialStep, ...]
    rejected_fractions: tuple[float, ...] = ()
    predicted_std: tuple[float, ...] = ()  # first estimate's std per DOF (m, rad), if known


def _on_edge(q: np.ndarray, half_range: np.ndarray) -> bool:
    # the optimum sits on the box boundary: the true q is probably beyond it
    return bool(np.any(np.abs(q) >= half_range * (1 - 1e-9)))


def in_learned_range(
    location: Any, half_range: Any, threshold: float | None = None, *, clamped_ok: bool = False
) -> bool:
    """Whether a located image may be acted on.

    False if the model says it is out of range (d above its threshold, eq. 15),
    if a robust result (``RobustLocation``) is not trusted, if d exceeds ``threshold``
    (when given), or if the estimate sits on the learned box's boundary (the optimum was
    clamped: the true q is likely beyond) and not ``clamped_ok`` (:func:`clamp_calibrated`).
    """
    if not bool(location.in_range) or not bool(getattr(location, "trusted", True)):
        return False
    if threshold is not None and float(location.distance) > threshold:
        return False
    return clamped_ok or not _on_edge(np.asarray(location.q, float), np.asarray(half_range, float))


def clamp_calibrated(model: Any) -> bool:
    """Whether ``model``'s own box test was set on held-out views up to its box's faces.

    Its ``box_tolerance`` then exceeds the default
    (:func:`app.experiments.learning.calibrate_on_held_out` with ``held_out_fraction``
    1): in-box views that it clamps to a face are in range by its own test, which
    :func:`in_learned_range` then trusts instead of its boundary rule.
    """
    return float(getattr(model, "box_tolerance", 0.0)) > BOX_TOLERANCE_STEPS


def cascade_stages(fine_model: Any) -> tuple[Any, ...]:
    """The fine stages of a cascade, coarse to fine: () for None, one model, or a sequence."""
    if fine_model is None:
        return ()
    if isinstance(fine_model, tuple | list):
        return tuple(fine_model)
    return (fine_model,)


def model_half_range(model: Any) -> np.ndarray:
    """Half-width of a model's own learned box per DOF (its manifold's bounds, about q = 0)."""
    man = model.manifold
    return np.minimum(-np.asarray(man.lower, float), np.asarray(man.upper, float))


#: How far [in box half-widths] an estimate may lie beyond a shaped stage's box.
SHAPED_BOX_TOLERANCE = 0.05
_BOX_INVERSE: weakref.WeakKeyDictionary[Any, np.ndarray | None] = weakref.WeakKeyDictionary()


def in_shaped_box(model: Any, q: Any) -> bool:
    """Whether q (m,) lies in the model's box when that box is along other axes than the DOFs.

    A shaped cascade stage (``LearnConfig.box_axes``, :mod:`app.experiments.dof_bench`)
    learned the box {B u : |u| <= 1}; the corners of its bounding box (which the
    refinement and :func:`in_learned_range` use) are extrapolation.  True for any
    other model.
    """
    try:
        inv = _BOX_INVERSE[model]
    except (KeyError, TypeError):
        inv = None
        try:
            cfg = config_of(model)
        except (ModelMismatch, ConfigError):  # no learn config in its metadata: no shaped box
            cfg = None
        if cfg is not None and cfg.box_axes is not None:
            inv = np.linalg.inv(box_matrix(cfg))
        try:
            _BOX_INVERSE[model] = inv
        except TypeError:
            pass
    if inv is None:
        return True
    return bool(np.max(np.abs(inv @ np.asarray(q, float))) <= 1.0 + SHAPED_BOX_TOLERANCE)


def locate_cascade(
    model: Any,
    stages: tuple[Any, ...],
    image: np.ndarray,
    robust: bool = False,
    precision: Precision = "float64",
) -> tuple[Any, float | None]:
    """Locate with the cascade's stages, coarse to fine, else ``model``.

    The first stage locates the image; each next stage is tried only while the
    estimate so far lies within (1 + :data:`DESCENT_SLACK`) x that stage's box,
    and decides if it passes its own tests (:func:`in_learned_range`, its shaped
    box).  The last stage to pass decides; when the first stage already fails,
    ``model`` decides.  The first stage's shaped box is held to the descent's slack
    (:func:`_may_hold`), not to :data:`SHAPED_BOX_TOLERANCE`: after the coarse model's
    move the pose may lie beyond it, and the alternative is the coarse model again,
    whose move (its gain, :func:`move_of`) leaves the weak axes where they are.
    """
    loc, frac, _ = locate_cascade_stage(model, stages, image, robust, precision)
    return loc, frac


#: How far beyond a stage's box [in its half-widths] the estimate of the stage before
#: it may lie for the stage to be tried (:func:`locate_cascade`).  The smallest boxes
#: are a few microns wide, and an image from tens of microns beyond one may still give
#: an estimate inside it that passes its tests (bench dof, arm6, 200 starts at seed 0:
#: the last stage accepted views 20-90 um off, stage 6 one 53 um off and moved it 10
#: um); the stage before, whose box holds such a view, says where it is.  Chosen on
#: 200 starts at seed 1, apart from the reported seed 0 (arm6, within target: slack 0
#: 93 %, 0.25 94 %, 0.5 94.5 %).
DESCENT_SLACK = 0.5


def _may_hold(stage: Any, q: np.ndarray) -> bool:
    """Whether q (m,) lies within (1 + DESCENT_SLACK) x the stage's box (bounding and shaped)."""
    grow = 1.0 + DESCENT_SLACK
    if np.any(np.abs(q) > grow * model_half_range(stage)):
        return False
    return in_shaped_box(stage, q / grow)


def locate_cascade_stage(
    model: Any,
    stages: tuple[Any, ...],
    image: np.ndarray,
    robust: bool = False,
    precision: Precision = "float64",
) -> tuple[Any, float | None, Any]:
    """:func:`locate_cascade`, and the model (stage or ``model``) that decided."""
    return locate_cascade_path(model, stages, image, robust, precision)[-1]


def locate_cascade_path(
    model: Any,
    stages: tuple[Any, ...],
    image: np.ndarray,
    robust: bool = False,
    precision: Precision = "float64",
) -> list[tuple[Any, float | None, Any]]:
    """(location, rejected fraction, stage) of each stage that passed, coarse to fine
    (:func:`locate_cascade`; the last decides), or ``model``'s alone."""
    path: list[tuple[Any, float | None, Any]] = []
    for stage in stages:
        if path and not _may_hold(stage, np.asarray(path[-1][0].q, float)):
            break
        loc, frac = locate(stage, centred_for(stage, image), robust, precision)
        q = np.asarray(loc.q, float)
        boxed = in_shaped_box(stage, q) if path else _may_hold(stage, q)
        if not (boxed and in_learned_range(loc, model_half_range(stage))):
            break
        path.append((loc, frac, stage))
    if path:
        return path
    loc, frac = locate(model, image, robust, precision)
    return [(loc, frac, model)]


#: Model metadata key of the move gain G (m, m): a move is -G q_hat instead of -q_hat.
MOVE_GAIN_KEY = "move_gain"


def move_of(model: Any, q: np.ndarray) -> np.ndarray:
    """The displacement to undo for an estimate q (m,) of ``model``: G q with the model's
    move gain (``metadata[MOVE_GAIN_KEY]``), or q itself.

    A gain projects out the directions along which the model's held-out error is
    not below the spread of its inputs (``bench dof``: the six-axis arm's coarse
    model cannot tell x - ry or y - rx apart, and moving along them would throw the
    pose out of the next stage's box); the next stage of a cascade resolves them.
    """
    gain = (getattr(model, "metadata", None) or {}).get(MOVE_GAIN_KEY)
    if gain is None:
        return q
    return np.asarray(gain, dtype=float) @ q


def locate(
    model: Any, image: np.ndarray, robust: bool = False, precision: Precision = "float64"
) -> tuple[Any, float | None]:
    """``model.locate(image)``, or ``model.locate_robust(image)`` when ``robust``.

    ``precision`` (``PositionConfig.precision``) is passed to a plain locate when it is
    not float64, so that a model without the argument still locates in float64; the
    robust locate has no float32 path and ignores it.

    Returns
    -------
    location : Location or RobustLocation
        Either has ``q``, ``distance``, ``in_range``; judge it with
        :func:`in_learned_range` (which also rejects an untrusted robust result).
    rejected_fraction : float or None
        Fraction of the (H, W) window rejected as outliers (None if not robust).
    """
    if not robust:
        if precision == "float64":
            return model.locate(image), None
        return model.locate(image, precision=precision), None
    loc = model.locate_robust(image)
    return loc, float(loc.rejected_fraction)


def centred_for(model: Any, image: np.ndarray) -> np.ndarray:
    """The centred part of ``image`` that ``model`` takes (its ``input_shape``), or ``image``.

    A cascade whose coarse model's window follows the object (a margin around it,
    :mod:`eigenspace.registered`) renders the larger image; its fixed-window stages see
    the centre of it, the window they were learned on.
    """
    shape = getattr(model, "input_shape", None)
    if shape is None or image.shape[:2] == tuple(shape):
        return image
    h, w = (int(v) for v in shape)
    big_h, big_w = image.shape[:2]
    if big_h < h or big_w < w or (big_h - h) % 2 or (big_w - w) % 2:
        return image  # the model's own shape check names the mismatch
    oy, ox = (big_h - h) // 2, (big_w - w) // 2
    return image[oy : oy + h, ox : ox + w]


def trial_displacement(learn: LearnConfig, config: PositionConfig, index: int) -> np.ndarray:
    """The (4,) start displacement of trial ``index``: uniform in the (scaled) learned box."""
    half = np.asarray(learn.half_range)
    rng = np.random.default_rng([config.seed, index])
    return to_full_q(
        rng.uniform(-1.0, 1.0, len(learn.dofs)) * half * config.range_fraction, learn.dofs
    )


def run_trial(
    robot: Robot,
    model: Any,
    learn: LearnConfig,
    config: PositionConfig,
    index: int,
    q_start: np.ndarray | None = None,
    fine_model: Any = None,
    *,
    camera: Camera | None = None,
) -> TrialRecord:
    """Run trial ``index`` with a robot and its camera (see the module docstring).

    Parameters
    ----------
    robot : app.devices.Robot
        A robot (``SimulatedRig`` of the model's scene, owned by the calling
        thread, or a real one); also the camera unless ``camera`` is given.
        Errors are measured from its ``hand_q`` (true pose in the simulator,
        the joint readings on a real robot).
    model : eigenspace model
    learn : LearnConfig
        The config the model was learned with (DOFs, box).
    config : PositionConfig
    index : int
        Trial index (seeds the displacement).
    q_start : ndarray of shape (4,) or (7,), optional
        Use this start displacement (m, rad; the full q of :func:`to_full_q`) instead of
        the seeded random one.
    fine_model : eigenspace model or sequence of them, optional
        Used instead of ``model`` after the first move (closed loop, coarse to
        fine): a sequence is a cascade of smaller boxes, coarse to fine, tried in
        that order while each estimate fits the next stage's box; the last stage
        to pass its own tests decides (:func:`locate_cascade`), and when the first
        judges the image out of range, ``model`` does.
    camera : app.devices.Camera, optional
        The camera on the hand (default: ``robot``, which is then both).
    """
    cam: Camera = camera if camera is not None else robot  # type: ignore[assignment]
    stages = cascade_stages(fine_model)
    dofs = learn.dofs
    half = np.asarray(learn.half_range)
    q_start = (
        trial_displacement(learn, config, index)
        if q_start is None
        else np.asarray(q_start, float).reshape(-1).copy()
    )
    robot.move_to(q_start)
    commanded = q_start.copy()  # the robot knows what it commanded, not where it truly is
    moves_allowed = 1 if config.mode == "single_shot" else config.max_iterations
    iterations, out_of_range = 0, False
    locate_s: list[float] = []
    distances: list[float] = []
    steps: list[TrialStep] = []
    rejected: list[float] = []
    predicted: tuple[float, ...] = ()
    fusion = MoveFusion(len(dofs)) if config.fuse_moves else None
    rot_j = [j for j, d in enumerate(dofs) if d in ANGLE_DOFS]
    trans_j = [j for j, d in enumerate(dofs) if d not in ANGLE_DOFS]
    while True:
        image = cam.window()
        t0 = time.perf_counter()
        path: list[tuple[Any, float | None, Any]] = []
        if iterations == 0 or not stages:
            loc, frac = locate(model, image, config.robust, config.precision)
            used = model
        else:
            path = locate_cascade_path(model, stages, image, config.robust, config.precision)
            loc, frac, used = path[-1]
        if frac is not None:
            rejected.append(frac)
        locate_s.append(time.perf_counter() - t0)
        cov = getattr(loc, "covariance", None)
        if not steps and cov is not None:  # the single-shot estimate's own uncertainty
            predicted = tuple(float(v) for v in np.sqrt(np.clip(np.diag(cov), 0.0, None)))
        distances.append(float(loc.distance))
        # the learned DOFs say whether the arm's turn about the vertical reads as theta or rz
        q_true = np.asarray(robot.hand_q(dofs), float)
        est = np.asarray(loc.q, float)
        # judged against the box of the model that decided: a shaped cascade stage's box
        # may reach beyond the coarse one's along the axes the coarse model leaves alone
        ok = (in_learned_range(loc, half, clamped_ok=clamp_calibrated(model)) if used is model
              else in_learned_range(loc, model_half_range(used)))  # fmt: skip
        if config.fuse_stages and ok and len(path) > 1:
            est = fuse_stages([(np.asarray(p[0].q, float), p[2]) for p in path])
        if fusion is not None and ok:
            est = fusion.update(est, used)
        converged = False
        if ok and iterations > 0:
            small_t = float(np.linalg.norm(est[trans_j])) <= config.tolerance_m
            small_r = float(np.linalg.norm(est[rot_j])) <= config.tolerance_rad
            converged = small_t and small_r
        act = ok and not converged and iterations < moves_allowed
        if act:
            commanded = commanded - to_full_q(move_of(used, est), dofs)
            robot.move_to(commanded)
            iterations += 1
            if fusion is not None:
                fusion.moved()
        q_after = np.asarray(robot.hand_q(dofs), float)
        steps.append(
            TrialStep(index, len(steps), q_true, est, float(loc.distance), ok, q_after, frac)
        )
        if not ok:
            out_of_range = True
        if not act:
            break
        if iterations >= moves_allowed and config.mode == "single_shot":
            break
    q_end = np.asarray(robot.hand_q(dofs), float)
    return TrialRecord(
        index=index,
        q_start=q_start,
        q_end=q_end,
        translation_error_m=float(np.linalg.norm(q_end[:3])),
        # |theta| on the SCARA; on the arm the norm of (theta, rx, ry, rz)
        rotation_error_rad=float(np.linalg.norm(q_end[3:])),
        iterations=iterations,
        out_of_range=out_of_range,
        locate_s=tuple(locate_s),
        distances=tuple(distances),
        steps=tuple(steps),
        rejected_fractions=tuple(rejected),
        predicted_std=predicted,
    )


@dataclass(frozen=True)
class PositionResult:
    """All trials of a positioning run and their statistics.

    ``to_json()`` gives the documented report: ``trials``, ``mode``,
    ``translation_error_mm`` and ``rotation_error_deg`` (``mean``, ``std``,
    ``median``, ``p95``, ``max``; over the trials that were acted on; the
    rotation is |theta| on the SCARA, the norm of theta, rx, ry, rz on the arm),
    ``axis_error`` (the same statistics of |error| per learned DOF, keyed by
    its name, mm or deg),
    ``out_of_range``, ``iterations``, ``locate_ms`` {``median``, ``mean``, ``p95``},
    ``errors`` (per trial), ``elapsed_s``; ``stop_reason`` when a robot
    refused or stopped answering before the last trial (the trials before it kept).
    """

    config: PositionConfig
    learn_config: LearnConfig
    records: tuple[TrialRecord, ...]
    elapsed_s: float
    coarse_to_fine: bool = False
    learnability: dict[str, Any] | None = None  # the model's learnability report (JSON form)
    warning: str | None = None  # the model's --allow-weak warning
    stop_reason: str | None = None  # why a run on a robot ended before its last trial

    @property
    def has_theta(self) -> bool:
        """Whether the model learned a rotation (theta, or rx, ry, rz on the arm)."""
        return any(d in ANGLE_DOFS for d in self.learn_config.dofs)

    @property
    def acted(self) -> tuple[TrialRecord, ...]:
        """Trials whose first image was in range (the robot moved)."""
        return tuple(r for r in self.records if r.iterations > 0)

    @property
    def translation_errors_mm(self) -> np.ndarray:
        return np.array([r.translation_error_m * 1e3 for r in self.acted])

    @property
    def rotation_errors_deg(self) -> np.ndarray:
        return np.array([math.degrees(r.rotation_error_rad) for r in self.acted])

    @property
    def out_of_range(self) -> int:
        return sum(r.out_of_range for r in self.records)

    @property
    def rejected_fractions(self) -> np.ndarray:
        """Robust mode: rejected fraction of every locate call of every trial."""
        return np.array([f for r in self.records for f in r.rejected_fractions], float)

    def axis_error(self) -> dict[str, dict[str, float | None]]:
        """Per learned DOF: mean/std/median/p95/max of the final |error| [mm / deg] (acted trials)."""
        dofs = self.learn_config.dofs
        err = np.array([[r.q_end[DOF_INDEX[d]] for d in dofs] for r in self.acted], float)
        return axis_error(err.reshape(-1, len(dofs)), dofs)

    def measured_std(self) -> dict[str, float | None]:
        """Std of the final error per learned DOF [mm / deg] over the acted trials."""
        out: dict[str, float | None] = {}
        for d in self.learn_config.dofs:
            e = np.array([_dof_error(r, d) for r in self.acted])
            out[d] = float(e.std()) if e.size > 1 else None
        return out

    def predicted_std(self) -> dict[str, float] | None:
        """Mean over the acted trials of the first estimate's predicted std per DOF
        (``Location.covariance``) [mm / deg], or None when the model gives none."""
        rows = [r.predicted_std for r in self.acted if r.predicted_std]
        if not rows:
            return None
        mean = np.mean(np.array(rows), axis=0)
        return {
            d: float(in_report_units(v, d))
            for d, v in zip(self.learn_config.dofs, mean, strict=True)
        }

    def to_json(self) -> dict[str, Any]:
        dofs = self.learn_config.dofs
        loc_ms = np.array([t * 1e3 for r in self.records for t in r.locate_s])
        its = np.array([r.iterations for r in self.records])
        out: dict[str, Any] = {
            "trials": len(self.records),
            "mode": self.config.mode,
            "coarse_to_fine": self.coarse_to_fine,
            "seed": self.config.seed,
            "dofs": list(self.learn_config.dofs),
            "translation_error_mm": summary(self.translation_errors_mm),
        }
        if self.has_theta:
            out["rotation_error_deg"] = summary(self.rotation_errors_deg)
        out["axis_error"] = self.axis_error()
        out.update(
            {
                "out_of_range": self.out_of_range,
                "acted": len(self.acted),
                "iterations": {
                    "mean": float(its.mean()) if its.size else None,
                    "max": int(its.max()) if its.size else None,
                },
                "locate_ms": {
                    "median": float(np.median(loc_ms)) if loc_ms.size else None,
                    "mean": float(loc_ms.mean()) if loc_ms.size else None,
                    "p95": float(np.percentile(loc_ms, 95)) if loc_ms.size else None,
                },
                "elapsed_s": self.elapsed_s,
                "robust": self.config.robust,
                "config": config_to_dict(self.config),
                "errors": [
                    {
                        "trial": r.index,
                        "start_mm": (r.q_start[:3] * 1e3).tolist(),
                        "start_deg": math.degrees(r.q_start[3]),
                        # signed, per learned DOF (the arm's rx, ry, rz are not in start_deg)
                        "start": _per_dof(r.q_start, dofs),
                        "error": _per_dof(r.q_end, dofs),
                        "translation_mm": r.translation_error_m * 1e3,
                        "rotation_deg": math.degrees(r.rotation_error_rad),
                        "iterations": r.iterations,
                        "out_of_range": r.out_of_range,
                        "distance": r.distances[0],
                        **(
                            {"rejected_fraction": r.rejected_fractions[0]}
                            if r.rejected_fractions
                            else {}
                        ),
                    }
                    for r in self.records
                ],
            }
        )
        out["measured_std"] = self.measured_std()
        predicted = self.predicted_std()
        if predicted is not None:
            out["predicted_std"] = predicted
        if self.learnability is not None:
            out["learnability"] = self.learnability
        if self.warning is not None:
            out["warning"] = self.warning
        if self.stop_reason is not None:
            out["stop_reason"] = self.stop_reason
        if self.config.robust:
            rf = self.rejected_fractions
            out["rejected_fraction"] = {
                "mean": float(rf.mean()) if rf.size else None,
                "max": float(rf.max()) if rf.size else None,
            }
        return out


def _per_dof(q: np.ndarray, dofs: Sequence[str]) -> dict[str, float]:
    """A full-width pose [m, rad] as {DOF: value} over ``dofs`` [mm, deg]."""
    return {d: float(in_report_units(q[DOF_INDEX[d]], d)) for d in dofs}


def _dof_error(record: TrialRecord, dof: str) -> float:
    """The trial's final error along ``dof`` [mm, or deg for an angle]."""
    return float(in_report_units(record.q_end[DOF_INDEX[dof]], dof))


# ---- worker pool ----------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _worker_init(
    model_path: str,
    rig_cfg: Any,
    fine_paths: tuple[str, ...] = (),
    assist: tuple[str, tuple[str, ...]] | None = None,
) -> None:
    # the worker only runs trials: one BLAS thread for its whole life (multithreaded
    # OpenBLAS under CPU contention turns a 0.2 ms locate into 15-25 ms)
    limit_process_blas_threads(1)
    loaded = load_model(model_path)
    if assist is not None:
        loaded = loaded.with_assist(load_model(assist[0]), assist[1])
    fine = tuple(load_model(p).model for p in fine_paths) or None
    model = loaded.trial_model
    for m in (model, *(fine or ())):
        m.warm_up()  # the compiled locate before the first trial, not in its timing
    world = SimulatedRig(rig.World(rig_cfg))
    _WORKER.update(model=model, learn=loaded.config, world=world, fine=fine)


def _worker_run(config: PositionConfig, indices: list[int]) -> list[TrialRecord]:
    w = _WORKER
    return [
        run_trial(w["world"], w["model"], w["learn"], config, i, fine_model=w["fine"])
        for i in indices
    ]


def _rig_for(loaded: LoadedModel, config: PositionConfig) -> Any:
    # the rig's seed also makes the object's texture, so it must stay the learning
    # seed; its sensor noise is a pure function of (seed, pose), so the results do
    # not depend on the pool size
    return rig_config(
        loaded.config,
        noise=config.noise,
        repeatability_m=config.repeatability_m,
    )


def position(
    model: LoadedModel | str | Path,
    config: PositionConfig,
    *,
    progress: ProgressFn | None = None,
    on_step: Any = None,
    cancel: threading.Event | None = None,
    robot: Robot | None = None,
    camera: Camera | None = None,
) -> PositionResult:
    """Run ``config.trials`` positioning trials with a learned model.

    In the model's simulated world by default (a pool of worlds); on ``robot``
    and ``camera`` (one after the other) when given.

    Parameters
    ----------
    model : LoadedModel or path
        A model from :func:`learn` / :func:`load_model`, or its file.
    config : PositionConfig
    progress : callable, optional
        :class:`Progress` events of stage ``"trials"``.
    on_step : callable, optional
        Called with every :class:`TrialStep` (in the caller's thread, as trials finish).
    cancel : threading.Event, optional
        Raises :class:`Cancelled` once set (pending trials are dropped).
    robot, camera : app.devices.Robot, app.devices.Camera, optional
        Run the trials on these instead of the simulator (``camera`` defaults
        to ``robot``).  A robot that refuses a move (``Unreachable``) or a
        device that stops answering (``DeviceError``) ends the run: the
        result holds the trials before it and the reason in ``stop_reason``.

    Returns
    -------
    PositionResult
    """
    loaded = model if isinstance(model, LoadedModel) else load_model(model)
    n = config.trials
    workers = config.workers or os.cpu_count() or 1
    workers = max(1, min(workers, math.ceil(n / _CHUNK)))
    records: list[TrialRecord] = []
    t0 = time.perf_counter()
    emit(progress, "trials", 0, n)

    def _take(recs: list[TrialRecord]) -> None:
        for r in recs:
            records.append(r)
            if on_step is not None:
                for s in r.steps:
                    on_step(s)
        emit(progress, "trials", len(records), n)

    # coarse to fine: the fine model only matters after the first move (closed loop)
    fine = loaded.fine if config.mode == "closed_loop" else None
    coarse = loaded.trial_model
    if robot is not None or workers == 1:
        for m in (coarse, *cascade_stages(fine)):
            m.warm_up()  # the compiled locate before the first trial, not in its timing
    stop_reason = None
    if robot is not None:
        with blas_threads(1):
            for i in range(n):
                check_cancel(cancel)
                try:
                    rec = run_trial(
                        robot, coarse, loaded.config, config, i, fine_model=fine,
                        camera=camera,
                    )  # fmt: skip
                except (DeviceError, Unreachable) as exc:
                    stop_reason = f"trial {i}: {exc}"
                    break
                _take([rec])
    elif workers == 1:
        with rig.World(_rig_for(loaded, config)) as world, blas_threads(1):
            sim = SimulatedRig(world)
            for i in range(n):
                check_cancel(cancel)
                _take([run_trial(sim, coarse, loaded.config, config, i, fine_model=fine)])
    else:
        tmp_dir = None
        path = loaded.path
        if path is None:
            tmp_dir = tempfile.TemporaryDirectory(prefix="eigenservo-")
            path = Path(loaded.model.save(Path(tmp_dir.name) / "model.npz"))
        stages = cascade_stages(fine)
        known = cascade_stages(loaded.fine_path)
        fine_paths: list[str] = []
        for k, stage in enumerate(stages):
            if len(known) == len(stages) and known[k] is not None:
                fine_paths.append(str(known[k]))
                continue
            if tmp_dir is None:
                tmp_dir = tempfile.TemporaryDirectory(prefix="eigenservo-")
            fine_paths.append(str(stage.save(Path(tmp_dir.name) / f"fine{k}.npz")))
        assist = None
        if loaded.assist is not None:
            assist_path = loaded.assist_path
            if assist_path is None:
                if tmp_dir is None:
                    tmp_dir = tempfile.TemporaryDirectory(prefix="eigenservo-")
                assist_path = Path(loaded.assist.save(Path(tmp_dir.name) / "assist.npz"))
            assist = (str(assist_path), loaded.assist_dofs)
        try:
            # spawn, not fork: the caller may be a GUI process with threads and a pybullet client
            ctx = mp.get_context("spawn")
            chunks = [list(range(i, min(n, i + _CHUNK))) for i in range(0, n, _CHUNK)]
            with ProcessPoolExecutor(
                workers,
                mp_context=ctx,
                initializer=_worker_init,
                initargs=(
                    str(path),
                    _rig_for(loaded, config),
                    tuple(fine_paths),
                    assist,
                ),
            ) as pool:
                try:
                    pending: set[Future[list[TrialRecord]]] = set()
                    it = iter(chunks)
                    # keep 2 chunks per worker in flight so cancel takes effect quickly
                    for chunk in it:
                        pending.add(pool.submit(_worker_run, config, chunk))
                        if len(pending) >= 2 * workers:
                            break
                    while pending:
                        done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                        check_cancel(cancel)
                        for fut in done:
                            _take(fut.result())
                            nxt = next(it, None)
                            if nxt is not None:
                                pending.add(pool.submit(_worker_run, config, nxt))
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
        finally:
            if tmp_dir is not None:
                tmp_dir.cleanup()
    records.sort(key=lambda r: r.index)
    meta = getattr(loaded.model, "metadata", {}) or {}
    return PositionResult(
        config, loaded.config, tuple(records), time.perf_counter() - t0, fine is not None,
        learnability=meta.get(LEARNABILITY_KEY), warning=weak_warning(loaded.model),
        stop_reason=stop_reason,
    )  # fmt: skip
