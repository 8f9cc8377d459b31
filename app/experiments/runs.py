"""Run folders and atomic JSON files.

Every run writes ``runs/<timestamp>-<name>/`` (or a folder the caller chooses)
holding ``config.json``, the model, ``results.json`` and PNG figures, so that
nothing is lost and runs can be compared later.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eigenspace.atomic import write_text_atomic

__all__ = ["RunFolder", "make_run_folder", "to_jsonable", "write_json_atomic"]

DEFAULT_RUNS_DIR = Path("runs")


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays, tuples and Paths into JSON-able values (NaN -> null)."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, Path):
        return str(value)
    return value


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as JSON to ``path`` atomically (``eigenspace.atomic``: temp file + rename)."""
    text = json.dumps(to_jsonable(data), indent=1, allow_nan=False) + "\n"
    return write_text_atomic(Path(path), text)


@dataclass(frozen=True)
class RunFolder:
    """A run's folder: ``path`` and the names of what it holds."""

    path: Path

    @property
    def config_path(self) -> Path:
        return self.path / "config.json"

    @property
    def results_path(self) -> Path:
        return self.path / "results.json"

    @property
    def model_path(self) -> Path:
        return self.path / "model.npz"

    def figure(self, name: str) -> Path:
        """Path of a PNG figure in the folder."""
        return self.path / f"{name}.png"

    def write_config(self, data: Any) -> Path:
        return write_json_atomic(self.config_path, data)

    def write_results(self, data: Any) -> Path:
        return write_json_atomic(self.results_path, data)

    def copy_model(self, model_file: str | os.PathLike[str]) -> Path:
        """Copy a model file into the folder (no-op if it is already there)."""
        src = Path(model_file)
        if src.resolve() != self.model_path.resolve():
            shutil.copyfile(src, self.model_path)
        return self.model_path


def make_run_folder(name: str, run_dir: str | os.PathLike[str] | None = None) -> RunFolder:
    """Create the run folder.

    Parameters
    ----------
    name : str
        Short name of the run (``learn``, ``position``, ``bench-paper``...).
    run_dir : path or None
        The folder to use (created if needed); None = ``runs/<UTC timestamp>-<name>/``
        under the current directory (a numeric suffix keeps it unique).
    """
    if run_dir is not None:
        path = Path(run_dir)
        path.mkdir(parents=True, exist_ok=True)
        return RunFolder(path)
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-") or "run"
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = DEFAULT_RUNS_DIR / f"{stamp}-{slug}"
    path, i = base, 1
    while True:
        try:
            path.mkdir(parents=True, exist_ok=False)
            return RunFolder(path)
        except FileExistsError:
            i += 1
            path = base.with_name(f"{base.name}-{i}")
