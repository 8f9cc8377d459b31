"""Insertion trials: position with a method, then insert the part (the paper's own proof).

The paper verifies its positioning by doing the task: a peg into the hole of
the hole-slot object, a chip into its holder on the circuit board.  One trial
here: start at a random displacement inside the learned box (the same starts
as ``position`` for the same seed), position the hand with the method, make
the taught approach move, and insert with the physics of
:mod:`rig.insertion`.

The part is fixed on the hand at the tool point (the gripper tip, on the
wrist-roll axis), hanging straight down: a part held by a simulated gripper
would slip in its fingers by amounts that have nothing to do with the
positioning under test.  The part lives in the physics cell only, so the
camera's images stay those the model was learned from.
The approach is *taught* once at the desired pose (q = 0): the move, in the
tool's frame, that brings the part's tip over the receptacle's axis
``start_gap_m`` above its top face.  After positioning the robot makes that
same move from wherever it is, so a residual x, y error shifts the part
directly and a residual theta error shifts it by theta times the approach's
lever arm (the tool point is some 45 mm from the hole), as on the real rig.

Methods: ``eigenspace`` (one estimate and one move), ``closed-loop``
(eigenspace, repeated), ``ecc`` (OpenCV ECC registration against the desired
image with the true calibration given, one move; ``app.peers``) and ``none``
(insert blind from the start pose).  A method that judges its image out of
range holds the hand and the trial is not inserted (``refused``).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import rig
from rig.insertion import (
    OUTCOMES,
    InsertionCell,
    InsertionConfig,
    InsertionResult,
    insertion_task,
)

from .config import InsertConfig, PositionConfig, PositionMode, config_to_dict
from .events import ProgressFn, check_cancel, emit
from .learning import LoadedModel, load_model, rig_config, to_full_q
from .positioning import run_trial, trial_displacement
from .stats import summary

__all__ = [
    "FAILURE_KINDS",
    "InsertResult",
    "InsertTrial",
    "Inserter",
    "insert_trials",
    "success_ci95",
]

#: failure kinds of a trial: the physical outcomes but success, and a refused positioning
FAILURE_KINDS: tuple[str, ...] = (*(o for o in OUTCOMES if o != "success"), "refused")


def success_ci95(successes: int, trials: int) -> tuple[float, float]:
    """Clopper-Pearson (exact) 95 % interval of a success rate (scipy's ``binomtest``)."""
    from scipy.stats import binomtest

    ci = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="exact")
    return float(ci.low), float(ci.high)


class Inserter:
    """Insertions from the hand's current pose in a :class:`rig.World` of a scene with a hole.

    Parameters
    ----------
    world : rig.World
        Owned by the calling thread (the constructor reads the desired pose and puts
        the hand back).
    config : rig.insertion.InsertionConfig, optional

    Raises
    ------
    ValueError
        If the world's scene has no hole or holder (``rig.insertion.insertion_task``).
    """

    def __init__(self, world: Any, config: InsertionConfig | None = None) -> None:
        self.world = world
        self.config = config or InsertionConfig()
        self.scene = str(world.config.scene)
        self.seed = int(world.config.seed)
        self.task0 = insertion_task(self.scene, self.seed, 1e-4)  # raises without a hole
        pos, wxyz = world.object_pose()
        self.T_world_object = rig.frames.matrix_from_pose(pos, rig.frames.wxyz_to_xyzw(wxyz))
        self._cells: dict[float, InsertionCell] = {}
        # the desired pose's tool frame, read at q = 0; the hand goes back where it was
        q_now = np.asarray(world.hand_q(), float)
        world.move_to(np.zeros(len(world.q_names)), teleport=True)
        T_world_tool0 = world.T_world_tool()
        world.move_to(q_now, teleport=True)
        # the part hangs from the tool point: its tip (bottom centre) part_height below
        self.T_tool_tip = np.eye(4)
        self.T_tool_tip[2, 3] = -self.task0.part_height_m
        T_world_entry = self.cell(1e-4).T_world_entry()
        T_world_tool_entry = T_world_entry @ np.linalg.inv(self.T_tool_tip)
        #: the taught approach: tool at q = 0 -> tool over the receptacle, tool frame
        self.T_tool0_approach = np.linalg.inv(T_world_tool0) @ T_world_tool_entry

    def cell(self, clearance_m: float) -> InsertionCell:
        """The physics cell of the task at ``clearance_m`` (built once per clearance)."""
        key = round(float(clearance_m), 12)
        if key not in self._cells:
            task = insertion_task(self.scene, self.seed, key)
            self._cells[key] = InsertionCell(task, self.T_world_object, self.config)
        return self._cells[key]

    def tip_pose(self) -> np.ndarray:
        """(4, 4) where the part's tip ends after the taught approach from the hand's true pose."""
        return self.world.T_world_tool() @ self.T_tool0_approach @ self.T_tool_tip

    def insert(self, clearance_m: float) -> InsertionResult:
        """Approach from the hand's current pose and insert the part at ``clearance_m``."""
        return self.cell(clearance_m).insert(self.tip_pose())

    def close(self) -> None:
        for c in self._cells.values():
            c.close()
        self._cells.clear()


