"""Scripted runs: a TOML file of learn / position / track / bench / snapshot steps.

Format (see ``examples/*.toml``)::

    name = "quick-pcb"                 # optional; names the run folder

    [[steps]]
    kind = "learn"                     # options as `eigenservo learn` (units accepted)
    name = "pcb"                       # optional; later steps refer to the model by it
    scene = "pcb"
    range = "10mm,10mm"
    grid = "9,9"

    [[steps]]
    kind = "position"                  # options as `eigenservo position`
    model = "pcb"                      # a learned step's name or a model file; default: last learned
    trials = 50
    mode = "closed_loop"

    [[steps]]
    kind = "track"                     # options as `eigenservo track`
    speed = "5cm/s"

    [[steps]]
    kind = "bench"                     # `eigenservo bench paper`
    quick = true

Each step writes its own sub-folder ``NN-kind[-name]/`` of the run folder; the
run folder's ``results.json`` lists every step's summary.
"""

from __future__ import annotations

import threading
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import config_to_dict
from .errors import ConfigError
from .events import ProgressFn, check_cancel
from .options import parse_learn, parse_position, parse_snapshot, parse_track
from .runs import RunFolder, make_run_folder

__all__ = ["ScriptResult", "load_script", "run_script"]

KINDS = ("learn", "position", "track", "bench", "snapshot")


@dataclass(frozen=True)
class ScriptResult:
    """The run folder and one summary dict per step (``{"kind", "name", "folder", ...}``)."""

    folder: RunFolder
    steps: tuple[dict[str, Any], ...]


def load_script(source: str | Path | Mapping[str, Any]) -> dict[str, Any]:
    """Read and check a script (a TOML path or an already parsed mapping)."""
    if isinstance(source, Mapping):
        data = dict(source)
    else:
        p = Path(source)
        if not p.is_file():
            raise FileNotFoundError(f"experiment file {str(p)!r} does not exist")
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"name", "steps", "description"})
    if unknown:
        raise ConfigError(f"unknown top-level key(s) {', '.join(unknown)} (use name, steps)")
    steps = data.get("steps")
    if not isinstance(steps, list) or not steps:
        raise ConfigError("the script needs at least one [[steps]] table")
    for i, st in enumerate(steps, 1):
        if not isinstance(st, dict) or st.get("kind") not in KINDS:
            raise ConfigError(f"step {i}: kind must be one of {', '.join(KINDS)}")
    return data


def _validate(data: dict[str, Any]) -> None:
    """Parse every step's options before running anything (fail fast)."""
    learned: set[str] = set()
    for i, st in enumerate(data["steps"], 1):
        o = {k: v for k, v in st.items() if k not in ("kind", "name", "model")}
        try:
            if st["kind"] == "learn":
                parse_learn(o)
                learned.add(str(st.get("name", f"step{i}")))
            elif st["kind"] == "position":
                parse_position(o)
            elif st["kind"] == "track":
                parse_track(o)
            elif st["kind"] == "snapshot":
                parse_snapshot(o)
        except ValueError as exc:
            raise ConfigError(f"step {i} ({st['kind']}): {exc}") from None
        if st["kind"] in ("position", "track"):
            m = st.get("model")
            if m is None and not learned:
                raise ConfigError(
                    f"step {i} ({st['kind']}): no model (learn one first or set model)"
                )


