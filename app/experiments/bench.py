"""``bench paper``: every experiment of the paper, in simulation, side by side with its figures.

Experiments (names are stable; the JSON layout is documented in the README):

* ``pcb-16`` / ``pcb-21`` — PCB, x-y over 2 cm x 2 cm, 16 x 16 / 21 x 21 images,
  15-D eigenspace, 128 px window (Fig. 5(c,d): 0.676 / 0.151 mm mean error).
* ``hole-slot-5d`` / ``hole-slot-10d`` — object with hole and slot, x, y over
  +-1 cm and theta over +-10 deg, 11^3 images, 5-D / 10-D (Fig. 6(c,d)), with
  a 256 px window.  Both use the same learning images (acquired once).
* ``hole-slot-5d-w128`` / ``hole-slot-10d-w128`` — the same with the PCB's
  128 px window, kept for comparison.

Why the hole-slot window is 256 px (the paper gives the PCB's window, 128 x
128, but not the hole-slot's; it asks only for a window that "includes
sufficient object detail" with the object filling "a large section of the
image").  Diagnosis on 400 random displacements, 10-D, 128 px: single-shot
0.18 mm / 0.21 deg whether the test images are noisy or noiseless, so not
sensor noise; the error vector lies to 99.6 % along the weakest direction of
the manifold's Jacobian (y and theta, correlation -1: the camera is 5 cm off
the roll axis, so a 1 deg turn is a 0.9 mm shift plus an in-window rotation
of only 1.1 px at the edge); the manifold at the true q is 0.002 away from the
image's projection (interpolation between the 8 px / 2 deg learning steps;
rendering jitter along fine sweeps is 0.00025), more than at the estimate.
That interpolation error is the same for a 0..8 px Gaussian prefilter and for
B-spline orders 2..4, and weighting the eigenspace coordinates by their
interpolation error does not help; 5, 8, 12, 15, 20 dimensions are all worse
than 10.  What helps is more rotation signal: a larger window.  With the same
grid, 10-D, 1 px prefilter: 192 px 0.073 mm / 0.088 deg, 256 px 0.048 mm /
0.059 deg (the sensor is 384 px high).  The cost: 4x the pixels to render,
prefilter and project (see ``learn_s`` and ``locate_ms``).  In 5-D the larger
window's manifold comes closer to itself: 17 of 1000 single-shot trials of
``hole-slot-5d`` land on a wrong branch (1-14 mm, with d as small as a right
match), so its mean is 0.157 mm with a median of 0.062 mm; 10-D has none.
* tracking — the socket on the turntable, 13^3 images over +-1 cm, +-10 deg,
  10-D, 96 px window, at 5 cm/s (ten times the paper's speed), 30 Hz camera,
  one frame of delay, for the paper's 19 cm of travel.

All models use a Gaussian prefilter of 1 px (``eigenspace.Prefilter``): the
rig's textures are sharper than the paper's optics, and without it the
manifold interpolates 4-pixel learning steps less well (on pcb-21, 100
single-shot trials: 0.078 mm mean without, 0.028 mm with).  The blur costs
precision near q = 0 (closed loop 0.0145 mm with, 0.008 mm without), so each
positioning experiment also fits the same images without the prefilter and
closed-loop trials switch to that sharp model after the first move (coarse to
fine); learning time counts both fits.

The pcb experiments render at supersampling 4 (the rig's default is 2).  The
closed loop ends where the sharp model's samples near q = 0 put it, and
TinyRenderer looks the board's texture up nearest-texel, so at 2 the figure
follows how the render samples fall on the texels there (moving the principal
point by a quarter of a sample moved it between 0.006 and 0.017 mm): a property
of the simulated camera, not of the method, which a camera integrating over its
pixels does not have.  Chosen on trials of seed 1 (the committed run is seed
0), pcb-21, 150 trials, closed-loop / single-shot mean: supersampling 2
0.0152 / 0.0261 mm, 4 0.0043 / 0.0187 mm, 6 0.0026 / 0.0174 mm at 2.4x the
learning time of 4.

Each positioning experiment runs the same seeded trials single-shot and
closed-loop.  ``quick=True`` keeps the names and setups but runs fewer trials
and a shorter tracking run.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from .config import LearnConfig, PositionConfig, TrackConfig, config_to_dict
from .events import ProgressFn, check_cancel, emit
from .runs import RunFolder, make_run_folder

__all__ = [
    "PAPER_EXPERIMENTS", "PaperExperiment", "Target", "TargetCheck", "bench_paper",
    "check_targets", "format_table",
]  # fmt: skip


@dataclass(frozen=True)
class Target:
    """An accuracy target of one positioning mode: ``figure`` of ``mode`` at most ``at_most``.

    Attributes
    ----------
    mode : {"single_shot", "closed_loop"}
        Which trials of the experiment.
    figure : {"mean_mm", "mean_deg"}
        Mean translation error [mm] or mean rotation error [deg] over the trials.
    at_most : float
        The bound, in the figure's unit.
    """

    mode: Literal["single_shot", "closed_loop"]
    figure: Literal["mean_mm", "mean_deg"]
    at_most: float

    @property
    def unit(self) -> str:
        return "mm" if self.figure == "mean_mm" else "deg"


@dataclass(frozen=True)
class TargetCheck:
    """A target against the figure a bench run measured (``value`` None: not measured)."""

    target: Target
    value: float | None

    @property
    def met(self) -> bool | None:
        return None if self.value is None else self.value <= self.target.at_most


@dataclass(frozen=True)
class PaperExperiment:
    """One row of the paper table: the learning setup, the paper's reported errors, our targets."""

    name: str
    learn: LearnConfig
    paper_mean_mm: float
    paper_std_mm: float
    paper_mean_deg: float | None = None
    paper_std_deg: float | None = None
    shares_images_with: str | None = None
    targets: tuple[Target, ...] = ()