@dataclass(frozen=True)
class InsertTrial:
    """One trial: where it started, where positioning left the hand, the insertions.

    Attributes
    ----------
    index : int
    q_start : ndarray of shape (4,)
        Start displacement (m, rad).
    q_end : ndarray of shape (4,)
        The hand's true displacement when inserting (m, rad).
    refused : bool
        The method judged an image out of range: held, not inserted.
    iterations : int
        Moves made by the method.
    results : dict
        Clearance [m] -> :class:`rig.insertion.InsertionResult` (empty when refused).
    position_s : float
        Wall-clock time of the positioning [s].
    """

    index: int
    q_start: np.ndarray
    q_end: np.ndarray
    refused: bool
    iterations: int
    results: dict[float, InsertionResult] = field(default_factory=dict)
    position_s: float = 0.0

    @property
    def positioning_error_m(self) -> float:
        return float(np.linalg.norm(self.q_end[:3]))

    def outcome(self, clearance_m: float) -> str:
        return "refused" if self.refused else self.results[clearance_m].outcome


class _Positioner:
    """The methods, on one world (the ECC template and calibration made once)."""

    def __init__(self, world: Any, loaded: LoadedModel, max_iterations: int) -> None:
        self.world, self.loaded = world, loaded
        self.max_iterations = max_iterations
        self._ecc: Any = None

    def _ecc_estimator(self) -> Any:
        if self._ecc is None:
            from app.peers.bench import calibration_from_world
            from app.peers.registration import ECCAlignment

            learn = self.loaded.config
            cal = calibration_from_world(self.world, learn.window_px)
            self.world.move_to(np.zeros(4), teleport=True)
            self._ecc = ECCAlignment(self.world.window(), dofs=learn.dofs, calibration=cal,
                                     half_range=learn.half_range)  # fmt: skip
        return self._ecc

    def position(self, method: str, index: int, q_start: np.ndarray) -> tuple[bool, int]:
        """Leave the hand where ``method`` puts it from ``q_start``; (refused, moves)."""
        world, learn = self.world, self.loaded.config
        if method in ("eigenspace", "closed_loop"):
            mode: PositionMode = "single_shot" if method == "eigenspace" else "closed_loop"
            pc = PositionConfig(trials=1, mode=mode, max_iterations=self.max_iterations)
            fine = self.loaded.fine if mode == "closed_loop" else None
            rec = run_trial(world, self.loaded.model, learn, pc, index, q_start=q_start,
                            fine_model=fine)  # fmt: skip
            return rec.out_of_range, rec.iterations
        if method == "ecc":
            ecc = self._ecc_estimator()
            world.move_to(q_start, teleport=True)
            est = ecc.estimate(world.window())
            if not est.ok:
                return True, 0
            world.move_to(q_start - to_full_q(np.asarray(est.q, float), learn.dofs), teleport=True)
            return False, 1
        world.move_to(q_start, teleport=True)
        return False, 0


