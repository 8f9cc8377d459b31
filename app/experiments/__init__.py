"""app.experiments: the one engine behind the CLI and the GUI.

Frozen, validated configs in SI units; functions that take ``progress=`` /
``on_step=`` callbacks and a ``cancel=`` :class:`threading.Event`, and return
frozen results with a ``to_json()`` report (mm and degrees).  No UI code.

Configs (``app.experiments.config``)
    ``LearnConfig(scene, dofs, half_range, grid, window_px, dims, seed, noise,
    supersample, prefilter, prefilter_sigma_px, density, mesh_path,
    texture_path, workers, threshold_images)`` — half_range in m (x, y, z) / rad (theta);
    ``learn_config_for_scene`` adds a 1 px Gaussian prefilter and 30 held-out
    threshold renders (``prefilter="none"`` / ``threshold_images=0`` turn them off).
    ``PositionConfig(trials=1000, seed, mode="single_shot"|"closed_loop",
    max_iterations, tolerance_m, tolerance_rad, range_fraction, noise,
    repeatability_m, workers)``.
    ``TrackConfig(speed_m_s=0.05, duration_s, frame_rate_hz=30, delay_frames=1,
    controller="pid"|"alpha_beta"|"kalman", kp, ki, kd, alpha, beta,
    process_noise, measurement_noise_m, lead_s, lost_distance, settle_s, noise, seed)``.
    ``config_to_dict`` / ``config_from_dict``; ``learn_config_for_scene(scene, **overrides)``.

Events (``app.experiments.events``)
    ``Progress(stage, done, total, message)`` with ``.fraction``;
    ``TrialStep`` (one positioning iteration); ``TrackStep`` (one tracking frame);
    both carry ``rejected_fraction`` (float, robust locate) or None;
    ``Cancelled`` (raised when ``cancel`` is set); ``check_cancel(cancel)``.

Engine (importing these loads ``rig`` and ``eigenspace``).  The functions
``learn``, ``position``, ``track`` and ``snapshot`` live in the modules
``learning``, ``positioning``, ``tracking`` and ``snapshots`` (a module and a
function never share a name): ``ex.learn(cfg)``, ``ex.learning.acquire_images(cfg)``.
    ``learn(config, *, out=None, keep_images=False, progress, cancel) -> LearnResult``
    (``.model``, ``.config``, ``.path``, ``.learn_s``, ``.summary()``);
    = ``acquire_images(config, *, progress, cancel) -> (M, H, W) uint8`` then
    ``fit_images(config, images, *, out=None, acquire_s=0, progress) -> LearnResult``;
    ``load_model(path) -> LoadedModel`` (``.model``, ``.config``, ``.path``);
    ``position(model_or_path, config, *, progress, on_step, cancel) -> PositionResult``
    (``.records``, ``.translation_errors_mm``, ``.to_json()``);
    ``run_trial(robot, model, learn_config, position_config, index, q_start=None, *, camera=None)``
    (a ``app.devices.Robot``, also the ``Camera`` unless given) ``-> TrialRecord``;
    ``track(model_or_path, config, *, progress, on_step, cancel, world=None) -> TrackResult``
    (time series arrays, ``.to_json()``);
    ``snapshot(scene, q, out, *, window_px, ...)``;
    ``run_script(path_or_dict, *, run_dir, progress, cancel) -> ScriptResult``;
    ``bench_paper(*, quick=False, ...) -> dict``.

Records (``app.experiments.runs``, ``app.experiments.figures``)
    ``make_run_folder(name, run_dir=None) -> RunFolder``; ``write_json_atomic``;
    ``plot_position_histogram(result, path)``, ``plot_tracking(result, path)``.

Control laws (``app.experiments.control``): ``PID``, ``AlphaBeta``, ``Kalman``, ``make_controller``.
Units (``app.experiments.units``): ``parse_length_m``, ``parse_angle_rad``,
``parse_speed_m_s``, ``parse_duration_s``, ``parse_rate_hz``, ``parse_dof_values``.
"""

from __future__ import annotations

import importlib
from typing import Any

from .config import (
    DOF_NAMES,
    LearnConfig,
    PositionConfig,
    TrackConfig,
    config_from_dict,
    config_to_dict,
)
from .errors import ConfigError, ExperimentError, ModelMismatch
from .events import Cancelled, Progress, TrackStep, TrialStep, check_cancel

_LAZY = {
    "learn": "learning",
    "acquire_images": "learning",
    "fit_images": "learning",
    "learn_config_for_scene": "learning",
    "load_model": "learning",
    "LearnResult": "learning",
    "LoadedModel": "learning",
    "grid_points": "learning",
    "learning_points": "learning",
    "grid_axes": "learning",
    "position": "positioning",
    "run_trial": "positioning",
    "trial_displacement": "positioning",
    "PositionResult": "positioning",
    "TrialRecord": "positioning",
    "track": "tracking",
    "TrackResult": "tracking",
    "snapshot": "snapshots",
    "run_script": "script",
    "ScriptResult": "script",
    "bench_paper": "bench",
    "make_run_folder": "runs",
    "RunFolder": "runs",
    "write_json_atomic": "runs",
    "plot_position_histogram": "figures",
    "plot_tracking": "figures",
    "PID": "control",
    "AlphaBeta": "control",
    "Kalman": "control",
    "make_controller": "control",
}

__all__ = [
    "DOF_NAMES",
    "Cancelled",
    "ConfigError",
    "ExperimentError",
    "LearnConfig",
    "ModelMismatch",
    "PositionConfig",
    "Progress",
    "TrackConfig",
    "TrackStep",
    "TrialStep",
    "check_cancel",
    "config_from_dict",
    "config_to_dict",
    *_LAZY,
]


# the engine's modules: a module and a function never share a name (``learning.learn``)
_MODULES = ("learning", "positioning", "tracking", "snapshots", "script", "bench", "control")


def __getattr__(name: str) -> Any:
    # engine names load rig/eigenspace on first use, so configs import fast
    if name in _MODULES:
        return importlib.import_module(f".{name}", __name__)
    if name in _LAZY:
        mod = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(mod, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