def _both_modes(
    figure: Literal["mean_mm", "mean_deg"], single: float, closed: float
) -> tuple[Target, ...]:
    return (Target("single_shot", figure, single), Target("closed_loop", figure, closed))


_XY = ("x", "y")
_PF: dict[str, Any] = {"prefilter": "gaussian", "prefilter_sigma_px": 1.0}
_XYT = ("x", "y", "theta")
_TEN_DEG = math.radians(10.0)
PCB_SUPERSAMPLE = 4  # see the module docstring
HOLE_SLOT_WINDOW_PX = 256  # see the module docstring (the PCB's 128 px: the -w128 rows)
_HS: dict[str, Any] = {"scene": "hole-slot", "dofs": _XYT, "half_range": (0.01, 0.01, _TEN_DEG),
       "grid": (11, 11, 11), **_PF}  # fmt: skip

PAPER_EXPERIMENTS: tuple[PaperExperiment, ...] = (
    PaperExperiment(
        "pcb-16",
        LearnConfig(scene="pcb", dofs=_XY, half_range=(0.01, 0.01), grid=(16, 16), dims=15,
                    window_px=128, supersample=PCB_SUPERSAMPLE, **_PF),
        0.676, 0.693,
        targets=_both_modes("mean_mm", 0.1, 0.1),
    ),
    PaperExperiment(
        "pcb-21",
        LearnConfig(scene="pcb", dofs=_XY, half_range=(0.01, 0.01), grid=(21, 21), dims=15,
                    window_px=128, supersample=PCB_SUPERSAMPLE, **_PF),
        0.151, 0.107,
        targets=_both_modes("mean_mm", 0.03, 0.01),
    ),
    PaperExperiment(
        "hole-slot-5d",
        LearnConfig(dims=5, window_px=HOLE_SLOT_WINDOW_PX, **_HS),
        0.291, 0.119, 0.56, 0.45,
    ),
    PaperExperiment(
        "hole-slot-10d",
        LearnConfig(dims=10, window_px=HOLE_SLOT_WINDOW_PX, **_HS),
        0.271, 0.116, 0.44, 0.33,
        shares_images_with="hole-slot-5d",
        targets=_both_modes("mean_mm", 0.1, 0.1) + _both_modes("mean_deg", 0.1, 0.1),
    ),
    PaperExperiment(
        "hole-slot-5d-w128",
        LearnConfig(dims=5, window_px=128, **_HS),
        0.291, 0.119, 0.56, 0.45,
    ),
    PaperExperiment(
        "hole-slot-10d-w128",
        LearnConfig(dims=10, window_px=128, **_HS),
        0.271, 0.116, 0.44, 0.33,
        shares_images_with="hole-slot-5d-w128",
    ),
)  # fmt: skip