@dataclass(frozen=True)
class InsertResult:
    """All trials of ``eigenservo insert`` at one clearance and their statistics.

    ``to_json()`` gives the documented report: ``trials``, ``method``, ``scene``,
    ``part``, ``clearance_mm``, ``success_rate``, ``success_ci95`` [low, high]
    (Clopper-Pearson), ``failures`` {kind: count} (every kind of
    :data:`FAILURE_KINDS`), ``positioning_error_mm`` and ``part_offset_mm``
    {mean, std, median, p95, max} (the hand's translation error and the part
    tip's distance from the receptacle's axis when inserting, over the inserted
    trials), ``insert_wall_s`` {median, mean, max} (one insertion's wall time,
    positioning excluded), ``physics`` (the insertion settings), ``trials_detail``.
    """

    config: InsertConfig
    scene: str
    part: str
    trials: tuple[InsertTrial, ...]
    physics: InsertionConfig
    elapsed_s: float

    def outcomes(self) -> list[str]:
        return [t.outcome(self.config.clearance_m) for t in self.trials]

    def to_json(self) -> dict[str, Any]:
        c = self.config.clearance_m
        outcomes = self.outcomes()
        n, k = len(outcomes), outcomes.count("success")
        inserted = [t for t in self.trials if not t.refused]
        wall = np.array([t.results[c].wall_s for t in inserted])
        return {
            "trials": n,
            "method": self.config.method,
            "scene": self.scene,
            "part": self.part,
            "clearance_mm": c * 1e3,
            "success_rate": k / n,
            "success_ci95": list(success_ci95(k, n)),
            "failures": {kind: outcomes.count(kind) for kind in FAILURE_KINDS},
            "positioning_error_mm": summary([t.positioning_error_m * 1e3 for t in inserted]),
            "part_offset_mm": summary(
                [math.hypot(*t.results[c].lateral_offset_m) * 1e3 for t in inserted]
            ),
            "insert_wall_s": {
                "median": float(np.median(wall)) if wall.size else None,
                "mean": float(wall.mean()) if wall.size else None,
                "max": float(wall.max()) if wall.size else None,
            },
            "physics": {f: getattr(self.physics, f) for f in self.physics.__dataclass_fields__},
            "elapsed_s": self.elapsed_s,
            "config": config_to_dict(self.config),
            "trials_detail": [
                {
                    "trial": t.index,
                    "start_mm": (t.q_start[:3] * 1e3).tolist(),
                    "start_deg": math.degrees(t.q_start[3]),
                    "outcome": t.outcome(c),
                    "iterations": t.iterations,
                    "positioning_error_mm": t.positioning_error_m * 1e3,
                    **(
                        {
                            "part_offset_mm": math.hypot(*t.results[c].lateral_offset_m) * 1e3,
                            "depth_mm": t.results[c].depth_m * 1e3,
                            "peak_force_n": t.results[c].peak_force_n,
                            "insert_wall_s": t.results[c].wall_s,
                        }
                        if not t.refused
                        else {}
                    ),
                }
                for t in self.trials
            ],
        }


def run_insert_trials(
    loaded: LoadedModel,
    *,
    method: str,
    trials: int,
    seed: int,
    clearances_m: tuple[float, ...],
    max_iterations: int = 5,
    noise: bool = True,
    physics: InsertionConfig | None = None,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
) -> list[InsertTrial]:
    """Position once per trial with ``method``, then insert at each clearance.

    The insertions of one trial start from the same positioned hand, so the
    clearances are compared on identical positioning errors.
    """
    world = rig.World(rig_config(loaded.config, noise=noise))
    inserter = None
    try:
        inserter = Inserter(world, physics)
        positioner = _Positioner(world, loaded, max_iterations)
        starts = PositionConfig(trials=1, seed=seed)
        out: list[InsertTrial] = []
        emit(progress, "trials", 0, trials)
        for i in range(trials):
            check_cancel(cancel)
            q_start = trial_displacement(loaded.config, starts, i)
            t0 = time.perf_counter()
            refused, moves = positioner.position(method, i, q_start)
            position_s = time.perf_counter() - t0
            q_end = np.asarray(world.hand_q(loaded.config.dofs), float)[:4]
            results = {} if refused else {c: inserter.insert(c) for c in clearances_m}
            out.append(InsertTrial(i, q_start, q_end, refused, moves, results, position_s))
            emit(progress, "trials", i + 1, trials)
        return out
    finally:
        if inserter is not None:
            inserter.close()
        world.close()


def insert_trials(
    model: LoadedModel | str,
    config: InsertConfig,
    *,
    physics: InsertionConfig | None = None,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
) -> InsertResult:
    """Run ``config.trials`` insertion trials (see the module docstring).

    Raises
    ------
    ValueError
        If the model's scene has no hole or holder.
    """
    loaded = model if isinstance(model, LoadedModel) else load_model(model)
    task = insertion_task(loaded.config.scene, 0, config.clearance_m)  # refuse before rendering
    physics = physics or InsertionConfig()
    t0 = time.perf_counter()
    trials = run_insert_trials(
        loaded, method=config.method, trials=config.trials, seed=config.seed,
        clearances_m=(config.clearance_m,), max_iterations=config.max_iterations,
        noise=config.noise, physics=physics, progress=progress, cancel=cancel,
    )  # fmt: skip
    return InsertResult(config, loaded.config.scene, task.name, tuple(trials), physics,
                        time.perf_counter() - t0)  # fmt: skip
