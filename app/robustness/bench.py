"""``python -m app.robustness.bench``: robustness of the eigenspace on the rig's scenes.

For each scene (default pcb, hole-slot and socket) the model is learned through
the experiments layer (``acquire_images`` + ``fit_images``, the paper's grid)
and then measured on fresh renders at random displacements:

Detection (out of learned range / wrong object / empty table; every scene)
    The out-of-range threshold on d is calibrated from ``n_calibrate``
    held-out in-range images (:func:`eigenspace.calibrate_threshold_from_images`:
    ``margin`` x the largest held-out d), and with it the edge test's threshold
    (the largest held-out d, for estimates near the box's boundary,
    ``EigenspaceModel.edge_threshold``); the face test's threshold from
    ``n_calibrate`` renders on the box's faces (its own random stream;
    :func:`eigenspace.calibrate_face_threshold_from_images`, for estimates the
    box clamps, ``EigenspaceModel.face_threshold``).  On *other* images we then count

    * false alarms: in-range images (uniform in the learned box) flagged;
    * detections: images displaced 1.2x-3x the half range (a random direction,
      scaled so that the largest |q_j| / half_range_j is in [1.2, 3]); images of
      every other built-in scene (window of the same size, random in-range
      displacement of that scene); images of the empty table (``RigConfig.empty``).

    for the learned model's own threshold (``model``: what the engine stores, from
    ``LearnConfig.threshold_images`` held-out renders or the fit's grid-spacing
    heuristic) and the calibrated one, with
    the ordinary and the robust projection.  The robust projection's residual
    cut (``RobustOptions.min_residual``) is calibrated on the same held-out
    images (:func:`calibrate_min_residual`: their smallest residual / ``margin``),
    never on the images counted here.

Appearance (single-shot locate error against ground truth, calibrated models;
``appearance_scenes``, default pcb and hole-slot)
    nominal; global illumination gain x0.25-x4 (``RigConfig.gain``, before noise
    and quantisation, saturating at 255) with the fixed exposure and with the
    rig's auto-exposure (``RigConfig.auto_exposure``; a model learned with it);
    manual exposure x0.5 and x2 (``RigConfig.exposure``, auto off); extra
    Gaussian sensor noise sigma 1-8 grey levels on top of the rig's own
    (post-render, :func:`app.robustness.perturb.add_noise`); ambient light
    raised (``RigConfig.ambient``); the hand light's direction tilted by 10 deg
    (``RigConfig.light_tilt_deg``), also with models fitted with a high-pass
    prefilter (``LearnConfig.prefilter="highpass"``, several sigmas); a foreign
    patch (cut from another scene's window) over 5/10/20% of the window, with
    the ordinary and the robust projection (:func:`eigenspace.locate_robust`).
    Each row's error ratio is to its ``reference`` row (the same model's
    nominal images).

Prints the tables; ``--json OUT`` writes everything.  ``--quick`` is a smaller
version (fewer images; the same learned models).  Learning images are cached
in ``--cache`` (default ``runs/.cache/robustness``) as plain ``.npy``.

Why one module of ~780 lines: one benchmark, whose detection, appearance and
occlusion sections share the learned models, the held-out calibration and
the trial records; the perturbations live in ``app.robustness.perturb`` and
``app.robustness.exposure``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from app.experiments.runs import write_json_atomic

BENCH_SCENES = ("pcb", "hole-slot", "socket")
APPEARANCE_SCENES = ("pcb", "hole-slot")
PARTS = ("detection", "appearance")
GAINS = (0.25, 0.5, 2.0, 4.0)
# with auto-exposure also gains between the camera's 1/3-EV steps (powers of 2 are on them)
AUTO_GAINS = (0.25, 0.3, 0.5, 0.7, 1.5, 2.0, 3.0, 4.0)
EXPOSURES = (0.5, 2.0)
HIGHPASS_SIGMAS = (4.0, 16.0, 32.0)
NOISE_SIGMAS = (1.0, 2.0, 4.0, 8.0)
AMBIENTS = (0.3, 0.5)
LIGHT_TILT_DEG = 10.0
OCCLUSIONS = (0.05, 0.10, 0.20)


@dataclass(frozen=True)
class RobustnessBenchConfig:
    """What :func:`run_bench` measures.

    Parameters
    ----------
    scenes : scene names (``rig.SCENES``).
    parts : subset of ("detection", "appearance").
    appearance_scenes : the scenes of ``scenes`` that also get the appearance part
        (the issue asks for pcb and hole-slot; detection runs on every scene).
    n_calibrate : held-out in-range images for the threshold (>= 10).
    n_in : in-range test images (false alarms, and the nominal error).
    n_out : images 1.2x-3x outside the learned range.
    n_other : images per other scene.
    n_empty : images of the empty table.
    n_appearance : images per appearance condition (<= n_in).
    margin : calibration margin on the largest held-out d (>= 1).
    seed : seeds the displacements, noise and occluders.
    workers : render processes (None: the rig's default).
    cache : directory for the learning images (None: no cache).
    """

    scenes: tuple[str, ...] = BENCH_SCENES
    parts: tuple[str, ...] = PARTS
    appearance_scenes: tuple[str, ...] = APPEARANCE_SCENES
    n_calibrate: int = 60
    n_in: int = 200
    n_out: int = 100
    n_other: int = 50
    n_empty: int = 30
    n_appearance: int = 40
    margin: float = 1.5
    seed: int = 0
    workers: int | None = None
    cache: str | None = "runs/.cache/robustness"

    def __post_init__(self) -> None:
        import rig

        for s in self.scenes:
            if s not in rig.SCENES:
                raise ValueError(f"unknown scene {s!r}; choose from {', '.join(rig.SCENES)}")
        if not self.scenes:
            raise ValueError("give at least one scene")
        for s in self.appearance_scenes:
            if s not in rig.SCENES:
                raise ValueError(
                    f"unknown appearance scene {s!r}; choose from {', '.join(rig.SCENES)}"
                )
        for part in self.parts:
            if part not in PARTS:
                raise ValueError(f"unknown part {part!r}; choose from {', '.join(PARTS)}")
        if self.n_calibrate < 10:
            raise ValueError(f"n_calibrate must be >= 10, got {self.n_calibrate}")
        for name in ("n_in", "n_out", "n_other", "n_empty", "n_appearance"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_appearance > self.n_in:
            raise ValueError("n_appearance must be <= n_in (they reuse the in-range images)")
        if not (math.isfinite(self.margin) and self.margin >= 1.0):
            raise ValueError(f"margin must be >= 1, got {self.margin}")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


QUICK = {
    "n_calibrate": 30,
    "n_in": 100,
    "n_out": 50,
    "n_other": 20,
    "n_empty": 15,
    "n_appearance": 20,
}


# --------------------------------------------------------------------------- helpers
def in_range_q(half: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, m) displacements uniform in the learned box."""
    return rng.uniform(-1.0, 1.0, (n, len(half))) * half


def out_of_range_q(
    half: np.ndarray, n: int, rng: np.random.Generator, lo: float = 1.2, hi: float = 3.0
) -> np.ndarray:
    """(n, m) displacements with max_j |q_j| / half_j uniform in [lo, hi] (random direction)."""
    u = rng.uniform(-1.0, 1.0, (n, len(half)))
    u /= np.max(np.abs(u), axis=1, keepdims=True)
    return u * rng.uniform(lo, hi, (n, 1)) * half


def _render(rcfg: Any, qs_full: np.ndarray, workers: int | None) -> np.ndarray:
    import rig

    return np.asarray(rig.acquire(rcfg, qs_full, workers=workers))


def _learn(
    scene: str, cfg: RobustnessBenchConfig, log: Any, rig_overrides: dict[str, Any] | None = None
) -> tuple[Any, Any, float, np.ndarray]:
    """Learn a scene's model (paper defaults) through the experiments engine, images cached.

    ``rig_overrides`` (``RigConfig`` fields, e.g. ``auto_exposure``) change the rig the
    learning images are taken with; without them this is ``eigenservo learn``.
    Returns (model, learn config, seconds, learning images).
    """
    import rig
    from app import experiments as ex
    from app.experiments.learning import grid_points, rig_config, to_full_q

    lcfg = ex.learn_config_for_scene(scene, workers=cfg.workers)
    overrides = dict(rig_overrides or {})
    rcfg = dataclasses.replace(rig_config(lcfg), **overrides)
    t0 = time.perf_counter()
    images = None
    path = None
    if cfg.cache:
        key = json.dumps([ex.config_to_dict(lcfg), asdict(rcfg)], sort_keys=True, default=str)
        digest = hashlib.sha256(key.encode()).hexdigest()[:16]
        path = Path(cfg.cache) / f"{scene}-{digest}.npy"
        if path.exists():
            try:
                images = np.load(path, allow_pickle=False)
            except (OSError, ValueError):
                images = None
            if images is not None and images.shape != (
                lcfg.n_images,
                lcfg.window_px,
                lcfg.window_px,
            ):
                images = None
    if images is None:
        what = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "engine defaults"
        log(f"  {scene}: acquiring {lcfg.n_images} learning images ({what}) ...")
        if overrides:
            qs = to_full_q(grid_points(lcfg), tuple(lcfg.dofs))
            images = np.asarray(rig.acquire(rcfg, qs, workers=cfg.workers))
        else:
            images = ex.acquire_images(lcfg)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npy")
            np.save(tmp, images, allow_pickle=False)
            tmp.replace(path)
    res = ex.fit_images(lcfg, images)
    return res.model, lcfg, time.perf_counter() - t0, images


def _errors(
    model: Any, dofs: Sequence[str], qs: np.ndarray, images: np.ndarray, robust: bool
) -> dict[str, Any]:
    """Locate every image; translation error [mm], rotation error [deg], flagged count, times."""
    est, flagged, times = [], 0, []
    for img in images:
        t0 = time.perf_counter()
        r = model.locate_robust(img) if robust else model.locate(img)
        times.append(time.perf_counter() - t0)
        est.append(np.asarray(r.q, dtype=float))
        flagged += not bool(r.in_range)
    e = np.asarray(est) - qs
    tj = [j for j, d in enumerate(dofs) if d != "theta"]
    trans = np.linalg.norm(e[:, tj], axis=1) * 1e3
    out: dict[str, Any] = {
        "n": len(images),
        "translation_mm": {
            "mean": float(trans.mean()),
            "p95": float(np.quantile(trans, 0.95)),
            "max": float(trans.max()),
        },
        "flagged": int(flagged),
        "locate_ms_median": float(np.median(times) * 1e3),
    }
    if "theta" in dofs:
        rot = np.degrees(np.abs(e[:, list(dofs).index("theta")]))
        out["rotation_deg"] = {
            "mean": float(rot.mean()),
            "p95": float(np.quantile(rot, 0.95)),
            "max": float(rot.max()),
        }
    return out


def _flag_rates(model: Any, images: np.ndarray, robust: bool) -> tuple[int, np.ndarray, list]:
    """Flagged count, d of every image and its residual (robust: the residual ratio of
    the trusted blocks; ordinary: the distance from feature space)."""
    flagged, dists, residuals = 0, [], []
    for img in images:
        r = model.locate_robust(img) if robust else model.locate(img)
        flagged += not bool(r.in_range)
        dists.append(float(r.distance))
        res = r.residual if robust else r.feature_residual
        if res is not None:
            residuals.append(float(res))
    return flagged, np.asarray(dists), residuals


@dataclass(frozen=True)
class RobustModel:
    """A model and the robust options its ``locate_robust`` runs with (calibrated cuts).

    ``min_residual`` (the residual test of the robust projection, see
    ``eigenspace.RobustOptions``) is placed like the threshold on d: from
    held-out in-range renders, never from the images the bench reports on.
    """

    model: Any
    options: Any

    def locate_robust(self, image: Any) -> Any:
        return self.model.locate_robust(image, options=self.options)


def calibrate_min_residual(model: Any, images: np.ndarray, margin: float) -> dict[str, Any]:
    """The robust residual cut from held-out in-range images, as the bench JSON records it.

    :func:`eigenspace.calibrate_min_residual_from_images` (the smallest held-out
    residual / ``margin``, as the engine does at learn time).  Returns
    ``{"min_residual", "held_out_residual": {"min", "median", "max"}, "margin"}``.
    """
    import eigenspace

    cal = eigenspace.calibrate_min_residual_from_images(model, images, margin=margin)
    res = cal.residuals[np.isfinite(cal.residuals)]
    return {
        "min_residual": cal.min_residual,
        "held_out_residual": {
            "min": float(res.min()),
            "median": float(np.median(res)),
            "max": float(res.max()),
        },
        "margin": margin,
    }


def _robust_calibrated(
    model0: Any, img_cal: np.ndarray, margin: float, img_face: np.ndarray | None = None
) -> tuple[Any, dict]:
    """``model0`` for the robust projection: the residual cut, then d, both from ``img_cal``,
    and the edge and face tests' thresholds as the engine places them (the ordinary
    locate's largest held-out d, and that of the renders on the box's faces
    ``img_face``: the robust block method applies them to the completed point), and
    the ordinary locate's residual range (the block method asks the ordinary locate)."""
    import eigenspace

    if img_face is not None:
        face = eigenspace.calibrate_face_threshold_from_images(model0, img_face).threshold
        model0 = model0.replace(face_threshold=face)
    rr = eigenspace.calibrate_residual_range_from_images(model0, img_cal, margin=margin)
    model0 = model0.replace(residual_range=rr.residual_range)
    rc = calibrate_min_residual(model0, img_cal, margin)
    opts = eigenspace.RobustOptions(min_residual=rc["min_residual"])
    cal = eigenspace.calibrate_threshold_from_images(
        model0, img_cal, margin=margin, robust=True, options=opts
    )
    edge = eigenspace.calibrate_edge_threshold_from_images(model0, img_cal).threshold
    calibrated = model0.replace(threshold=cal.threshold, edge_threshold=edge)
    return RobustModel(calibrated, opts), {**rc, "d": cal.threshold, "edge": edge}


# --------------------------------------------------------------------------- one scene
def bench_scene(scene: str, cfg: RobustnessBenchConfig, log: Any = print) -> dict[str, Any]:
    """Both parts of the benchmark for one scene; returns its JSON section."""
    import eigenspace
    import rig
    from app.experiments.learning import rig_config, to_full_q

    rng = np.random.default_rng([cfg.seed, sum(map(ord, scene))])
    model0, lcfg, learn_s, learn_images = _learn(scene, cfg, log)
    dofs = tuple(lcfg.dofs)
    half = np.asarray(lcfg.half_range)
    rcfg = rig_config(lcfg)
    log(f"  {scene}: rendering test images ...")
    q_cal = in_range_q(half, cfg.n_calibrate, rng)
    q_in = in_range_q(half, cfg.n_in, rng)
    n_first = cfg.n_calibrate + cfg.n_in
    both = _render(rcfg, to_full_q(np.vstack([q_cal, q_in]), dofs), cfg.workers)
    img_cal, img_in = both[: cfg.n_calibrate], both[cfg.n_calibrate : n_first]
    cal = eigenspace.calibrate_threshold_from_images(model0, img_cal, margin=cfg.margin)
    rr = eigenspace.calibrate_residual_range_from_images(model0, img_cal, margin=cfg.margin)
    edge = float(cal.distances.max())  # calibrate_edge_threshold_from_images, margin 1
    # the face test's renders on the box's faces: a stream of their own, so that the
    # test images are those of the bench before the test existed
    frng = np.random.default_rng([cfg.seed, sum(map(ord, scene)), 2])
    q_face = eigenspace.face_displacements(half, cfg.n_calibrate, frng)
    img_face = _render(rcfg, to_full_q(q_face, dofs), cfg.workers)
    face = eigenspace.calibrate_face_threshold_from_images(model0, img_face)
    model = model0.replace(
        threshold=cal.threshold,
        residual_range=rr.residual_range,
        edge_threshold=edge,
        face_threshold=face.threshold,
    )
    model_r, cal_r = _robust_calibrated(model0, img_cal, cfg.margin, img_face)
    out: dict[str, Any] = {
        "scene": scene,
        "dofs": list(dofs),
        "half_range": [
            h * 1e3 if d != "theta" else math.degrees(h) for d, h in zip(dofs, half, strict=True)
        ],
        "grid": list(lcfg.grid),
        "learn_s": learn_s,
        "threshold": {
            "model": model0.threshold,
            "calibrated": cal.threshold,
            "calibrated_robust": cal_r["d"],
            "model_edge": model0.edge_threshold,
            "calibrated_edge": edge,
            "box_tolerance_steps": model0.box_tolerance,
            "model_face": model0.face_threshold,
            "calibrated_face": face.threshold,
            "face_renders": {"n": len(img_face), "clamped": int(face.clamped.sum())},
            "robust_min_residual": cal_r["min_residual"],
            "robust_held_out_residual": cal_r["held_out_residual"],
            "held_out_d": {
                "median": float(np.median(cal.distances)),
                "max": float(cal.distances.max()),
            },
            "model_residual_range": (
                None if model0.residual_range is None else list(model0.residual_range)
            ),
            "residual_range": list(rr.residual_range),
            "held_out_residual": {
                "min": float(rr.residuals.min()),
                "median": float(np.median(rr.residuals)),
                "max": float(rr.residuals.max()),
            },
        },
        "exposure_mode": "auto" if rcfg.auto_exposure else "fixed",
    }
    # foreign images: every other scene, same window size, random in-range displacement
    others: dict[str, np.ndarray] = {}
    for other in rig.SCENES:
        if other == scene:
            continue
        od = rig.scene_defaults(other)
        oq = in_range_q(np.asarray(od.half_range), cfg.n_other, rng)
        # same window, seed and noise; SCENES holds exactly RigConfig's scene names
        ocfg = dataclasses.replace(rcfg, scene=cast(Any, other))
        others[other] = _render(ocfg, to_full_q(oq, tuple(od.dofs)), cfg.workers)

    if "detection" in cfg.parts:
        q_out = out_of_range_q(half, cfg.n_out, rng)
        img_out = _render(rcfg, to_full_q(q_out, dofs), cfg.workers)
        img_empty = _render(
            dataclasses.replace(rcfg, empty=True),
            to_full_q(in_range_q(half, cfg.n_empty, rng), dofs),
            cfg.workers,
        )
        sets = {
            "in_range": img_in,
            "out_1.2-3x": img_out,
            **{f"object:{k}": v for k, v in others.items()},
            "empty_table": img_empty,
        }
        det: dict[str, Any] = {}
        for name, mdl, robust in (
            ("model", model0, False),
            ("calibrated", model, False),
            ("calibrated_robust", model_r, True),
        ):
            row: dict[str, Any] = {}
            for set_name, imgs in sets.items():
                flagged, d, resid = _flag_rates(mdl, imgs, robust)
                row[set_name] = {
                    "n": len(imgs),
                    "flagged": flagged,
                    "rate": flagged / len(imgs),
                    "d_median": float(np.median(d)),
                    "d_min": float(d.min()),
                    "d_max": float(d.max()),
                }
                fin = np.asarray(resid)[np.isfinite(resid)] if resid else np.empty(0)
                if fin.size:
                    row[set_name]["residual_min"] = float(fin.min())
                    row[set_name]["residual_max"] = float(fin.max())
            neg = [v for k, v in row.items() if k != "in_range"]
            row["false_alarm_rate"] = row["in_range"]["rate"]
            row["detection_rate"] = sum(v["flagged"] for v in neg) / sum(v["n"] for v in neg)
            row["target_met"] = bool(
                row["detection_rate"] >= 0.99 and row["false_alarm_rate"] <= 0.01
            )
            det[name] = row
        out["detection"] = det

    if "appearance" in cfg.parts and scene in cfg.appearance_scenes:
        out.update(
            _appearance(
                scene,
                cfg,
                log,
                model0,
                model,
                model_r,
                lcfg,
                learn_images,
                q_in,
                img_in,
                img_cal,
                others,
                rng,
            )
        )
    return out


# --------------------------------------------------------------------------- appearance
MEAN_SUBTRACTED = "mean-subtracted"


def zero_mean(images: np.ndarray) -> np.ndarray:
    """(..., H, W) images minus each window's mean grey level, float64."""
    x = np.asarray(images, dtype=np.float64)
    return x - x.mean(axis=(-2, -1), keepdims=True)


def _calibrated(model0: Any, img_cal: np.ndarray, margin: float, robust: bool) -> Any:
    """``model0`` with its threshold calibrated on held-out in-range images."""
    import eigenspace

    if robust:
        return _robust_calibrated(model0, img_cal, margin)[0]
    cal = eigenspace.calibrate_threshold_from_images(model0, img_cal, margin=margin, robust=robust)
    rr = eigenspace.calibrate_residual_range_from_images(model0, img_cal, margin=margin)
    return model0.replace(
        threshold=cal.threshold,
        residual_range=rr.residual_range,
        edge_threshold=float(cal.distances.max()),
    )


def _appearance(
    scene: str,
    cfg: RobustnessBenchConfig,
    log: Any,
    model0: Any,
    model: Any,
    model_r: Any,
    lcfg: Any,
    learn_images: np.ndarray,
    q_in: np.ndarray,
    img_in: np.ndarray,
    img_cal: np.ndarray,
    others: dict[str, np.ndarray],
    rng: np.random.Generator,
) -> dict[str, Any]:
    """The appearance part of one scene: locate error per condition, ordinary and robust.

    Models (each with thresholds calibrated on held-out images of its own rig):
    ``main`` the engine's (learned as ``eigenservo learn`` does; its exposure mode is
    ``rig.RigConfig``'s default), the other exposure mode (fixed exposure or
    auto-exposure, learned again), and the main images fitted with a high-pass
    prefilter of each :data:`HIGHPASS_SIGMAS` (``LearnConfig.prefilter="highpass"``),
    and fitted with each window's mean subtracted (:func:`zero_mean`, applied to the
    test images too).
    Every row's ``reference`` names the row its ``ratio_to_nominal`` divides by.
    """
    import rig
    from app import experiments as ex
    from app.experiments.learning import rig_config, to_full_q

    from .perturb import add_noise, occlude

    del rng  # the appearance part draws from its own streams (below)
    dofs = tuple(lcfg.dofs)
    n = cfg.n_appearance
    qa, nominal = q_in[:n], img_in[:n]
    qa_full = to_full_q(qa, dofs)
    q_cal_full = None
    rcfg = rig_config(lcfg)
    main_mode = "auto" if rcfg.auto_exposure else "fixed"
    other_mode = "fixed" if main_mode == "auto" else "auto"

    def render(**changes: Any) -> np.ndarray:
        return _render(dataclasses.replace(rcfg, **changes), qa_full, cfg.workers)

    # models: name -> (plain model, robust model or None)
    models: dict[str, tuple[Any, Any]] = {"main": (model, model_r)}
    # the other exposure mode: learned again, calibrated on its own held-out renders
    log(f"  {scene}: learning with {other_mode} exposure ...")
    other_overrides: dict[str, Any] = {"auto_exposure": other_mode == "auto"}
    m_other0, _, _, _ = _learn(scene, cfg, log, other_overrides)
    cal_rng = np.random.default_rng([cfg.seed, sum(map(ord, scene)), 1])
    q_cal_full = to_full_q(in_range_q(np.asarray(lcfg.half_range), len(img_cal), cal_rng), dofs)
    img_cal_other = _render(dataclasses.replace(rcfg, **other_overrides), q_cal_full, cfg.workers)
    models[other_mode] = (
        _calibrated(m_other0, img_cal_other, cfg.margin, False),
        _calibrated(m_other0, img_cal_other, cfg.margin, True),
    )
    models[main_mode] = models["main"]
    # high-pass prefiltered models (same learning images; plain locate only)
    for sg in HIGHPASS_SIGMAS:
        hp_cfg = dataclasses.replace(lcfg, prefilter="highpass", prefilter_sigma_px=sg)
        hp0 = ex.fit_images(hp_cfg, learn_images).model
        models[f"highpass {sg:g} px"] = (_calibrated(hp0, img_cal, cfg.margin, False), None)
    # the window's mean subtracted before eq. (3) (learning and test images alike)
    ms0 = ex.fit_images(lcfg, zero_mean(learn_images)).model
    models[MEAN_SUBTRACTED] = (_calibrated(ms0, zero_mean(img_cal), cfg.margin, False), None)

    # conditions: name -> (model key, images, reference row)
    cond: dict[str, tuple[str, np.ndarray, str]] = {}
    cond["nominal"] = ("main", nominal, "nominal")
    other_ref = f"{other_mode} exposure, gain x1"
    cond[other_ref] = (other_mode, render(**other_overrides), other_ref)
    for mode in ("fixed", "auto"):
        ref = "nominal" if mode == main_mode else other_ref
        for g in AUTO_GAINS if mode == "auto" else GAINS:
            cond[f"gain x{g:g}, {mode} exposure"] = (
                mode,
                render(gain=g, auto_exposure=mode == "auto"),
                ref,
            )
    fixed_ref = "nominal" if main_mode == "fixed" else other_ref
    for e in EXPOSURES:
        cond[f"exposure x{e:g} (auto off)"] = (
            "fixed",
            render(exposure=e, auto_exposure=False),
            fixed_ref,
        )
    nrng = np.random.default_rng([cfg.seed, 99])
    for sg in NOISE_SIGMAS:
        cond[f"noise +{sg:g} grey"] = (
            "main",
            np.asarray([add_noise(im, sg, nrng) for im in nominal]),
            "nominal",
        )
    with rig.World(rcfg) as w:
        default_ambient = w.ambient
    lighting: dict[str, np.ndarray] = {}
    for amb in AMBIENTS:
        lighting[f"ambient {amb:g} (default {default_ambient:g})"] = render(ambient=amb)
    lighting[f"light tilted {LIGHT_TILT_DEG:g} deg"] = render(light_tilt_deg=LIGHT_TILT_DEG)
    # the lighting changes with either exposure (much of their error with the fixed
    # one is saturation): bare names are the fixed exposure, ", auto exposure" the other
    auto_ref = "nominal" if main_mode == "auto" else other_ref
    light_changes = {
        **{f"ambient {amb:g} (default {default_ambient:g})": {"ambient": amb} for amb in AMBIENTS},
        f"light tilted {LIGHT_TILT_DEG:g} deg": {"light_tilt_deg": LIGHT_TILT_DEG},
    }
    for mode in ("fixed", "auto"):
        for name, change in light_changes.items():
            imgs = (
                lighting[name]
                if mode == main_mode
                else render(**change, auto_exposure=mode == "auto")
            )
            row = name if mode == "fixed" else f"{name}, auto exposure"
            cond[row] = (mode, imgs, fixed_ref if mode == "fixed" else auto_ref)
    for key in [f"highpass {sg:g} px" for sg in HIGHPASS_SIGMAS] + [MEAN_SUBTRACTED]:
        cond[f"{key}: nominal"] = (key, nominal, f"{key}: nominal")
        for name, imgs in lighting.items():
            cond[f"{key}: {name}"] = (key, imgs, f"{key}: nominal")
    # foreign patches: cut from another scene's window at the same place
    src = np.concatenate(list(others.values()))
    orng = np.random.default_rng([cfg.seed, 7])
    for frac in OCCLUSIONS:
        cond[f"occlusion {frac:.0%}"] = (
            "main",
            np.asarray(
                [occlude(im, src[orng.integers(len(src))], frac, orng)[0] for im in nominal]
            ),
            "nominal",
        )

    log(f"  {scene}: locating {len(cond)} conditions x {n} images ...")
    rows: dict[str, Any] = {}
    for name, (key, imgs, ref) in cond.items():
        plain_m, robust_m = models[key]
        rows[name] = {
            "model": key,
            "reference": ref,
            "clipped_fraction": float(np.mean((imgs == 255) | (imgs == 0))),
            "plain": _errors(
                plain_m, dofs, qa, zero_mean(imgs) if key == MEAN_SUBTRACTED else imgs, robust=False
            ),
        }
        if robust_m is not None:
            rows[name]["robust"] = _errors(robust_m, dofs, qa, imgs, robust=True)
    for r in rows.values():
        for kind in ("plain", "robust"):
            if kind not in r or kind not in rows[r["reference"]]:
                continue
            nom = rows[r["reference"]][kind]["translation_mm"]["mean"]
            r[kind]["ratio_to_nominal"] = (
                r[kind]["translation_mm"]["mean"] / nom if nom > 0 else math.nan
            )
    # locate time on the nominal windows, best of 3 passes (the machine is shared)
    timing = {}
    for kind, fn in (("plain", model.locate), ("robust", model_r.locate_robust)):
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for im in nominal:
                fn(im)
            best = min(best, (time.perf_counter() - t0) / len(nominal))
        timing[kind] = best * 1e3
    return {
        "default_ambient": default_ambient,
        "exposure_mode": main_mode,
        "locate_ms": timing,
        "appearance": rows,
    }


def run_bench(cfg: RobustnessBenchConfig, log: Any = print) -> dict[str, Any]:
    """Run every scene; returns ``{"config": ..., "scenes": {name: section}}``."""
    t0 = time.perf_counter()
    scenes = {}
    for s in cfg.scenes:
        log(f"scene {s}")
        scenes[s] = bench_scene(s, cfg, log)
    return {"config": asdict(cfg), "scenes": scenes, "wall_s": time.perf_counter() - t0}


# --------------------------------------------------------------------------- tables
def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def format_tables(result: dict[str, Any]) -> str:
    """Markdown tables of :func:`run_bench`'s result."""
    lines: list[str] = []
    for scene, sec in result["scenes"].items():
        thr = sec["threshold"]
        lines.append(
            f"\n### {scene}  (threshold on d: model {thr['model']:.4f}, calibrated "
            f"{thr['calibrated']:.4f}, robust {thr['calibrated_robust']:.4f}; held-out d median "
            f"{thr['held_out_d']['median']:.4f}, max {thr['held_out_d']['max']:.4f}"
            + (
                f"; face test: model {_fmt(thr.get('model_face'))}, calibrated "
                f"{_fmt(thr['calibrated_face'])}"
                if "calibrated_face" in thr
                else ""
            )
            + ")"
        )
        if "detection" in sec:
            det = sec["detection"]
            first = next(iter(det.values()))
            sets = [k for k in first if isinstance(first[k], dict)]
            lines.append("")
            lines.append(
                "| threshold | " + " | ".join(sets) + " | detected | false alarms | target |"
            )
            lines.append("|---" * (len(sets) + 4) + "|")
            for name, row in det.items():
                cells = [f"{row[s]['flagged']}/{row[s]['n']}" for s in sets]
                lines.append(
                    f"| {name} | "
                    + " | ".join(cells)
                    + f" | {row['detection_rate']:.1%} | {row['false_alarm_rate']:.1%} | "
                    + ("met" if row["target_met"] else "**missed**")
                    + " |"
                )
        if "appearance" in sec:
            rows = sec["appearance"]
            theta = "rotation_deg" in rows["nominal"]["plain"]
            lines.append("")
            cols = ["mean mm", "p95 mm"] + (["mean deg"] if theta else []) + ["x ref", "flagged"]
            lines.append(
                "| condition | clipped | "
                + " | ".join(f"plain {c}" for c in cols)
                + " | "
                + " | ".join(f"robust {c}" for c in cols)
                + " | ref |"
            )
            lines.append("|---" * (3 + 2 * len(cols)) + "|")
            for name, r in rows.items():
                clip = r.get("clipped_fraction")
                cells = ["-" if clip is None else f"{clip:.1%}"]
                for kind in ("plain", "robust"):
                    v = r.get(kind)
                    if v is None:
                        cells += ["-"] * len(cols)
                        continue
                    t = v["translation_mm"]
                    cells += [f"{t['mean']:.3f}", f"{t['p95']:.3f}"]
                    if theta:
                        cells.append(f"{v['rotation_deg']['mean']:.3f}")
                    cells += [
                        f"{v.get('ratio_to_nominal', math.nan):.2f}",
                        f"{v['flagged']}/{v['n']}",
                    ]
                ref = r.get("reference", "nominal")
                lines.append(
                    f"| {name} | " + " | ".join(cells) + f" | {'' if ref == name else ref} |"
                )
            lt = sec["locate_ms"]
            lines.append(
                f"\nlocate time per window (best of 3 passes): plain {lt['plain']:.2f} ms, "
                f"robust {lt['robust']:.2f} ms; learning and positioning exposure: "
                f"{sec.get('exposure_mode', 'fixed')}"
            )
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``eigenservo bench robustness``."""
    parser.add_argument("--quick", action="store_true", help="fewer test images (a few minutes)")
    parser.add_argument("--json", metavar="OUT", help="write the results JSON here")
    parser.add_argument(
        "--scenes", default=",".join(BENCH_SCENES), help="comma-separated (pcb,hole-slot,socket)"
    )
    parser.add_argument(
        "--parts", default=",".join(PARTS), help="comma-separated: detection,appearance"
    )
    parser.add_argument(
        "--appearance-scenes",
        default=",".join(APPEARANCE_SCENES),
        help="scenes that also get the appearance part (pcb,hole-slot)",
    )
    parser.add_argument("--margin", type=float, default=1.5, help="calibration margin (1.5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=None, help="render processes")
    parser.add_argument(
        "--cache",
        default="runs/.cache/robustness",
        help="learning-image cache directory ('' for none)",
    )


def _config_from_args(args: argparse.Namespace) -> RobustnessBenchConfig:
    kwargs: dict[str, Any] = dict(QUICK) if args.quick else {}
    return RobustnessBenchConfig(
        scenes=tuple(s.strip() for s in args.scenes.split(",") if s.strip()),
        parts=tuple(s.strip() for s in args.parts.split(",") if s.strip()),
        appearance_scenes=tuple(s.strip() for s in args.appearance_scenes.split(",") if s.strip()),
        margin=args.margin,
        seed=args.seed,
        workers=args.workers,
        cache=args.cache or None,
        **kwargs,
    )


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print the tables, write ``--json``; 2 on bad input."""
    try:
        cfg = _config_from_args(args)
    except ValueError as exc:
        print(f"bench robustness: {exc}", file=sys.stderr)
        return 2
    from app.experiments.provenance import RunRecord, command_line

    record = RunRecord(command_line("bench robustness", __file__))
    result = run_bench(cfg, log=lambda m: print(m, file=sys.stderr, flush=True))
    result["provenance"] = record.finish(
        trials=cfg.n_in, quick=bool(args.quick), seed=cfg.seed, margin=cfg.margin
    )
    print(format_tables(result))
    if args.json:
        write_json_atomic(args.json, result)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m app.robustness.bench``."""
    parser = argparse.ArgumentParser(
        prog="python -m app.robustness.bench", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
