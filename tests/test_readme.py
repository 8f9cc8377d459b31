"""The README's benchmark tables are what the committed results files give."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.experiments import readme
from app.experiments.bench import PAPER_EXPERIMENTS, check_targets

ROOT = Path(__file__).resolve().parents[1]


def test_readme_tables_match_the_committed_results():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    names = {n for _, n, _, _ in readme._BLOCK.findall(text)}
    assert names >= {"paper", "tracking", "peers", "eigenspace", "rig", "robustness"}
    for doc in readme.DOCUMENTS:
        text = (ROOT / doc).read_text(encoding="utf-8")
        assert readme.render_readme(text, ROOT / "results") == text, (
            f"{doc}: tables differ from results/: run `python -m app.experiments.readme`"
        )


def test_every_results_file_says_how_it_was_made():
    files = sorted((ROOT / "results").glob("*.json"))
    assert files
    for f in files:
        p = json.loads(f.read_text(encoding="utf-8")).get("provenance")
        assert p, f"{f.name}: no provenance block"
        assert p["command"].startswith("eigenservo "), f.name
        for key in ("date_utc", "loadavg_1min_mean", "cpus"):
            assert p.get(key) is not None, f"{f.name}: provenance lacks {key}"


def _row(name: str, single_mm: float, closed_mm: float) -> dict:
    def mode(mean: float) -> dict:
        s = {"mean": mean, "std": 0.01, "median": mean, "p95": mean, "max": mean}
        return {"translation_error_mm": s}

    return {"name": name, "single_shot": mode(single_mm), "closed_loop": mode(closed_mm)}


def test_targets_are_computed_from_the_declarations():
    checks = check_targets(_row("pcb-16", 0.049, 0.109))
    assert [(c.target.mode, c.met) for c in checks] == [
        ("single_shot", True),
        ("closed_loop", False),
    ]
    bounds = {e.name: {t.at_most for t in e.targets} for e in PAPER_EXPERIMENTS}
    assert bounds["pcb-21"] == {0.03, 0.01}
    # a figure the run did not measure is neither met nor missed
    hs = check_targets(_row("hole-slot-10d", 0.05, 0.01))
    assert [c.met for c in hs if c.target.figure == "mean_deg"] == [None, None]


def test_a_missed_target_renders_as_missed(tmp_path):
    row = _row("pcb-16", 0.049, 0.109)
    row.update({"grid": [16, 16], "dims": 15, "locate_ms": 0.5,
                "paper": {"mean_mm": 0.676, "std_mm": 0.693}})  # fmt: skip
    data = {"trials": 1000, "quick": False, "experiments": [row]}
    (tmp_path / "paper.json").write_text(json.dumps(data))
    table = readme.render_table("paper", tmp_path)
    line = next(ln for ln in table.splitlines() if ln.startswith("| pcb-16"))
    assert (
        "**missed**: closed 0.109 > 0.100 mm" in line or "**missed**: closed 0.109 > 0.1 mm" in line
    )
    data["trials"] = 30
    (tmp_path / "paper.json").write_text(json.dumps(data))
    assert "reduced run: 30 trials" in readme.render_table("paper", tmp_path)


def test_check_fails_on_a_hand_edited_figure(tmp_path):
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index("<!-- table:rig -->")
    end = text.index("<!-- /table -->", start)
    block = text[start:end]
    edited = text[:start] + block.replace("|", "| 9.99", 1) + text[end:]
    (tmp_path / "README.md").write_text(edited)
    cmd = [sys.executable, "-m", "app.experiments.readme", "--check",
           str(tmp_path / "README.md"), "--results", str(ROOT / "results")]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    assert out.returncode == 1, out.stderr
    assert "9.99" in out.stdout


def test_a_missing_results_file_names_its_command(tmp_path):
    with pytest.raises(readme.ResultsMissing, match="eigenservo bench peers"):
        readme.render_table("peers", tmp_path)


def test_timing_is_judged_on_the_load_other_jobs_add():
    def data(mean: float) -> dict:
        return {"provenance": {"loadavg_1min_mean": mean, "cpus": 2}}

    # a single-threaded bench: judged up to a mean load of the core count
    assert readme._timing_verdict(True, data(2.0)) == "met"
    assert readme._timing_verdict(False, data(2.0)) == "**missed**"
    assert readme._timing_verdict(True, data(2.1)).startswith("not judged")
    # a bench that keeps two workers busy adds its own load of two
    assert readme._timing_verdict(True, data(2.9), own=2) == "met"
    assert readme._timing_verdict(True, data(3.1), own=2).startswith("not judged")


def test_the_cluster_table_says_why_the_full_size_has_no_local_fit(tmp_path):
    data = json.loads((ROOT / "results" / "cluster.json").read_text(encoding="utf-8"))
    data["local_fit_full"] = {"images": 20000, "bytes_needed": 26e9, "machine_bytes": 24e9}
    (tmp_path / "cluster.json").write_text(json.dumps(data))
    table = readme.render_table("cluster", tmp_path)
    assert "not run: its in-memory fit needs 26 GB, the machine has 24 GB" in table
    data["local_fit_full"]["machine_bytes"] = 64e9
    (tmp_path / "cluster.json").write_text(json.dumps(data))
    assert "not run" not in readme.render_table("cluster", tmp_path)
