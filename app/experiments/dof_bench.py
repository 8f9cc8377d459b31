"""``bench dof``: positioning beyond three DOF, against issue 18's targets.

Cases (names are stable; the JSON layout is below):

* ``scara4`` -- the SCARA over x, y +-10 mm, z +-5 mm, theta +-10 deg on the pcb:
  single shot mean <= 0.05 mm and <= 0.05 deg; closed loop mean <= 0.01 mm.
* ``arm6`` -- the six-axis arm over x, y, z +-5 mm, rx, ry +-3 deg, rz +-5 deg on the
  pcb, 256 px window, sensor noise on: closed loop final error <= 0.007 mm and
  <= 0.004 deg in 99 % of the starts within 5 moves; single shot mean <= 0.2 mm and
  <= 0.1 deg.

Each case learns a coarse model over the whole box and, for the closed loop, a
cascade of models over smaller boxes (each with its own eigenspace; ``position
--fine-model A,B``, :func:`app.experiments.positioning.locate_cascade`), runs the
same seeded starts (uniform in the box) single shot and closed loop, and prints the
Cramer-Rao bound of the window at q = 0 (:mod:`app.experiments.cramer_rao`) beside
the closed-loop figures: the floor no estimator from one image goes below.

A case may declare a single-shot model of its own (``DofCase.single``, none of the
committed cases does now: the arm's stage 0 is itself a window that follows the
object, :mod:`eigenspace.registered`); ``bench dof
--single-shot`` learns it and runs the same seeded starts single shot with it,
without the cascade (``results/dof-single.json``; its ``single_model`` row in place
of ``stages``, ``closed_loop`` null), and the README takes the case's single-shot
targets from that run.

A stage may be *shaped* (``Stage.shaped_margin``): its box lies along the
principal axes of the previous stage's error, measured at learn time on
``DofCase.error_renders`` held-out renders uniform in that stage's box (seeded
apart from the trials' starts), instead of along the DOFs.  On the six-axis
arm a tilt of 1 deg moves the view about as a 2 mm translation does, so the
coarse model's error lies along x - ry and y - rx (only the keystone tells
them apart) while x + ry and y + rx are found well: a box along the DOFs
either cuts the weak diagonal off or wastes its range on the strong one.

JSON: ``{"cases": {NAME: {"learn": {...}, "stages": [...], "cramer_rao": {...},
"single_shot": {...}, "closed_loop": {...}, "targets": [{"figure", "measured",
"at_most" or "at_least", "unit", "met"}], "provenance": {...}}}, "provenance": {...}}``
(the last invocation's; each case keeps its own run's); a run with
``--only`` keeps the other cases of an existing ``--json`` file.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .config import LearnConfig, PositionConfig, config_to_dict
from .dof_cases import CASES, DofCase, Stage, stage_config
from .events import Progress, ProgressFn, emit

__all__ = [
    "bench_case",
    "closed_loop_model",
    "main_cases",
    "move_gain",
    "residuals_after_move",
    "shaped_box",
    "stage_errors",
]


#: A shaped box's narrowest axis is at least this fraction of its widest (an axis whose
#: held-out error happened to be tiny still gets a range the PCA can see).
SHAPED_FLOOR = 0.02


def shaped_box(errors: np.ndarray, half_range: Any, margin: float) -> np.ndarray:
    """The box along the principal axes of measured errors: B (m, m) [m, rad].

    Parameters
    ----------
    errors : ndarray of shape (n, m)
        Estimate minus truth of the previous stage on held-out renders [m, rad].
    half_range : sequence of m floats
        The case's half-range: the errors are compared in its units (x / 5 mm
        against ry / 3 deg), where their second-moment matrix about 0 gives the axes.
    margin : float
        Half-width along each axis: this factor times the largest |error| along it.

    Returns
    -------
    ndarray of shape (m, m)
        diag(half_range) V diag(w): the box is {B u : u in [-1, 1]^m}, centred on
        q = 0 (the next stage sees the pose after the move, minus the error).
    """
    e = np.asarray(errors, dtype=float)
    h = np.asarray(half_range, dtype=float)
    if e.ndim != 2 or e.shape[1] != h.size or e.shape[0] < h.size + 1:
        raise ValueError(f"errors must be (n > {h.size}, {h.size}), got {e.shape}")
    if not margin > 0:
        raise ValueError(f"margin must be > 0, got {margin}")
    en = e / h
    _, vec = np.linalg.eigh(en.T @ en / len(en))
    w = margin * np.max(np.abs(en @ vec), axis=0)
    w = np.maximum(w, SHAPED_FLOOR * float(w.max()))
    return (h[:, None] * vec) * w[None, :]


def stage_errors(
    model: Any,
    config: LearnConfig,
    count: int,
    *,
    seed: int,
    workers: int | None,
    progress: ProgressFn | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A stage's error on ``count`` held-out renders uniform in its own box.

    The poses are B u with u uniform in [-1, 1]^m (``learning.box_matrix``),
    seeded by ``seed`` (apart from the trials' and the threshold renders'), the
    sensor noise seeded apart from the learning images'.

    Returns
    -------
    errors : ndarray of shape (count, m)
        Estimate minus truth [m, rad].
    in_range : ndarray of shape (count,), bool
    truths : ndarray of shape (count, m)
        The held-out poses [m, rad].
    """
    import rig

    from .learning import box_matrix, rig_config, to_full_q

    rng = np.random.default_rng([seed, 0xE77])
    q = rng.uniform(-1.0, 1.0, (count, len(config.dofs))) @ box_matrix(config).T
    rc = rig_config(config, noise_seed=config.seed + 0xE77)
    images = np.asarray(rig.acquire(
        rc, to_full_q(q, config.dofs), workers=workers,
        progress=None if progress is None else lambda d, t: emit(progress, "acquire", d, t),
    ))  # fmt: skip
    locs = [model.locate(im) for im in images]
    est = np.array([loc.q for loc in locs], dtype=float)
    return est - q, np.array([bool(loc.in_range) for loc in locs]), q