TRACK_LEARN = LearnConfig(
    scene="socket", dofs=_XYT, half_range=(0.01, 0.01, _TEN_DEG), grid=(13, 13, 13), dims=10,
    window_px=96, **_PF,
)  # fmt: skip
PAPER_TRAVEL_M = 0.19  # the paper's turntable run: 90 deg, 19 cm


@dataclass(frozen=True)
class BenchOptions:
    """What ``bench_paper`` runs."""

    trials: int = 1000
    seed: int = 0
    workers: int | None = None
    track_speed_m_s: float = 0.05
    track_rate_hz: float = 30.0
    track_duration_s: float | None = None  # None: the paper's 19 cm of travel
    experiments: tuple[str, ...] = field(
        default_factory=lambda: (*[e.name for e in PAPER_EXPERIMENTS], "tracking")
    )
    max_iterations: int = 5


def _position_cfg(opts: BenchOptions, mode: str) -> PositionConfig:
    return PositionConfig(
        trials=opts.trials, seed=opts.seed, mode=mode,  # type: ignore[arg-type]
        max_iterations=opts.max_iterations, workers=opts.workers,
    )  # fmt: skip


def bench_paper(
    *,
    quick: bool = False,
    options: BenchOptions | None = None,
    run_dir: str | Path | None = None,
    folder: RunFolder | None = None,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Run the paper's experiments and return the bench JSON.

    Parameters
    ----------
    quick : bool
        100 trials per mode and 3 s of tracking instead of 1000 and 3.8 s.
    options : BenchOptions, optional
        Overrides (trials, seed, workers, which experiments).
    run_dir, folder
        Where models, figures and ``results.json`` go (default ``runs/<ts>-bench-paper``).
    command : str, optional
        The command recorded in ``provenance`` (default: this process's
        arguments as an ``eigenservo bench paper`` command).

    Returns
    -------
    dict
        ``{"experiments": [{"name", "paper": {"mean_mm", "std_mm", "mean_deg",
        "std_deg"}, "single_shot": {...}, "closed_loop": {...}, "learn_s",
        "locate_ms", ...}], "tracking": {...}, "quick", "trials", "elapsed_s",
        "provenance": {"command", "date_utc", "loadavg_*", ...}}``.
    """
    from .figures import plot_position_histogram, plot_tracking
    from .learning import LoadedModel, acquire_images, fit_images
    from .positioning import position
    from .provenance import RunRecord, command_line
    from .tracking import track

    opts = options or BenchOptions()
    if quick and options is None:
        opts = replace(opts, trials=100, track_duration_s=3.0)
    folder = folder or make_run_folder("bench-paper", run_dir)
    (folder.path / "models").mkdir(exist_ok=True)
    t_start = time.perf_counter()
    record = RunRecord(command or command_line("bench paper"))
    selected = [e for e in PAPER_EXPERIMENTS if e.name in opts.experiments]
    total = len(selected) + ("tracking" in opts.experiments)
    folder.write_config({"command": "bench paper", "quick": quick, "options": _opts_dict(opts)})
    out: dict[str, Any] = {"quick": quick, "trials": opts.trials, "experiments": []}
    images_cache: dict[str, tuple[Any, float]] = {}
    done = 0
    for exp in selected:
        check_cancel(cancel)
        emit(progress, "bench", done, total, exp.name)
        key = exp.shares_images_with if exp.shares_images_with in images_cache else exp.name
        if key in images_cache:
            images, acquire_s = images_cache[key]
        else:
            t0 = time.perf_counter()
            images = acquire_images(exp.learn, progress=progress, cancel=cancel)
            acquire_s = time.perf_counter() - t0
            images_cache[exp.name] = (images, acquire_s)
        res = fit_images(
            exp.learn, images, out=folder.path / "models" / f"{exp.name}.npz",
            acquire_s=acquire_s, progress=progress,
        )  # fmt: skip
        # coarse to fine: the same images without the prefilter give a sharper
        # model that closed-loop positioning uses after the first move
        sharp_cfg = replace(exp.learn, prefilter=None)
        sharp = fit_images(sharp_cfg, images, out=folder.path / "models" / f"{exp.name}-fine.npz")
        loaded = LoadedModel(res.model, res.config, res.path, sharp.model, sharp.path)
        row: dict[str, Any] = {
            "name": exp.name,
            "scene": exp.learn.scene,
            "grid": list(exp.learn.grid),
            "dims": exp.learn.dims,
            "images": exp.learn.n_images,
            "paper": {
                "mean_mm": exp.paper_mean_mm,
                "std_mm": exp.paper_std_mm,
                "mean_deg": exp.paper_mean_deg,
                "std_deg": exp.paper_std_deg,
            },
        }
        for mode in ("single_shot", "closed_loop"):
            check_cancel(cancel)
            pr = position(loaded, _position_cfg(opts, mode), progress=progress, cancel=cancel)
            js = pr.to_json()
            plot_position_histogram(pr, folder.figure(f"{exp.name}-{mode}"))
            row[mode] = js
        row["learn_s"] = res.learn_s + sharp.fit_s
        row["acquire_s"] = res.acquire_s
        row["fit_s"] = res.fit_s + sharp.fit_s
        row["images_shared_with"] = exp.shares_images_with if key != exp.name else None
        row["locate_ms"] = row["single_shot"]["locate_ms"]["median"]
        out["experiments"].append(row)
        if not any(e.shares_images_with == key for e in selected[selected.index(exp) + 1 :]):
            images_cache.pop(key, None)  # free the images once no later experiment needs them
        done += 1
        folder.write_results(out)
    if "tracking" in opts.experiments:
        check_cancel(cancel)
        emit(progress, "bench", done, total, "tracking")
        t0 = time.perf_counter()
        images = acquire_images(TRACK_LEARN, progress=progress, cancel=cancel)
        res = fit_images(
            TRACK_LEARN, images, out=folder.path / "models" / "socket-13.npz",
            acquire_s=time.perf_counter() - t0, progress=progress,
        )  # fmt: skip
        del images
        duration = opts.track_duration_s or PAPER_TRAVEL_M / max(opts.track_speed_m_s, 1e-6)
        tcfg = TrackConfig(
            speed_m_s=opts.track_speed_m_s, frame_rate_hz=opts.track_rate_hz,
            duration_s=duration, seed=opts.seed,
        )  # fmt: skip
        tr = track(LoadedModel(res.model, res.config, res.path), tcfg, progress=progress,
                   cancel=cancel)  # fmt: skip
        plot_tracking(tr, folder.figure("tracking"))
        tj = tr.to_json()
        tj.update(
            {
                "name": "socket-13-10d",
                "grid": list(TRACK_LEARN.grid),
                "dims": TRACK_LEARN.dims,
                "learn_s": res.learn_s,
                "paper": {"speed_mm_s": 5.0, "cycle_hz": 4.0},
            }
        )
        out["tracking"] = tj
        done += 1
    out["elapsed_s"] = time.perf_counter() - t_start
    out["run_folder"] = str(folder.path)
    out["provenance"] = record.finish(
        trials=opts.trials, quick=quick, seed=opts.seed, experiments=list(opts.experiments)
    )
    folder.write_results(out)
    emit(progress, "bench", total, total)
    return out


def check_targets(row: dict[str, Any]) -> list[TargetCheck]:
    """The declared targets of one experiment row of the bench JSON, against its figures.

    Parameters
    ----------
    row : dict
        One entry of ``bench_paper(...)["experiments"]``.

    Returns
    -------
    list of TargetCheck
        One per target of the experiment named ``row["name"]`` (empty for
        experiments without targets or names this bench does not declare).
    """
    exp = next((e for e in PAPER_EXPERIMENTS if e.name == row.get("name")), None)
    if exp is None:
        return []
    key = {"mean_mm": "translation_error_mm", "mean_deg": "rotation_error_deg"}
    return [
        TargetCheck(t, (row.get(t.mode) or {}).get(key[t.figure], {}).get("mean"))
        for t in exp.targets
    ]


def _opts_dict(opts: BenchOptions) -> dict[str, Any]:
    return {
        "trials": opts.trials,
        "seed": opts.seed,
        "workers": opts.workers,
        "track_speed_m_s": opts.track_speed_m_s,
        "track_rate_hz": opts.track_rate_hz,
        "track_duration_s": opts.track_duration_s,
        "experiments": list(opts.experiments),
        "max_iterations": opts.max_iterations,
        "learn": {e.name: config_to_dict(e.learn) for e in PAPER_EXPERIMENTS},
        "track_learn": config_to_dict(TRACK_LEARN),
    }


def _f(v: Any, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def format_table(bench: dict[str, Any]) -> str:
    """The side-by-side table printed by ``eigenservo bench paper``."""
    head = (
        f"{'experiment':<18} {'images':>6} {'K':>3} | {'paper mm':>13} | {'single-shot mm':>15} | "
        f"{'closed-loop mm':>15} | {'paper deg':>11} | {'single deg':>11} | {'closed deg':>11} | "
        f"{'oor':>4} | {'learn s':>7} | {'locate ms':>9}"
    )
    lines = [head, "-" * len(head)]
    for r in bench.get("experiments", []):
        p, s, c = r["paper"], r["single_shot"], r["closed_loop"]
        st, ct = s["translation_error_mm"], c["translation_error_mm"]
        sr, cr = s.get("rotation_error_deg", {}), c.get("rotation_error_deg", {})
        lines.append(
            f"{r['name']:<18} {r['images']:>6} {r['dims']:>3} | "
            f"{_f(p['mean_mm']):>6}/{_f(p['std_mm']):<6} | "
            f"{_f(st['mean'], 4):>7}/{_f(st['std'], 4):<7} | "
            f"{_f(ct['mean'], 4):>7}/{_f(ct['std'], 4):<7} | "
            f"{_f(p['mean_deg'], 2):>5}/{_f(p['std_deg'], 2):<5} | "
            f"{_f(sr.get('mean'), 3):>5}/{_f(sr.get('std'), 3):<5} | "
            f"{_f(cr.get('mean'), 3):>5}/{_f(cr.get('std'), 3):<5} | "
            f"{s['out_of_range'] + c['out_of_range']:>4} | {r['learn_s']:>7.1f} | "
            f"{_f(r['locate_ms'], 2):>9}"
        )
    t = bench.get("tracking")
    if t:
        lines.append("")
        lines.append(
            f"tracking {t['name']} at {t['speed_mm_s']:.0f} mm/s, {t['frame_rate_hz']:.0f} Hz camera, "
            f"delay {t['delay_frames']} frame, {t['controller']}: RMS {t['rms_distance_error_mm']:.4f} mm, "
            f"max {t['max_distance_error_mm']:.4f} mm, lost frames {t['lost_frames']}, "
            f"cycle median {t['cycle_ms']['median']:.1f} ms ({t['cycle_hz']:.0f} Hz); "
            f"paper: 5 mm/s at 4 Hz; learn {t['learn_s']:.1f} s"
        )
    return "\n".join(lines)
