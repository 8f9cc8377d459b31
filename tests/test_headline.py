"""Headline accuracy figures guarded against regression (slow suite).

A reduced-trial run of the paper bench must not be more than 30 % worse than
the committed full run in ``results/`` (``results/paper.json``,
``results/tracking.json``; the README renders its tables from the same files).

The bound for a mean over ``n`` reduced trials is

    1.3 x committed mean + Z x committed std / sqrt(n)

the second term being the sampling error of an ``n``-trial mean (the
committed run's per-trial standard deviation; the reduced run's trials are
the first ``n`` of the committed run's seeded sequence, so this overstates
it a little).  With Z = 3 a run as good as the committed one fails by chance
about once in 700 (normal approximation).  The tracking run is the bench's
whole run (same duration and seed as committed), so its bound is 1.3 x the
committed RMS with no sampling term.

Budget: about 2-3 minutes on an idle 2-core machine (learning four models is
most of it). It runs through ``eigenservo bench paper``, so it also guards the
command that regenerates the committed file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRIALS = 40
Z = 3.0
WORSE = 1.3

#: (experiment, mode, figure): the headline figures.
HEADLINES = (
    ("pcb-21", "single_shot", "translation_error_mm"),
    ("pcb-21", "closed_loop", "translation_error_mm"),
    ("pcb-16", "single_shot", "translation_error_mm"),
    ("hole-slot-10d", "single_shot", "translation_error_mm"),
    ("hole-slot-10d", "single_shot", "rotation_error_deg"),
)


def _committed(name: str) -> dict:
    path = ROOT / "results" / name
    if not path.is_file():
        pytest.fail(f"{path} is missing (the README's figures come from it)")
    return json.loads(path.read_text(encoding="utf-8"))


def bound(mean: float, std: float, n: int) -> float:
    """The largest reduced-trial mean accepted: see the module docstring."""
    return WORSE * mean + Z * std / math.sqrt(n)


def test_bound_formula():
    assert bound(0.1, 0.0, 40) == pytest.approx(0.13)
    assert bound(0.1, 0.04, 16) == pytest.approx(0.13 + 0.03)


@pytest.mark.slow
def test_headline_figures_within_30_percent_of_committed(tmp_path):
    from app.cli import main

    # Through the command line, as a user regenerates results/paper.json.
    names = tuple(dict.fromkeys(n for n, _, _ in HEADLINES))
    out = tmp_path / "bench.json"
    argv = ["bench", "paper", "--trials", str(TRIALS), "--only", ",".join((*names, "tracking")),
            "--json", str(out), "--run-dir", str(tmp_path / "bench"), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    got = json.loads(out.read_text(encoding="utf-8"))
    paper = {e["name"]: e for e in _committed("paper.json")["experiments"]}
    tracking = _committed("tracking.json")["tracking"]
    rows = {e["name"]: e for e in got["experiments"]}
    failures = []
    for name, mode, figure in HEADLINES:
        ref = paper[name][mode][figure]
        limit = bound(ref["mean"], ref["std"], TRIALS)
        value = rows[name][mode][figure]["mean"]
        if not value <= limit:
            failures.append(
                f"{name} {mode} {figure}: {value:.4f} > {limit:.4f} "
                f"(committed {ref['mean']:.4f} +- {ref['std']:.4f})"
            )
    t = got["tracking"]
    assert tracking["speed_mm_s"] == pytest.approx(50.0)  # the headline: 5 cm/s
    assert t["speed_mm_s"] == pytest.approx(tracking["speed_mm_s"])
    limit = WORSE * tracking["rms_distance_error_mm"]
    if not t["rms_distance_error_mm"] <= limit:
        failures.append(f"tracking RMS {t['rms_distance_error_mm']:.4f} > {limit:.4f} mm")
    assert not failures, "; ".join(failures)