def _cached_errors(
    path: Path,
    model: Any,
    config: LearnConfig,
    count: int,
    *,
    seed: int,
    workers: int | None,
    reuse: bool,
    progress: ProgressFn | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`stage_errors`, kept in ``path`` beside the stage's model and read back when
    the model was reused and the file was measured with the same config, count and seed."""
    import json

    key = json.dumps([config_to_dict(replace(config, workers=None)), count, seed], sort_keys=True)
    if reuse and path.is_file():
        with np.load(path) as z:
            if str(z["key"]) == key and "truths" in z:
                return np.asarray(z["errors"]), np.asarray(z["in_range"]), np.asarray(z["truths"])
    errors, ok, q = stage_errors(
        model, config, count, seed=seed, workers=workers, progress=progress
    )
    np.savez(path, errors=errors, in_range=ok, truths=q, key=np.array(key))
    return errors, ok, q


#: A stage moves along a principal axis of its held-out error only where the error's RMS
#: along it is below this fraction of the held-out poses' own RMS there (otherwise the
#: move adds more error than it removes: on the arm the coarse model's x - ry, y - rx and
#: z errors are as large as the box).
RESOLVED_RATIO = 0.5


def move_gain(errors: np.ndarray, truths: np.ndarray, half_range: Any) -> np.ndarray | None:
    """The move gain G (m, m) of a stage: the projection onto its resolved error axes.

    In units of ``half_range``, V are the principal axes of the errors' second
    moment; an axis is resolved when the errors' RMS along it is below
    :data:`RESOLVED_RATIO` times the truths' RMS along it.  G = D V_r V_r^T D^-1
    (D = diag(half_range)), or None when every axis is resolved (move by the estimate).

    Parameters
    ----------
    errors, truths : ndarray of shape (n, m)
        Estimate minus truth, and truth, on held-out renders [m, rad].
    half_range : sequence of m floats
    """
    h = np.asarray(half_range, dtype=float)
    en, qn = np.asarray(errors) / h, np.asarray(truths) / h
    _, vec = np.linalg.eigh(en.T @ en / len(en))
    err_rms = np.sqrt(np.mean((en @ vec) ** 2, axis=0))
    spread = np.sqrt(np.mean((qn @ vec) ** 2, axis=0))
    keep = err_rms < RESOLVED_RATIO * spread
    if np.all(keep):
        return None
    vr = vec[:, keep]
    return (h[:, None] * (vr @ vr.T)) / h[None, :]


def residuals_after_move(
    errors: np.ndarray,
    truths: np.ndarray,
    gain: np.ndarray | None,
    box: np.ndarray,
    *,
    seed: int = 0,
    count: int = 4096,
) -> np.ndarray:
    """Pose errors after a stage's move, G q_hat - q, measured and completed from the box.

    The measured ones, and ``count`` more pairing a measured error e_i with a pose
    q_j drawn uniform in the stage's box {B u}, as the starts are: G e_i + (G - I)
    q_j, since along the axes G drops the pose keeps its own offset, whose extremes
    the held-out renders sample thinly.

    Returns
    -------
    ndarray of shape (n + count, m)  [m, rad]
    """
    e, q = np.asarray(errors, dtype=float), np.asarray(truths, dtype=float)
    m = e.shape[1]
    g = np.eye(m) if gain is None else np.asarray(gain, dtype=float)
    measured = (g @ (q + e).T).T - q
    if gain is None:
        return measured
    rng = np.random.default_rng([seed, 0xB0C5])
    qj = rng.uniform(-1.0, 1.0, (count, m)) @ np.asarray(box, dtype=float).T
    ei = e[rng.integers(0, len(e), count)]
    return np.vstack([measured, (g @ ei.T).T + ((g - np.eye(m)) @ qj.T).T])


def _reusable(path: Path, config: LearnConfig) -> Any:
    """The stage's model file if it was learned with ``config``, else None.

    The estimate (``LearnConfig.estimate``) is a setting of the locate, not of what was
    learned (the images, the eigenspace and the networks are the same): a file that
    differs in it alone is reused with the estimate set, and saved so (the trial workers
    load the file).
    """
    from .learning import METADATA_KEY, LoadedModel, load_model

    if not path.exists():
        return None
    cand = load_model(path)
    same = replace(cand.config, workers=config.workers, estimate=config.estimate)
    if config_to_dict(same) != config_to_dict(config):
        return None
    if cand.model.estimate == config.estimate and cand.config.estimate == config.estimate:
        return cand
    stored = replace(cand.config, estimate=config.estimate)
    meta = {**cand.model.metadata, METADATA_KEY: config_to_dict(stored)}
    model = cand.model.replace(estimate=config.estimate, metadata=meta)
    model.save(path)
    return LoadedModel(model, stored, path)


def _learned(
    path: Path, config: LearnConfig, reuse: bool, progress: ProgressFn | None = None
) -> tuple[Any, bool, float]:
    """A stage's model: read back from ``path`` (``reuse`` and learned with ``config``,
    :func:`_reusable`) or learned into it; whether it was reused; the seconds it took."""
    from .learning import LoadedModel, learn

    t0 = time.perf_counter()
    hit = _reusable(path, config) if reuse else None
    reused = hit is not None
    if hit is None:
        res = learn(config, out=path, progress=progress)
        hit = LoadedModel(res.model, res.config, res.path)
    return hit, reused, time.perf_counter() - t0


def _scaled(st: Stage, samples_scale: float) -> Stage:
    """The stage with ``samples_scale`` times its Sobol poses (at least 64; development runs)."""
    if st.samples is None or samples_scale == 1.0:
        return st
    return replace(st, samples=max(64, round(st.samples * samples_scale)))


def _labelled(progress: ProgressFn | None, label: str) -> ProgressFn | None:
    """``progress`` with ``label`` before each event's message (which stage is at work)."""
    if progress is None:
        return None
    inner = progress

    def said(p: Progress) -> None:
        inner(replace(p, message=f"{label}: {p.message}" if p.message else label))

    return said