def run_script(
    source: str | Path | Mapping[str, Any],
    *,
    run_dir: str | Path | None = None,
    progress: ProgressFn | None = None,
    cancel: threading.Event | None = None,
    on_step: Any = None,
    on_result: Any = None,
) -> ScriptResult:
    """Run a script's steps in order on the experiment engine.

    Parameters
    ----------
    source : path or mapping
        The TOML file (relative model paths are resolved against its folder) or its contents.
    run_dir : path, optional
        The run folder (default ``runs/<ts>-<name>``).
    progress, cancel, on_step
        Passed to every step.
    on_result : callable, optional
        Called with each step's summary dict as it finishes (for a live view).
    """
    from .bench import bench_paper, format_table
    from .figures import plot_position_histogram, plot_tracking
    from .learning import LoadedModel, learn, load_model
    from .positioning import position
    from .snapshots import snapshot
    from .tracking import track

    data = load_script(source)
    _validate(data)
    base = Path(source).parent if not isinstance(source, Mapping) else Path.cwd()
    folder = make_run_folder(str(data.get("name", "script")), run_dir)
    folder.write_config({"command": "run", "script": data})
    models: dict[str, LoadedModel] = {}
    last: LoadedModel | None = None
    summaries: list[dict[str, Any]] = []
    for i, st in enumerate(data["steps"], 1):
        check_cancel(cancel)
        kind = st["kind"]
        name = str(st.get("name", f"step{i}"))
        suffix = f"-{st['name']}" if "name" in st else ""
        sub = make_run_folder("", folder.path / f"{i:02d}-{kind}{suffix}")
        opts = {k: v for k, v in st.items() if k not in ("kind", "name", "model")}
        summary: dict[str, Any] = {"step": i, "kind": kind, "name": name, "folder": str(sub.path)}
        if kind in ("position", "track"):
            ref = st.get("model")
            if ref is None:
                assert last is not None
                loaded = last
            elif str(ref) in models:
                loaded = models[str(ref)]
            else:
                p = Path(str(ref))
                loaded = load_model(p if p.is_absolute() else base / p)
        if kind == "learn":
            cfg = parse_learn(opts)
            sub.write_config({"learn": config_to_dict(cfg)})
            res = learn(cfg, out=sub.model_path, progress=progress, cancel=cancel)
            last = models[name] = LoadedModel(res.model, res.config, res.path)
            summary.update(res.summary())
        elif kind == "position":
            pcfg = parse_position(opts)
            if pcfg.fine_model:  # a cascade: learn step names or model files, coarse to fine
                stages = [
                    models[str(r)] if str(r) in models
                    else load_model(Path(r) if Path(r).is_absolute() else base / r)
                    for r in pcfg.fine_model
                ]  # fmt: skip
                loaded = loaded.with_stages(stages)
            if pcfg.assist_model:  # a learn step's name or a model file
                r = str(pcfg.assist_model)
                helper = models[r] if r in models else load_model(
                    Path(r) if Path(r).is_absolute() else base / r
                )
                loaded = loaded.with_assist(helper, pcfg.assist_dofs)
            sub.write_config(
                {"learn": config_to_dict(loaded.config), "position": config_to_dict(pcfg)}
            )
            pr = position(loaded, pcfg, progress=progress, on_step=on_step, cancel=cancel)
            js = pr.to_json()
            sub.write_results(js)
            plot_position_histogram(pr, sub.figure("errors"))
            summary.update({k: v for k, v in js.items() if k != "errors"})
        elif kind == "track":
            tcfg = parse_track(opts)
            sub.write_config(
                {"learn": config_to_dict(loaded.config), "track": config_to_dict(tcfg)}
            )
            tr = track(loaded, tcfg, progress=progress, on_step=on_step, cancel=cancel)
            js = tr.to_json()
            sub.write_results(js)
            plot_tracking(tr, sub.figure("tracking"))
            summary.update({k: v for k, v in js.items() if k != "series"})
        elif kind == "bench":
            bad = sorted(set(opts) - {"quick"})
            if bad:
                raise ConfigError(f"step {i} (bench): unknown option(s) {', '.join(bad)}")
            bj = bench_paper(quick=bool(opts.get("quick", False)), run_dir=sub.path,
                             progress=progress, cancel=cancel)  # fmt: skip
            summary["table"] = format_table(bj)
        elif kind == "snapshot":
            scfg = parse_snapshot(opts)
            sub.write_config({"snapshot": config_to_dict(scfg)})
            written = snapshot(
                scfg.scene, scfg.displacement(), sub.path / "window.png", robot=scfg.robot,
                window_px=scfg.window_px, seed=scfg.seed, noise=scfg.noise, turntable_angle_rad=scfg.turntable_angle_rad,
            )  # fmt: skip
            summary["written"] = str(written)
        summaries.append(summary)
        if on_result is not None:
            on_result(summary)
        folder.write_results({"name": data.get("name"), "steps": summaries})
    return ScriptResult(folder, tuple(summaries))