def _with_move_gain(loaded: Any, gain: np.ndarray | None, cov: np.ndarray | None = None) -> Any:
    """The stage's model with ``gain`` (positioning.move_of) and its held-out error second
    moment ``cov`` (move_fusion.ERROR_COV_KEY) in its metadata, saved to its file (the trial
    workers load the file)."""
    from .move_fusion import ERROR_COV_KEY
    from .positioning import MOVE_GAIN_KEY

    drop = (MOVE_GAIN_KEY, ERROR_COV_KEY)
    meta = {k: v for k, v in loaded.model.metadata.items() if k not in drop}
    if gain is not None:
        meta[MOVE_GAIN_KEY] = np.asarray(gain).tolist()
    if cov is not None:
        meta[ERROR_COV_KEY] = np.asarray(cov).tolist()
    return _with_metadata(loaded, meta)


def _with_assist_record(loaded: Any, dofs: tuple[str, ...], gain: np.ndarray | None) -> Any:
    """The assist model with its DOFs and the combined estimate's move gain in its metadata
    (:data:`app.experiments.assist.ASSIST_KEY`), saved to its file."""
    from .assist import ASSIST_KEY, assist_record

    return _with_metadata(loaded, {**loaded.model.metadata, ASSIST_KEY: assist_record(dofs, gain)})


def _with_metadata(loaded: Any, meta: dict[str, Any]) -> Any:
    """``loaded`` with the metadata ``meta``, saved to its file when it changed."""
    from .learning import LoadedModel

    if meta == loaded.model.metadata:
        return loaded
    model = loaded.model.replace(metadata=meta)
    if loaded.path is not None:
        model.save(loaded.path)
    return LoadedModel(model, loaded.config, loaded.path)


def _error_summary(case: DofCase, errors: np.ndarray, ok: np.ndarray) -> dict[str, Any]:
    """Per-DOF RMS and max |error| of the in-range held-out estimates [mm, deg]."""
    conv = np.array([math.degrees(1.0) if d in ("theta", "rx", "ry", "rz") else 1e3
                     for d in case.dofs])  # fmt: skip
    e = errors[ok] * conv if np.any(ok) else np.zeros((0, len(case.dofs)))
    return {
        "renders": len(errors),
        "in_range": float(np.mean(ok)) if len(ok) else None,
        "rms": dict(zip(case.dofs, np.sqrt(np.mean(e**2, axis=0)).tolist(), strict=True))
        if len(e) else None,
        "max": dict(zip(case.dofs, np.max(np.abs(e), axis=0).tolist(), strict=True))
        if len(e) else None,
    }  # fmt: skip


def _figures(result: Any, case: DofCase) -> dict[str, Any]:
    """Mean, p99 and success figures of a PositionResult (acted trials) [mm, deg]."""
    t = result.translation_errors_mm
    r = result.rotation_errors_deg if result.has_theta else np.zeros_like(t)
    its = np.array([rec.iterations for rec in result.records])
    ok = (t <= case.closed_mm) & (r <= case.closed_deg)
    acted_its = np.array([rec.iterations for rec in result.acted])
    js = result.to_json()
    return {
        "trials": len(result.records),
        "acted": len(result.acted),
        "out_of_range": int(result.out_of_range),
        "mean_mm": float(t.mean()) if t.size else None,
        "mean_deg": float(r.mean()) if r.size else None,
        "p99_mm": float(np.percentile(t, 99)) if t.size else None,
        "p99_deg": float(np.percentile(r, 99)) if r.size else None,
        "max_mm": float(t.max()) if t.size else None,
        "max_deg": float(r.max()) if r.size else None,
        # success: acted on, within the closed-loop targets, in at most max_moves moves
        "success_fraction": float(np.sum(ok & (acted_its <= case.max_moves)) / len(result.records))
        if len(result.records)
        else None,
        "moves_mean": float(its.mean()) if its.size else None,
        "moves_max": int(its.max()) if its.size else None,
        "axis_error": js["axis_error"],
        "locate_ms_median": js["locate_ms"]["median"],
        "elapsed_s": result.elapsed_s,
    }


def _targets(
    case: DofCase, single: dict[str, Any], closed: dict[str, Any] | None
) -> list[dict[str, Any]]:
    """The case's target lines; ``closed`` None: the single shot's alone."""
    rows: list[dict[str, Any]] = []

    def at_most(figure: str, value: float | None, limit: float, unit: str) -> None:
        rows.append({"figure": figure, "measured": value, "at_most": limit, "unit": unit,
                     "met": value is not None and value <= limit})  # fmt: skip

    at_most("single-shot mean", single["mean_mm"], case.single_mm, "mm")
    at_most("single-shot mean", single["mean_deg"], case.single_deg, "deg")
    if closed is None:
        return rows
    if case.closed_fraction is None:
        at_most("closed-loop mean", closed["mean_mm"], case.closed_mm, "mm")
        if math.isfinite(case.closed_deg):
            at_most("closed-loop mean", closed["mean_deg"], case.closed_deg, "deg")
    else:
        frac = closed["success_fraction"]
        rows.append({
            "figure": f"closed loop <= {case.closed_mm:g} mm and <= {case.closed_deg:g} deg "
                      f"within {case.max_moves} moves",
            "measured": frac, "at_least": case.closed_fraction, "unit": "of starts",
            "met": frac is not None and frac >= case.closed_fraction,
        })  # fmt: skip
    return rows


def closed_loop_model(loaded: list[Any]) -> Any:
    """The closed loop's model: the coarse one (``loaded[0]``) with the finer stages.

    Its camera renders with the finest stage's supersampling
    (:meth:`~app.experiments.learning.LoadedModel.with_stages`).
    """
    return loaded[0].with_stages(loaded[1:])


def bench_case(
    name: str,
    *,
    trials: int,
    workers: int | None,
    seed: int,
    models_dir: Path,
    samples_scale: float = 1.0,
    reuse: bool = False,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Learn the case's cascade, run single-shot and closed-loop trials, compute the bound.

    Parameters
    ----------
    name : str
        A key of :data:`CASES`.
    trials : int
        Seeded starts (the same for both modes).
    workers : int or None
        Acquisition and trial processes.
    seed : int
        Seed of the starts.
    models_dir : Path
        Where the models are written (``NAME-stageK.npz``).
    samples_scale : float
        Factor on every stage's Sobol sample count (development runs; 1 = the case).
    reuse : bool
        Load a stage's model file from ``models_dir`` when it exists and was learned
        with the same config, instead of learning it again.
    progress : callable or None
        Called with the learning, held-out renders and trials of each stage, their
        message naming the case and the stage.
    """
    from .cramer_rao import cramer_rao_at_zero
    from .learning import LoadedModel, box_matrix
    from .positioning import position

    case = CASES[name]
    models_dir.mkdir(parents=True, exist_ok=True)
    loaded: list[LoadedModel] = []
    stages_out: list[dict[str, Any]] = []
    previous: np.ndarray | None = None  # the pose errors after the last stage's move
    assist: LoadedModel | None = None
    for k, st in enumerate(case.stages):
        st = _scaled(st, samples_scale)
        box = None
        if st.shaped_margin is not None:
            if previous is None or len(previous) <= len(case.dofs):
                raise ValueError(
                    f"{name} stage {k} is shaped by the previous stage's error: it needs "
                    "error_renders > 0 and in-range estimates there"
                )
            box = shaped_box(previous, case.half_range, st.shaped_margin)
        cfg = replace(stage_config(case, st, box=box), workers=workers)
        said = _labelled(progress, f"{name} stage {k}")
        hit, reused, learn_s = _learned(models_dir / f"{name}-stage{k}.npz", cfg, reuse, said)
        loaded.append(hit)
        row: dict[str, Any] = {
            "box_fraction": st.box_fraction if isinstance(st.box_fraction, int | float)
            else list(st.box_fraction), "samples": st.samples,
            "grid": None if st.samples is not None else list(cfg.grid), "dims": st.dims,
            "prefilter_sigma_px": st.prefilter_sigma_px, "shaped_margin": st.shaped_margin,
            "smoothing": st.smoothing, "inbetween": list(cfg.inbetween_factors),
            "estimate": cfg.estimate,
            "half_range_mm_deg": _report_units(case, cfg.half_range),
            "learn_s": learn_s, "reused": reused, "follow_margin_px": st.follow_margin_px,
            "subsample": None if hit.model.registration is None
            else hit.model.registration.subsample,
        }  # fmt: skip
        if box is not None:
            row["box_axes"] = box.tolist()
        if case.error_renders:
            err, ok, truth = _cached_errors(
                models_dir / f"{name}-stage{k}-errors.npz", hit.model, cfg, case.error_renders,
                seed=1000 + k, workers=workers, reuse=reused, progress=said,
            )  # fmt: skip
            row["held_out_error"] = _error_summary(case, err, ok)
            gain = move_gain(err[ok], truth[ok], case.half_range)
            # the second moment about 0 (a bias counts as error) of the in-range estimates
            cov = err[ok].T @ err[ok] / max(1, int(np.sum(ok)))
            hit = _with_move_gain(hit, gain, cov if gain is None else None)
            loaded[-1] = hit
            row["move_gain"] = None if gain is None else gain.tolist()
            previous = residuals_after_move(
                err[ok], truth[ok], gain, box_matrix(cfg), seed=1000 + k
            )
            if k == 0 and case.assist is not None:
                assist, row["assist"], previous = _learn_assist(
                    name, case, err, ok, truth, workers=workers, models_dir=models_dir,
                    reuse=reuse, samples_scale=samples_scale,
                    progress=_labelled(progress, f"{name} assist"),
                )  # fmt: skip
        stages_out.append(row)
    coarse = loaded[0]
    if assist is not None:
        coarse = coarse.with_assist(assist, case.assist_dofs)
    crb = cramer_rao_at_zero(coarse.config)
    base = PositionConfig(
        trials=trials, seed=seed, workers=workers, max_iterations=case.max_moves,
        precision=case.precision,
    )  # fmt: skip
    single = position(
        coarse, replace(base, mode="single_shot"),
        progress=_labelled(progress, f"{name} single shot"),
    )  # fmt: skip
    cascade = closed_loop_model(loaded)
    if assist is not None:
        cascade = cascade.with_assist(assist, case.assist_dofs)
    loop = replace(
        base, mode="closed_loop", fuse_moves=case.fuse_moves, fuse_stages=case.fuse_stages
    )
    closed = position(cascade, loop, progress=_labelled(progress, f"{name} closed loop"))
    s_fig, c_fig = _figures(single, case), _figures(closed, case)
    return {
        "robot": case.robot,
        "dofs": list(case.dofs),
        "half_range_mm_deg": _report_units(case, case.half_range),
        "window_px": case.window_px,
        "learn": config_to_dict(coarse.config),
        "stages": stages_out,
        "cramer_rao": crb.to_dict(),
        "single_shot": s_fig,
        "closed_loop": c_fig,
        # what the loop acts on besides the deciding stage's estimate (move_fusion)
        "closed_loop_fusion": {"moves": case.fuse_moves, "stages": case.fuse_stages},
        "precision": case.precision,
        "seed": seed,  # of the starts (the README pools runs of the same case at other seeds)
        "targets": _targets(case, s_fig, c_fig),
    }


def bench_single(
    name: str,
    *,
    trials: int,
    workers: int | None,
    seed: int,
    models_dir: Path,
    samples_scale: float = 1.0,
    reuse: bool = False,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """The case's single-shot model (``DofCase.single``) learned or reused, its held-out
    error, and the single-shot trials from the same seeded starts as :func:`bench_case`'s.

    Raises
    ------
    ValueError
        The case declares no single-shot model.
    """
    from .cramer_rao import cramer_rao_at_zero
    from .positioning import position

    case = CASES[name]
    st = case.single
    if st is None:
        raise ValueError(f"{name} declares no single-shot model of its own (DofCase.single)")
    st = _scaled(st, samples_scale)
    models_dir.mkdir(parents=True, exist_ok=True)
    cfg = replace(stage_config(case, st), workers=workers)
    said = _labelled(progress, f"{name} single-shot model")
    hit, reused, learn_s = _learned(models_dir / f"{name}-single.npz", cfg, reuse, said)
    row: dict[str, Any] = {
        "samples": st.samples, "dims": st.dims, "prefilter_sigma_px": st.prefilter_sigma_px,
        "follow_margin_px": st.follow_margin_px, "learn_s": learn_s, "reused": reused,
        "subsample": None if hit.model.registration is None else hit.model.registration.subsample,
    }  # fmt: skip
    if case.error_renders:
        err, ok, _ = _cached_errors(
            models_dir / f"{name}-single-errors.npz", hit.model, cfg, case.error_renders,
            seed=1000, workers=workers, reuse=reused, progress=said,
        )  # fmt: skip
        row["held_out_error"] = _error_summary(case, err, ok)
    base = PositionConfig(trials=trials, seed=seed, workers=workers, precision=case.precision)
    single = position(
        hit, replace(base, mode="single_shot"),
        progress=_labelled(progress, f"{name} single shot"),
    )  # fmt: skip
    s_fig = _figures(single, case)
    return {
        "robot": case.robot,
        "dofs": list(case.dofs),
        "half_range_mm_deg": _report_units(case, case.half_range),
        "window_px": case.window_px,
        "learn": config_to_dict(hit.config),
        "single_model": row,
        "cramer_rao": cramer_rao_at_zero(hit.config).to_dict(),
        "single_shot": s_fig,
        "closed_loop": None,
        "precision": case.precision,
        "seed": seed,
        "targets": _targets(case, s_fig, None),
    }


def _learn_assist(
    name: str,
    case: DofCase,
    err: np.ndarray,
    ok: np.ndarray,
    truth: np.ndarray,
    *,
    workers: int | None,
    models_dir: Path,
    reuse: bool,
    samples_scale: float,
    progress: ProgressFn | None = None,
) -> tuple[Any, dict[str, Any], np.ndarray]:
    """The case's assist (``DofCase.assist``), learned or reused, and measured with stage 0.

    ``err``, ``ok``, ``truth``: stage 0's held-out errors, in-range flags and poses.  The
    assist locates the same renders (the same poses, seed and render settings); the
    combined estimate takes ``case.assist_dofs`` from it, and its move gain is stored in
    the assist's file (``assist.ASSIST_KEY``).

    Returns
    -------
    assist : LoadedModel
    row : dict
        The assist's learn settings, its held-out error and the combined one's, the gain.
    residuals : ndarray of shape (n, m)
        The pose errors after the combined first move (:func:`residuals_after_move`),
        which shape stage 1's box.
    """
    from .learning import box_matrix

    st = case.assist
    assert st is not None
    st = _scaled(st, samples_scale)
    cfg = replace(stage_config(case, st), workers=workers)
    hit, reused, learn_s = _learned(models_dir / f"{name}-assist.npz", cfg, reuse, progress)
    a_err, a_ok, a_truth = _cached_errors(
        models_dir / f"{name}-assist-errors.npz", hit.model, cfg, case.error_renders,
        seed=1000, workers=workers, reuse=reused, progress=progress,
    )  # fmt: skip
    if a_truth.shape != truth.shape or not np.allclose(a_truth, truth):
        raise ValueError(f"{name}: the assist's held-out poses are not stage 0's")
    take = [case.dofs.index(d) for d in case.assist_dofs]
    combined = err.copy()
    combined[:, take] = a_err[:, take]
    gain = move_gain(combined[ok], truth[ok], case.half_range)
    hit = _with_assist_record(hit, case.assist_dofs, gain)
    row = {
        "dofs": list(case.assist_dofs), "samples": st.samples, "dims": st.dims,
        "prefilter_sigma_px": st.prefilter_sigma_px, "learn_s": learn_s, "reused": reused,
        "held_out_error": _error_summary(case, a_err, a_ok),
        "combined_held_out_error": _error_summary(case, combined, ok),
        "move_gain": None if gain is None else gain.tolist(),
    }  # fmt: skip
    residuals = residuals_after_move(
        combined[ok], truth[ok], gain, box_matrix(stage_config(case, case.stages[0])), seed=1000
    )
    return hit, row, residuals


def _report_units(case: DofCase, values: Any) -> list[float]:
    """Per-DOF values from m / rad to mm / deg."""
    return [
        math.degrees(v) if d in ("theta", "rx", "ry", "rz") else v * 1e3
        for d, v in zip(case.dofs, values, strict=True)
    ]


def _fmt(v: float | None, unit: str) -> str:
    return "n/a" if v is None else f"{v:.4g} {unit}"


def print_case(name: str, d: dict[str, Any]) -> None:
    """The case as a few terminal lines."""
    s, c, b = d["single_shot"], d["closed_loop"], d["cramer_rao"]
    what = (f"{len(d['stages'])} stage(s)" if "stages" in d
            else f"its single-shot model, window following within {d['single_model']['follow_margin_px']} px")  # fmt: skip
    print(f"{name}: {d['robot']} over {','.join(d['dofs'])}, {d['window_px']} px, {what}")
    print(f"  single shot: mean {_fmt(s['mean_mm'], 'mm')}, {_fmt(s['mean_deg'], 'deg')}; "
          f"p99 {_fmt(s['p99_mm'], 'mm')}, {_fmt(s['p99_deg'], 'deg')}")  # fmt: skip
    if c is not None:
        print(f"  closed loop: mean {_fmt(c['mean_mm'], 'mm')}, {_fmt(c['mean_deg'], 'deg')}; "
              f"p99 {_fmt(c['p99_mm'], 'mm')}, {_fmt(c['p99_deg'], 'deg')}; moves mean "
              f"{c['moves_mean']:.2f}, max {c['moves_max']}")  # fmt: skip
    print(
        f"  Cramer-Rao at q = 0: translation {_fmt(b['translation_mm'], 'mm')}, rotation "
        f"{_fmt(b['rotation_deg'], 'deg')} (per DOF: "
        + ", ".join(f"{k} {_fmt(v, b['units'][k])}" for k, v in b["std"].items())
        + ")"
    )
    rows = d.get("stages") or [d["single_model"]]
    for k, st in enumerate(rows):
        he = st.get("held_out_error")
        if he and he["rms"]:
            what = f"stage {k}" if "stages" in d else "single-shot model"
            print(f"  {what} held-out error ({he['renders']} renders, {he['in_range']:.0%} in "
                  "range) rms " + ", ".join(f"{a} {v:.3g}" for a, v in he["rms"].items()))  # fmt: skip
        ce = (st.get("assist") or {}).get("combined_held_out_error")
        if ce and ce["rms"]:
            print(f"  stage {k} with its assist ({','.join(st['assist']['dofs'])}) rms "
                  + ", ".join(f"{a} {v:.3g}" for a, v in ce["rms"].items()))  # fmt: skip
    for t in d["targets"]:
        bound = f"<= {t['at_most']:g}" if "at_most" in t else f">= {t['at_least']:g}"
        print(f"  {t['figure']}: {_fmt(t['measured'], t['unit'])} (target {bound}: "
              f"{'met' if t['met'] else 'MISSED'})")  # fmt: skip


#: ``--seed``'s default: the seed of the starts of a case whose file records none.
DEFAULT_SEED = 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", metavar="OUT.json",
        help="also write the bench JSON here (the file's other cases are kept)",
    )  # fmt: skip
    parser.add_argument("--only", help=f"comma-separated subset of {','.join(CASES)}")
    parser.add_argument("--trials", type=int, default=1000, help="starts per case (1000)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the starts")
    parser.add_argument("--workers", type=int, help="processes (default: all cores)")
    parser.add_argument(
        "--samples-scale", type=float, default=1.0,
        help="factor on every stage's Sobol sample count (development runs)",
    )  # fmt: skip
    parser.add_argument(
        "--models-dir", metavar="DIR", default="runs/bench-dof-models",
        help="where the stages' models are written (and, with --reuse, read)",
    )  # fmt: skip
    parser.add_argument(
        "--reuse", action="store_true",
        help="load a stage's model from --models-dir when it was learned with the same config",
    )  # fmt: skip
    parser.add_argument(
        "--single-shot", action="store_true",
        help="only the cases' own single-shot models (DofCase.single) and their single-shot "
        "trials, no cascade",
    )  # fmt: skip
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="no progress bars on stderr"
    )  # fmt: skip


def main_cases(args: argparse.Namespace) -> dict[str, Any]:
    """Run the selected cases; returns the JSON document."""
    from .commands._common import TerminalProgress
    from .provenance import RunRecord, command_line

    every = tuple(n for n, c in CASES.items() if c.single is not None or not args.single_shot)
    cases = every if not args.only else tuple(c.strip() for c in args.only.split(","))
    bad = [c for c in cases if c not in CASES]
    if bad:
        raise ValueError(f"unknown case(s) {', '.join(bad)} (choose from {', '.join(CASES)})")
    if args.trials < 2:
        raise ValueError(f"--trials must be >= 2, got {args.trials}")
    if not 0 < args.samples_scale <= 1.0:
        raise ValueError(f"--samples-scale must be in (0, 1], got {args.samples_scale}")
    whole = RunRecord(command_line("bench dof", __file__))
    data: dict[str, Any] = {"cases": {}}
    if args.json and Path(args.json).is_file():
        # another run's cases stay (a case is measured with its own provenance)
        import json

        with Path(args.json).open(encoding="utf-8") as fh:
            data["cases"] = dict(json.load(fh).get("cases", {}))
    bars = TerminalProgress(not args.quiet)
    for name in cases:
        record = RunRecord(command_line("bench dof", __file__))
        try:
            case = (bench_single if args.single_shot else bench_case)(
                name, trials=args.trials, workers=args.workers, seed=args.seed,
                models_dir=Path(args.models_dir), samples_scale=args.samples_scale,
                reuse=args.reuse, progress=bars,
            )  # fmt: skip
        finally:
            bars.close()
        case["provenance"] = record.finish(trials=args.trials, samples_scale=args.samples_scale)
        data["cases"][name] = case
        print_case(name, case)
    # the invocation that wrote the file (each case also keeps its own)
    data["provenance"] = whole.finish(trials=args.trials, samples_scale=args.samples_scale)
    return data


def run(args: argparse.Namespace) -> int:
    from .runs import write_json_atomic

    data = main_cases(args)
    if args.json:
        write_json_atomic(Path(args.json), data)
    return 0
