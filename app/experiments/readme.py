"""Render the README's benchmark tables from the committed results files.

Every measured figure in the README lives in a JSON file under ``results/``
that a benchmark command wrote (``eigenservo bench ... --json results/X.json``;
the command, date, trial count and load average are in the file's
``provenance`` block).  The README marks each table with a pair of comments::

    <!-- table:paper -->
    ...rendered, do not edit by hand...
    <!-- /table -->

and this module replaces what lies between them with the table rendered
from the file.  Target columns and "met" / "missed" are computed from the
targets declared in code (``app.experiments.bench.PAPER_EXPERIMENTS``,
``app.peers.bench.targets``, ``eigenspace.bench.TARGETS``), never typed.

``python -m app.experiments.readme`` rewrites the README (and
``docs/robustness.md``) in place; ``--check`` exits 1 and prints a diff when
a file differs from what the results give (``tests/test_readme.py`` runs the
same check).
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["RENDERERS", "ResultsMissing", "render_readme", "render_table"]

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
RESULTS = ROOT / "results"

_BLOCK = re.compile(r"(<!-- table:([a-z0-9-]+) -->\n)(.*?)(<!-- /table -->)", re.S)


class ResultsMissing(ValueError):
    """A table's results file is absent (the message names the command that writes it)."""


# ------------------------------------------------------------------ formatting
def _num(v: float | None, nd: int = 3) -> str:
    """``nd`` significant digits, never scientific notation; None -> an em dash."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    v = float(v)
    if v == 0:
        return "0"
    digits = max(0, nd - 1 - math.floor(math.log10(abs(v))))
    return f"{v:.{digits}f}"


def _pct(v: float | None, nd: int = 1) -> str:
    return "—" if v is None else f"{100.0 * v:.{nd}f}%"


def _load(path: Path, command_hint: str) -> dict[str, Any]:
    if not path.is_file():
        raise ResultsMissing(f"{path.name} is missing: regenerate it with `{command_hint}`")
    with path.open(encoding="utf-8") as fh:
        data: dict[str, Any] = json.load(fh)
    return data


def _caption(data: dict[str, Any], *, what: str = "") -> str:
    """One line: the command, date, trial count and load the figures were measured at."""
    p = data.get("provenance")
    if not p:
        return f"*{what} (no provenance recorded in the file).*"
    bits = [f"`{p['command']}`", str(p.get("date_utc", "?"))[:10]]
    if what:
        bits.append(what)
    mean, peak, cpus = p.get("loadavg_1min_mean"), p.get("loadavg_1min_max"), p.get("cpus")
    if mean is not None:
        bits.append(f"load average {mean:.1f} mean, {peak:.1f} max on {cpus} cores")
    if p.get("elapsed_s") is not None:
        bits.append(f"{p['elapsed_s'] / 60:.0f} min")
    return "*" + "; ".join(bits) + ".*"


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("met" if ok else "**missed**")


def _timing_verdict(ok: bool | None, data: dict[str, Any], own: int = 1) -> str:
    """:func:`_verdict` for a wall-clock target; not judged on an overloaded machine.

    ``own`` is how many processes the measurement itself keeps busy (1 for a
    single-threaded bench, N for one that runs N workers). The load other jobs
    add, the mean 1-minute load average less ``own``, may be at most one core
    short of the machine (cores - 1); past it wall-clock times, and ratios of
    times taken at different moments, say more about the other jobs than about
    the code. For a single-threaded bench this is a mean load of at most the
    core count.
    """
    p = data.get("provenance") or {}
    mean, cpus = p.get("loadavg_1min_mean"), p.get("cpus")
    if mean is not None and cpus is not None and mean - own > cpus - 1:
        return f"not judged (measured at load {mean:.0f} on {cpus} cores)"
    return _verdict(ok)


# ------------------------------------------------------------------ paper
def _paper_rows(data: dict[str, Any]) -> list[list[str]]:
    from .bench import PAPER_EXPERIMENTS, check_targets

    declared = {e.name: e for e in PAPER_EXPERIMENTS}
    rows = []
    for r in data.get("experiments", []):
        exp = declared.get(r["name"])
        window = f", {exp.learn.window_px} px" if exp else ""
        grid = "x".join(str(g) for g in r["grid"])
        p = r["paper"]
        paper = f"{_num(p['mean_mm'])} / {_num(p['std_mm'])} mm"
        if p.get("mean_deg") is not None:
            paper += f", {_num(p['mean_deg'])} / {_num(p['std_deg'])} deg"
        cells = []
        for mode in ("single_shot", "closed_loop"):
            m = r[mode]
            t = m["translation_error_mm"]
            c = f"{_num(t['mean'])} / {_num(t['std'])} mm (median {_num(t['median'])})"
            rot = m.get("rotation_error_deg")
            if rot:
                c += f", {_num(rot['mean'])} / {_num(rot['std'])} deg"
            cells.append(c)
        checks = check_targets(r)
        short = {"single_shot": "single", "closed_loop": "closed"}
        target = ", ".join(
            f"{short[c.target.mode]} <= {c.target.at_most:g} {c.target.unit}" for c in checks
        )
        if not checks:
            verdict = ""
        elif all(c.met for c in checks):
            verdict = "met"
        else:
            missed = [
                f"{short[c.target.mode]} {_num(c.value)} > {c.target.at_most:g} {c.target.unit}"
                for c in checks
                if not c.met
            ]
            verdict = "**missed**: " + ", ".join(missed)
        rows.append(
            [
                f"{r['name']} ({grid}, {r['dims']}-D{window})",
                paper,
                cells[0],
                cells[1],
                _num(r.get("locate_ms"), 2),
                target or "—",
                verdict,
            ]
        )
    return rows


def _trials_note(data: dict[str, Any]) -> str:
    from .bench import BenchOptions

    full = BenchOptions().trials
    n = data.get("trials")
    if data.get("quick") or n != full:
        return f"**reduced run: {n} trials per mode, not the full {full}-trial protocol**"
    return f"{n} trials per mode"


def render_paper(results: Path) -> str:
    """The paper table: ``results/paper.json`` (and ``paper-w128.json`` when present)."""
    data = _load(results / "paper.json", "eigenservo bench paper --json results/paper.json")
    head = [
        "experiment", "paper mean / std", "ours single-shot mean / std", "ours closed-loop mean / std",
        "locate ms (median)", "target", "",
    ]  # fmt: skip
    out = [_caption(data, what=_trials_note(data)), "", _table(head, _paper_rows(data))]
    extra = results / "paper-w128.json"
    if extra.is_file():
        w = _load(extra, "")
        out += ["", _caption(w, what=_trials_note(w)), "", _table(head, _paper_rows(w))]
    return "\n".join(out)


def render_tracking(results: Path) -> str:
    """The tracking row of the paper bench: ``results/tracking.json``."""
    data = _load(
        results / "tracking.json",
        "eigenservo bench paper --only tracking --json results/tracking.json",
    )
    t = data["tracking"]
    head = [
        "model", "speed", "camera", "RMS / max distance error", "angle RMS error", "lost frames",
        "cycle median (p95)", "render / locate median", "stop",
    ]  # fmt: skip
    paper = t.get("paper", {})
    row = [
        f"{t['name']} ({'x'.join(str(g) for g in t['grid'])}, {t['dims']}-D)",
        f"{_num(t['speed_mm_s'])} mm/s ({_num(t['speed_deg_s'])} deg/s)",
        f"{_num(t['frame_rate_hz'])} Hz, {t['delay_frames']} frame delay, {t['controller']}",
        f"{_num(t['rms_distance_error_mm'])} / {_num(t['max_distance_error_mm'])} mm",
        f"{_num(t['rms_theta_error_deg'])} deg",
        str(t["lost_frames"]),
        f"{_num(t['cycle_ms']['median'])} ms = {_num(t['cycle_hz'])} Hz "
        f"({_num(t['cycle_ms']['p95'])} ms)",
        f"{_num(t['render_ms']['median'])} / {_num(t['locate_ms']['median'])} ms",
        str(t.get("stop_reason") or "duration"),
    ]
    note = (
        f"The paper: {_num(paper.get('speed_mm_s'))} mm/s at {_num(paper.get('cycle_hz'))} Hz."
        if paper
        else ""
    )
    return "\n".join([_caption(data), "", _table(head, [row]), "", note]).rstrip()


# ------------------------------------------------------------------ eigenspace
def render_eigenspace(results: Path) -> str:
    """The eigenspace core: ``results/eigenspace.json`` (``eigenservo bench eigenspace``)."""
    from eigenspace.bench import TARGETS

    data = _load(
        results / "eigenspace.json", "eigenservo bench eigenspace --json results/eigenspace.json"
    )
    target = {(c, k): (op, v, u) for c, k, op, v, u in TARGETS}

    def cell(case: str, key: str, unit: str, nd: int = 2) -> tuple[str, str]:
        v = data.get(case, {}).get(key)
        if (case, key) not in target:
            return f"{_num(v, nd)} {unit}", ""
        op, bound, u = target[(case, key)]
        ok = None if v is None else v <= bound
        verdict = _timing_verdict(ok, data) if u == "ms" else _verdict(ok)
        return f"{_num(v, nd)} {unit}", f"{op} {bound:g} {u}: {verdict}"

    rows = []
    d2, d3 = data.get("2dof"), data.get("3dof")
    if d2:
        label = (
            f"2 DOF, {d2['window_px']}^2, {'x'.join(map(str, d2['grid']))} grid, "
            f"K = {d2['dims']}, {d2['manifold_points']} manifold points"
        )
        for key, what in (("mean_err_px", "mean error"), ("max_err_px", "max error")):
            rows.append([label, what, *cell("2dof", key, "px")])
            label = ""
        rows.append(
            ["", "dense lookup alone, mean error", *cell("2dof", "dense_mean_err_px", "px")]
        )
        rows.append(["", "locate median (refinement included)", *cell("2dof", "locate_ms", "ms")])
        rows.append(["", "exhaustive search median", *cell("2dof", "locate_exhaustive_ms", "ms")])
    if d3:
        label = (
            f"3 DOF, {d3['window_px']}^2, {'x'.join(map(str, d3['grid']))} grid, "
            f"K = {d3['dims']}, {d3['manifold_points']} manifold points"
        )
        rows.append([label, "mean error", *cell("3dof", "mean_err_px", "px")])
        rows.append(["", "mean error", *cell("3dof", "mean_err_deg", "deg")])
        rows.append(["", "locate median", *cell("3dof", "locate_ms", "ms")])
        rows.append(["", "exhaustive search median", *cell("3dof", "locate_exhaustive_ms", "ms")])
    lg = data.get("large")
    if lg:
        rows.append(
            [f"{lg['images']} images ({lg['pca']} PCA)", "fit", f"{_num(lg['fit_s'])} s", ""]
        )
        mem = lg.get("peak_rss_mb")
        if mem is None:
            mem = (data.get("provenance") or {}).get("peak_rss_mb")
            what = "peak resident memory of the whole bench process"
        else:
            base = lg.get("baseline_rss_mb")
            what = "peak resident memory of the case's process" + (
                f" (after the imports: {_num(base)} MB)" if base is not None else ""
            )
        if mem is not None:
            rows.append(["", what, f"{_num(mem)} MB", ""])
    cap = _caption(data, what=f"BLAS threads: {data.get('blas_threads')}")
    return "\n".join([cap, "", _table(["case", "figure", "measured", "target"], rows)])


# ------------------------------------------------------------------ rig
def render_rig(results: Path) -> str:
    """The rig: ``results/rig.json`` (``eigenservo bench rig --json``)."""
    data = _load(results / "rig.json", "eigenservo bench rig --json results/rig.json")
    rows = []
    for f in data.get("frames", []):
        rows.append(
            [
                f"frame (move + render window), {f['window_px']} px ({f['scene']})",
                f"{_num(f['wall_ms'])} ms wall, {_num(f['cpu_ms'])} ms CPU",
                "",
            ]
        )
    for a in data.get("acquire", []):
        t = a.get("target_s")
        ok = None if t is None else a["wall_s"] <= t
        rows.append(
            [
                f"acquire {a['images']} x {a['window_px']}^2 ({a['scene']}), {data['workers']} workers",
                f"{_num(a['wall_s'])} s wall, {_num(a['cpu_s'])} s CPU (all processes)",
                "" if t is None else f"<= {t:g} s: {_timing_verdict(ok, data)}",
            ]
        )
    for j in data.get("jitter", []):
        rows.append(
            [
                f"render jitter at {j['supersample']}x supersampling ({j['scene']})",
                f"{_num(j['jitter_um'])} um (frame {_num(j['frame_ms'])} ms wall, "
                f"{_num(j['cpu_ms'])} ms CPU)",
                "",
            ]
        )
    return "\n".join([_caption(data), "", _table(["measurement", "measured", "target"], rows)])


# ------------------------------------------------------------------ cluster
def render_cluster(results: Path) -> str:
    """Learning on a local Dask cluster: ``results/cluster.json`` (``eigenservo bench cluster``)."""
    from app.cluster.bench import TARGETS, format_scaling

    data = _load(
        results / "cluster.json",
        "eigenservo bench cluster --supersample 1 --ratio-images 2000 --equality-grid 40",
    )
    cfg, full, eq = data["config"], data.get("cluster"), data.get("equality")
    st, pair, pair_local = data["start"], data.get("ratio_cluster"), data.get("ratio_local")
    timing = {"wall_ratio_vs_local_pool", "full_acquire_ratio_vs_local_pool", "start_overhead_s"}

    def verdict(key: str, value: float | None) -> str:
        ok = None if value is None else value <= TARGETS[key]
        # both sides of each pair keep cfg["workers"] processes busy
        own = int(cfg.get("workers", 1))
        return _timing_verdict(ok, data, own) if key in timing else _verdict(ok)

    rows = []
    if full is not None:
        v = full["driver_peak_rss_gb"]
        workers = ", ".join(_num(w) for w in full.get("worker_peak_rss_gb") or []) or "—"
        rows.append([
            f"driver peak RSS, {full['images']:,} images of {cfg['window_px']} px on "
            f"local:{cfg['workers']} (workers' peak RSS: {workers} GB)",
            f"{_num(v)} GB", f"<= {TARGETS['driver_peak_rss_gb']:g} GB",
            verdict("driver_peak_rss_gb", v),
        ])  # fmt: skip
        rows.append([
            f"learning stage on local:{cfg['workers']}, {full['images']:,} images",
            f"{_num(full['wall_s'])} s (render {_num(full['acquire_s'])} s, PCA "
            f"{_num(full['fit_s'])} s)", "", "",
        ])  # fmt: skip
    acq = data.get("acquire_ratio_vs_local_pool")
    if acq is not None and full is not None:
        pool = data["local_pool"]
        loads = ""
        if "load_average_mean" in pool and "load_average_mean" in full:
            loads = (f", load average {full['load_average_mean']:.0f} / "
                     f"{pool['load_average_mean']:.0f}")  # fmt: skip
        key = "full_acquire_ratio_vs_local_pool"
        rows.append([
            f"acquisition, cluster / local pool ({pool['images']:,} images: "
            f"{_num(full['acquire_s'])} s / {_num(pool['acquire_s'])} s{loads})",
            _num(acq), f"<= {TARGETS.get(key, 1.15):g}", verdict(key, acq),
        ])  # fmt: skip
    if pair is not None and pair_local is not None:
        ratio = pair["wall_s"] / pair_local["wall_s"]
        rows.append([
            f"whole learning stage, cluster / local path ({pair['images']:,} images of "
            f"{cfg['window_px']} px: {_num(pair['wall_s'])} s / {_num(pair_local['wall_s'])} s)",
            _num(ratio), f"<= {TARGETS['wall_ratio_vs_local_pool']:g}",
            verdict("wall_ratio_vs_local_pool", ratio),
        ])  # fmt: skip
    lf = data.get("local_fit_full")
    if lf is not None and lf["bytes_needed"] > lf["machine_bytes"]:
        rows.append([
            f"whole learning stage, local path, {lf['images']:,} images",
            f"not run: its in-memory fit needs {lf['bytes_needed'] / 1e9:.0f} GB, the "
            f"machine has {lf['machine_bytes'] / 1e9:.0f} GB", "", "",
        ])  # fmt: skip
    for key, what in (("eigenvalues_rel", "eigenvalues, relative"),
                      ("eigenvectors_abs", "eigenvectors, up to sign"),
                      ("positioning_mm", "positioning [mm]")):  # fmt: skip
        if eq is None:
            rows.append([f"cluster model vs local: {what}", "—", f"<= {TARGETS[key]:g}",
                         _verdict(None)])  # fmt: skip
            continue
        rows.append([
            f"cluster model vs local ({eq['images']:,} images of {eq['window_px']} px, "
            f"{eq['solver']} solver, {eq['trials']} trials): {what}",
            f"{eq[key]:.2g}", f"<= {TARGETS[key]:g}", verdict(key, eq[key]),
        ])  # fmt: skip
    rows.append([
        "local-cluster start (first of a process; again), rig worlds, stop",
        f"{_num(st['start_s'])} s; {_num(st.get('warm_start_s'))} s, "
        f"{_num(st['world_setup_s'])} s, {_num(st['stop_s'])} s",
        f"<= {TARGETS['start_overhead_s']:g} s", verdict("start_overhead_s", st["start_s"]),
    ])  # fmt: skip
    co = data["costs"]
    note = (
        f"Scaling model (measured here: render {_num(co['render_cpu_s_per_image'] * 1e3)} ms "
        f"CPU per image; per chunk of {co['chunk_images']} images, normalise "
        f"{_num(co['normalize_cpu_s_per_chunk'])} s and one product "
        f"{_num(co['product_cpu_s_per_chunk'])} s CPU; assumptions in "
        "`app.cluster.bench.scaling_model`):"
    )
    missing = (data.get("provenance") or {}).get("stages_missing")
    caption = _caption(data)
    if missing:
        caption += f" *The run was stopped before its stages {', '.join(missing)}.*"
    resumed = (data.get("provenance") or {}).get("resumed_from")
    if resumed:
        caption += (f" *Resumed run: {', '.join(resumed['stages'])} measured by "
                    f"`{resumed['command']}`, stopped after them.*")  # fmt: skip
    skipped = (data.get("provenance") or {}).get("stages_skipped")
    if skipped:
        caption += f" *Not run (`--skip-pair`): {', '.join(skipped)}.*"
    return "\n".join([
        caption, "", _table(["measurement", "measured", "target", ""], rows), "", note,
        "", format_scaling(data["scaling"]),
    ])  # fmt: skip


# ------------------------------------------------------------------ peers
_PEER_NAMES = {
    "eigenspace": "**eigenspace**",
    "template": "template matching",
    "phase_correlation": "phase correlation",
    "ecc": "ECC",
    "photometric": "photometric servoing",
}


def render_peers(results: Path) -> str:
    """The peers table and its targets: ``results/peers.json`` (``eigenservo bench peers``)."""
    from app.peers.bench import targets

    data = _load(
        results / "peers.json",
        "eigenservo bench peers --prefilter gaussian --json results/peers.json",
    )
    cfg = data.get("config", {})
    head = [
        "scene", "method", "mean mm", "p95 mm", "mean deg", "converged or correctly flagged",
        "median ms",
    ]  # fmt: skip
    rows = []
    for scene, methods in data["scenes"].items():
        for m, s in methods.items():
            ms = _num(s["estimate_ms"]["median"])
            its = (s.get("iterations") or {}).get("median")
            if m == "photometric" and its is not None:
                ms += f" ({_num(its)} moves)"
            rows.append(
                [
                    scene,
                    _PEER_NAMES.get(m, m),
                    _num(s["translation_error_mm"]["mean"]),
                    _num(s["translation_error_mm"]["p95"]),
                    _num(s["rotation_error_deg"]["mean"]),
                    f"{s['converged_fraction']:.2f}",
                    ms,
                ]
            )
            ref = s.get("reference")
            if ref is not None:  # the eigenspace's float64 reference on the same images
                rows.append(
                    [
                        scene,
                        "eigenspace, float64 reference",
                        _num(ref["translation_error_mm"]["mean"]),
                        _num(ref["translation_error_mm"]["p95"]),
                        _num(ref["rotation_error_deg"]["mean"]),
                        f"{ref['converged_fraction']:.2f}",
                        "not timed",
                    ]
                )
    pf = cfg.get("prefilter")
    what = (
        f"{cfg.get('trials')} trials per scene, {_pct(cfg.get('out_of_range_fraction'), 0)} "
        f"outside the learned range; eigenspace prefilter: "
        + (f"{pf} {_num(cfg.get('prefilter_sigma_px'))} px" if pf else "none")
    )
    tg = [
        f"- {desc}: {detail} — "
        + (_timing_verdict(ok, data) if "faster" in desc or "time" in desc else _verdict(ok))
        for desc, ok, detail in targets(data)
    ]
    return "\n".join([_caption(data, what=what), "", _table(head, rows), "", "Targets:", "", *tg])


# ------------------------------------------------------------------ user objects
def render_user(results: Path) -> str:
    """User objects, several windows, calibrated covariance: ``results/user.json``."""
    from .user_bench import CALIBRATION_BAND, DEFAULT_TRIALS, targets

    data = _load(results / "user.json", "eigenservo bench user --json results/user.json")
    captions = []
    # a file merged from several runs (bench user --merge): one caption per run
    for p in [*(data.get("merged_runs") or []), data.get("provenance")]:
        trials = (p or {}).get("trials") or {}
        reduced = {c: n for c, n in trials.items() if n < DEFAULT_TRIALS.get(c, 0)}
        what = "trials " + ", ".join(f"{c} {n}" for c, n in trials.items()) if trials else ""
        if reduced:
            what = f"**reduced run**: {what} (full: " + ", ".join(
                f"{c} {DEFAULT_TRIALS[c]}" for c in reduced) + ")"  # fmt: skip
        captions.append(_caption({"provenance": p}, what=what))
    rows = [[desc, detail, _verdict(ok)] for desc, ok, detail in targets(data)]
    out = ["\n\n".join(captions), "", _table(["target", "measured", ""], rows)]
    cov = data.get("covariance")
    if cov:
        lo, hi = CALIBRATION_BAND
        crow = []
        for scene, block in cov.items():
            for d, r in block["dofs"].items():
                unit = "deg" if d in ("theta", "rx", "ry", "rz") else "mm"
                ratio = r.get("ratio")
                ok = None if ratio is None else lo <= ratio <= hi
                crow.append([scene, d, f"{_num(r['measured_std'])} {unit}",
                             f"{_num(r['predicted_std'])} {unit}",
                             "—" if ratio is None else f"{ratio:.2f}", _verdict(ok)])  # fmt: skip
        out += ["", _table(["scene", "DOF", "measured std", "mean predicted std",
                            "measured / predicted", f"in {lo}-{hi}x"], crow)]  # fmt: skip
    return "\n".join(out)


# ------------------------------------------------------------------ basin
def render_basin(results: Path) -> str:
    """The convergence basins: every ``results/basin-*.json`` (``eigenservo bench basin``)."""
    from .basin import REACH_LEVEL, REACH_RATIO_TARGET, reach, reach_ratio

    files = sorted(results.glob("basin-*.json"))
    if not files:
        raise ResultsMissing(
            "no results/basin-*.json: write one with "
            "`eigenservo bench basin --model M.npz --json results/basin-NAME.json`"
        )
    out: list[str] = []
    for f in files:
        data = _load(f, "eigenservo bench basin")
        c = data["config"]
        box = ", ".join(
            f"{d} ±{_num(h)} {u}"
            for d, h, u in zip(c["dofs"], c["half_range"], c["half_range_units"], strict=True)
        )
        offs = data["offsets"]
        head = ["method", *[f"{s:g}x" for s in offs], f"reach at {REACH_LEVEL:.0%}",
                f"median moves at {offs[0]:g}x", "ms per move"]  # fmt: skip
        rows = []
        for name, r in data["methods"].items():
            rch = reach(offs, r["success"])
            rows.append([name, *[_pct(v, 0) for v in r["success"]],
                         f"< {min(offs):g}x" if rch is None else f"{rch:g}x",
                         _num(r["moves"][0], 2), _num(r["ms_per_move"])])  # fmt: skip
        what = (f"`{f.name}`: {c['scene']} on the {c['robot']}, box {box}, {c['window_px']} px window, "
                f"{c['trials']} starts per offset, success = error < {c['tolerance_mm']:g} mm and "
                f"{c['tolerance_deg']:g} deg within {c['max_moves']} moves")  # fmt: skip
        model = f"Model: {c['learned']}" if c.get("learned") else ""
        if c.get("fine_learned"):
            model += f"; after the first move the fine model: {c['fine_learned']}"
        out += [
            _caption(data, what=what),
            "",
            *([model + ".", ""] if model else []),
            _table(head, rows),
            "",
        ]
        verdicts = []
        for peer in data["methods"]:
            if peer == "eigenspace" or "eigenspace" not in data["methods"]:
                continue
            ratio, bound = reach_ratio(data, peer)
            if ratio is None:  # measured: the eigenspace falls short at every offset
                cell, ok = f"eigenspace below {REACH_LEVEL:.0%} already at {min(offs):g}x", False
            else:
                cell = f"{'> ' if bound else ''}{ratio:.1f}x"
                ok = ratio >= REACH_RATIO_TARGET
            verdicts.append(
                f"eigenspace reach / {peer} reach: {cell} (target >= {REACH_RATIO_TARGET:g}x: {_verdict(ok)})"
            )
        for peer, why in data.get("skipped", {}).items():
            verdicts.append(f"{peer}: not run ({why})")
        out += ["; ".join(verdicts), ""]
    return "\n".join(out).rstrip()


# ------------------------------------------------------------------ robustness
#: Rows of the robustness summary: (label, appearance conditions, projection).
#: Each cell lists the conditions' error ratios to their reference row.
_APPEARANCE_ROWS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("gain x0.25 / x0.5, fixed exposure",
     ("gain x0.25, fixed exposure", "gain x0.5, fixed exposure"), "plain"),
    ("gain x2 / x4, fixed exposure (8-bit sensor clips)",
     ("gain x2, fixed exposure", "gain x4, fixed exposure"), "plain"),
    ("gain x0.25 / x4, auto-exposure",
     ("gain x0.25, auto exposure", "gain x4, auto exposure"), "plain"),
    ("gain x0.25 / x4, auto-exposure, robust projection",
     ("gain x0.25, auto exposure", "gain x4, auto exposure"), "robust"),
    ("exposure x0.5 / x2, auto off",
     ("exposure x0.5 (auto off)", "exposure x2 (auto off)"), "plain"),
    ("sensor noise +1 / +8 grey levels", ("noise +1 grey", "noise +8 grey"), "plain"),
    ("ambient 0.3 / 0.5 (fixed exposure)", ("ambient 0.3", "ambient 0.5"), "plain"),
    ("ambient 0.3 / 0.5, auto-exposure, robust projection",
     ("ambient 0.3, auto exposure", "ambient 0.5, auto exposure"), "robust"),
    ("light direction tilted 10 deg", ("light tilted 10 deg",), "plain"),
    ("10% occlusion, plain / robust", ("occlusion 10%", "occlusion 10%"), "plain+robust"),
    ("20% occlusion, robust", ("occlusion 20%",), "robust"),
)  # fmt: skip


def _condition(rows: dict[str, Any], name: str) -> dict[str, Any] | None:
    """The appearance row called ``name``, ignoring the "(default ...)" note of ambient rows."""
    for key, r in rows.items():
        if re.sub(r" \(default [^)]*\)", "", key) == name:
            out: dict[str, Any] = r
            return out
    return None


def _ratio_cell(rows: dict[str, Any], names: tuple[str, ...], kind: str) -> str:
    kinds = ["plain", "robust"] if kind == "plain+robust" else [kind] * len(names)
    parts = []
    for name, k in zip(names, kinds, strict=True):
        r = _condition(rows, name)
        v = None if r is None else r.get(k)
        if v is None:
            return ""
        ratio = v.get("ratio_to_nominal")
        text = "—" if ratio is None else (f"{ratio:.2f}x" if ratio < 10 else f"{_num(ratio)}x")
        if v["flagged"]:
            text += f" ({v['flagged']}/{v['n']} flagged)"
        parts.append(text)
    return " / ".join(parts)


def render_robustness(results: Path) -> str:
    """The robustness summary: ``results/robustness.json`` and ``results/soak.json``."""
    data = _load(
        results / "robustness.json",
        "eigenservo bench robustness --json results/robustness.json",
    )
    scenes = list(data["scenes"])
    head = ["", *scenes]
    rows: list[list[str]] = []
    for label, key in (
        ("ordinary locate, the model's own threshold", "model"),
        ("ordinary locate, threshold calibrated on held-out renders", "calibrated"),
        ("robust projection, calibrated", "calibrated_robust"),
    ):
        cells = []
        for s in scenes:
            d = data["scenes"][s].get("detection", {}).get(key)
            cells.append(
                ""
                if d is None
                else f"{_pct(d['detection_rate'])} / {_pct(d['false_alarm_rate'])} "
                f"({'met' if d['target_met'] else '**missed**'})"
            )
        rows.append([f"detected / false alarms: {label}", *cells])
    for label, names, kind in _APPEARANCE_ROWS:
        cells = [_ratio_cell(data["scenes"][s].get("appearance", {}), names, kind) for s in scenes]
        if any(cells):
            rows.append([label, *cells])
    cells = []
    for s in scenes:
        lt = data["scenes"][s].get("locate_ms")
        cells.append("" if not lt else f"{_num(lt['robust'])} ms (plain {_num(lt['plain'])} ms)")
    if any(cells):
        rows.append(["robust locate time per window (wall-clock, at the caption's load)", *cells])
    cfg = data.get("config", {})
    what = (
        f"detection on {cfg.get('n_in')} in-range, {cfg.get('n_out')} out-of-range (1.2-3x), "
        f"{cfg.get('n_other')} per other object and {cfg.get('n_empty')} empty-table renders "
        f"per scene; appearance on {cfg.get('n_appearance')} renders per condition; "
        f"target >= 99% detected at <= 1% false alarms"
    )
    out = [_caption(data, what=what), "", _table(head, rows)]
    soak = results / "soak.json"
    if soak.is_file():
        k = _load(soak, "")
        out += [
            "",
            _caption(k),
            "",
            _table(
                ["soak", "simulated", "frames", "memory after warm-up -> end", "lost frames"],
                [
                    [
                        f"tracking the socket, one world, runs of {_num(k['segment_s'])} s",
                        f"{_num(k['duration_s'] / 60)} min",
                        str(k["frames"]),
                        f"{k['rss_mb_after_warmup']:.1f} -> {k['rss_mb_end']:.1f} MB",
                        str(k["lost_frames"]),
                    ]
                ],
            ),
        ]
    return "\n".join(out)


def render_robustness_full(results: Path) -> str:
    """Every table of ``results/robustness.json`` (``docs/robustness.md``)."""
    from app.robustness.bench import format_tables

    data = _load(
        results / "robustness.json",
        "eigenservo bench robustness --json results/robustness.json",
    )
    tables = format_tables(data).replace("\n### ", "\n#### ").strip("\n")
    return "\n".join([_caption(data), "", tables])


# ------------------------------------------------------------------ insertion
def render_insertion(results: Path) -> str:
    """Insertion success against clearance: ``results/insertion.json`` (``bench insertion``)."""
    from .insertion_bench import check_targets

    data = _load(
        results / "insertion.json",
        "eigenservo bench insertion --json results/insertion.json",
    )
    cl = data["clearances_mm"]
    head = ["scene (part)", "method", *[f"{c:g} mm" for c in cl], "positioning error mean / max",
            "refused (not inserted)"]  # fmt: skip
    rows = []
    for scene, s in data["scenes"].items():
        for m, r in s["methods"].items():
            cells = [
                f"{_pct(v)} ({_pct(ci[0], 0)}-{_pct(ci[1], 0)})"
                for v, ci in zip(r["success_rate"], r["success_ci95"], strict=True)
            ]
            pe = r["positioning_error_mm"]
            rows.append([f"{scene} ({s['part']})", m.replace("_", "-"), *cells,
                         f"{_num(pe['mean'])} / {_num(pe['max'])} mm", str(r["refused"])])  # fmt: skip
        rows.append([f"{scene} ({s['part']})", "effective clearance (bisection, min)",
                     *[f"{_num(min(e))} mm" for e in s["effective_clearance_mm"]], "", ""])  # fmt: skip
    w = data.get("insert_wall_s") or {}
    what = f"{data['trials']} trials per method, the same starts for every method"
    tg = [f"- {t.text}: {_pct(v)} — {_verdict(ok)}" for t, v, ok in check_targets(data)]
    from .insertion_bench import INSERT_WALL_TARGET_S

    med = w.get("median")
    ok = None if med is None else med <= INSERT_WALL_TARGET_S
    tg.append(
        f"- one insertion (positioning excluded) <= {INSERT_WALL_TARGET_S:g} s: median "
        f"{_num(med)} s, max {_num(w.get('max'))} s over {w.get('insertions')} insertions — "
        + _timing_verdict(ok, data)
    )
    return "\n".join([_caption(data, what=what), "", _table(head, rows), "", "Targets:", "", *tg])


# ------------------------------------------------------------------ scattered (6 DOF)
def render_scattered(results: Path) -> str:
    """Scattered 6-DOF learning: ``results/scattered.json`` (``bench eigenspace --case scattered``)."""
    from eigenspace.bench_6dof import SCATTERED_TARGETS

    cmd = (
        "python -m app.experiments.provenance --json results/scattered.json -- eigenservo bench "
        "eigenspace --case scattered --samples 8192 --window 256 --json results/scattered.json"
    )
    data = _load(results / "scattered.json", cmd)
    c = data["scattered"]
    target = dict((k, v) for k, v, _ in SCATTERED_TARGETS)
    rows = [
        [f"render {c['samples']} windows of {c['window_px']} px (synthetic plane)",
         f"{_num(c['render_s'])} s wall", ""],
        [f"fit: PCA (K = {c['dims']}) + forward and inverse networks",
         f"{_num(c['fit_s'])} s wall, {_num(c['fit_cpu_s'])} s CPU",
         f"<= {target['fit_s']:g} s: {_timing_verdict(c['fit_s'] <= target['fit_s'], data)}"],
    ]  # fmt: skip
    for search in ("index", "inverse"):
        r = c[search]
        err = ", ".join(
            f"{d} {_num(e)} {u}"
            for d, e, u in zip(c["dofs"], r["mean_abs_error"], c["units"], strict=True)
        )
        for prec, key in (("float32", "locate_float32"), ("float64", "locate")):
            if f"{key}_ms" not in r:
                continue
            ok = r[f"{key}_ms"] <= target["locate_ms"]
            rows.append(
                [f"locate, {search} start, {prec}", f"{_num(r[f'{key}_ms'])} ms wall, "
                 f"{_num(r[f'{key}_cpu_ms'])} ms CPU",
                 f"<= {target['locate_ms']:g} ms: {_timing_verdict(ok, data)}"]
            )  # fmt: skip
        if "float32_max_q_difference" in r:
            diff = ", ".join(f"{d} {_num(e)} {u}" for d, e, u in
                             zip(c["dofs"], r["float32_max_q_difference"], c["units"], strict=True))  # fmt: skip
            rows.append([f"largest float32 - float64 difference in q, {search} start", diff, ""])
        rows.append([f"single-shot mean abs error, {search} start", err, ""])
    box = ", ".join(
        f"{d} +-{b:g} {u}" for d, b, u in zip(c["dofs"], c["box"], c["units"], strict=True)
    )
    what = f"{c['trials']} test images inside 80% of the box {box}"
    return "\n".join(
        [_caption(data, what=what), "", _table(["measurement", "measured", "target"], rows)]
    )


# ------------------------------------------------------------------ recorded
def render_recorded(results: Path) -> str:
    """Sets from other software, locate's start-up, a 30 fps video: ``results/recorded.json``."""
    from .recorded_bench import targets

    data = _load(results / "recorded.json",
                 "eigenservo bench recorded --json results/recorded.json")  # fmt: skip
    rows = [[desc, measured, _timing_verdict(ok, data) if timing else _verdict(ok)]
            for desc, ok, measured, timing in targets(data)]  # fmt: skip
    out = [_caption(data), "", _table(["target", "measured", ""], rows)]
    acc = data.get("accuracy")
    if acc:
        g = "x".join(str(n) for n in acc["grid"])
        out += ["", _table(
            ["learned from", "mean error", "p95", "max"],
            [[name, f"{_num(acc[key]['error_mm']['mean'])} mm",
              f"{_num(acc[key]['error_mm']['p95'])} mm", f"{_num(acc[key]['error_mm']['max'])} mm"]
             for key, name in (("simulator", "the simulator (`learn`)"),
                               ("record", "`record`'s folder (`learn --images`)"),
                               ("foreign", "a folder written by other code"))],
        ), "", f"*pcb, x, y over +-{acc['half_range_mm'][0]:g} mm, {g} grid, "
            f"{acc['window_px']} px window, 15-D; {acc['trials']} noisy test windows at random "
            "displacements in 90% of the box.*"]  # fmt: skip
    st = data.get("startup")
    if st:
        imports = ", ".join(f"{k} {v:.0f}" for k, v in st["imports_ms"].items())
        out += ["", f"*Start-up of `{st['command']}` (python -X importtime, ms, each package "
                f"where first imported, cumulative): {imports}.*"]  # fmt: skip
    return "\n".join(out)


# ------------------------------------------------------------------ dof (4 and 6 DOF)
def _box(frac: float | list[float]) -> str:
    """A stage's box as a fraction of the case's: one for all DOFs or one per DOF."""
    if isinstance(frac, list):
        return "(" + ", ".join(_num(f) for f in frac) + ")x"
    return f"{_num(frac)}x"


#: ``bench dof`` runs of a case at other seeds of the starts, beside ``results/dof.json``
#: (the same models, ``--reuse``): a closed-loop share near its target is decided by the
#: draw of the starts as much as by the loop, so the README pools it over them.
DOF_REPEATS = "dof-seed*.json"


def _start_seed(case: dict[str, Any]) -> int:
    """The seed of a case's starts: recorded, or read from the command that ran it."""
    from .dof_bench import DEFAULT_SEED

    if "seed" in case:
        return int(case["seed"])
    found = re.search(r"--seed[= ](\d+)", case.get("provenance", {}).get("command", ""))
    return int(found.group(1)) if found else DEFAULT_SEED


def _models_of(case: dict[str, Any]) -> list[Any]:
    """What identifies a bench dof case's models: the coarse config and each stage's
    learning set, its box (a shaped one is measured, so it differs between cascades)
    and its assist's move gain."""
    return [case.get("learn")] + [
        [st.get("box_fraction"), st.get("samples"), st.get("grid"), st.get("dims"),
         st.get("prefilter_sigma_px"), st.get("estimate"), st.get("box_axes"),
         (st.get("assist") or {}).get("move_gain")]
        for st in case["stages"]
    ]  # fmt: skip


def _dof_repeats(results: Path, data: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Captions and target lines of the repeated runs (:data:`DOF_REPEATS`) of data's cases.

    Raises
    ------
    ValueError
        A repeat was measured on other models than ``results/dof.json``'s case.
    """
    captions: list[str] = []
    lines: list[str] = []
    runs: dict[str, list[tuple[int, dict[str, Any], str]]] = {}
    for path in sorted(results.glob(DOF_REPEATS)):
        for name, c in json.loads(path.read_text(encoding="utf-8"))["cases"].items():
            if name in data["cases"]:
                if _models_of(c) != _models_of(data["cases"][name]):
                    raise ValueError(
                        f"results/{path.name}: {name} was measured on other models than in "
                        "results/dof.json; run it again on those (bench dof --reuse "
                        "--models-dir of that run) or remove it"
                    )
                runs.setdefault(name, []).append((_start_seed(c), c, path.name))
                captions.append(_caption(c, what=f"{name} at seed {_start_seed(c)}, `{path.name}`"))
    for name, repeats in runs.items():
        main = data["cases"][name]
        every = [(_start_seed(main), main, "dof.json"), *repeats]
        for t in main["targets"]:
            if t["unit"] != "of starts":
                continue
            lim = f">= {_pct(t['at_least'])}"
            won = trials = 0
            for seed, c, file in every:
                (rt,) = [r for r in c["targets"] if r["figure"] == t["figure"]]
                n = c["closed_loop"]["trials"]
                won += round(rt["measured"] * n)
                trials += n
                if c is not main:
                    lines.append(
                        f"- {name}, {t['figure']}, the same at seed {seed} ({n} starts, "
                        f"`results/{file}`): {_pct(rt['measured'])} ({lim}) — {_verdict(rt['met'])}"
                    )
            seeds = ", ".join(str(seed) for seed, _, _ in every)
            share = won / trials
            lines.append(
                f"- {name}, {t['figure']}, pooled over seeds {seeds} ({trials} starts): "
                f"{_pct(share)} ({lim}) — {_verdict(share >= t['at_least'])}"
            )
    return captions, lines


def _assist_text(stage: dict[str, Any]) -> str:
    """`` + z, rz from 8192, 40, 8 px blur``: a coarse stage's assist (app.experiments.assist)."""
    a = stage.get("assist")
    if not a:
        return ""
    return (f" + {', '.join(a['dofs'])} from {a['samples']}, {a['dims']}, "
            f"{_num(a['prefilter_sigma_px'])} px blur")  # fmt: skip


def _follow_text(st: dict[str, Any]) -> str:
    """A stage whose window follows the object (``Stage.follow_margin_px``)."""
    if not st.get("follow_margin_px"):
        return ""
    binned = f", binned by {st['subsample']}" if (st.get("subsample") or 1) > 1 else ""
    return f", window following within {st['follow_margin_px']} px{binned}"


#: ``bench dof --single-shot`` runs: the single shot of a case's own single-shot model
#: (``DofCase.single``), which then stands for the case's single-shot targets.
DOF_SINGLE = "dof-single.json"


def _single_row(c: dict[str, Any]) -> list[str]:
    """The table row of a case's single-shot model (``bench dof --single-shot``)."""
    m, f = c["single_model"], c["single_shot"]
    binned = f", binned by {m['subsample']}" if (m.get("subsample") or 1) > 1 else ""
    return [
        "", f"window following the object within {m['follow_margin_px']} px: {m['samples']}, "
        f"{m['dims']}, {_num(m['prefilter_sigma_px'])} px blur{binned}", "single shot",
        f"{_num(f['mean_mm'])} mm, {_num(f['mean_deg'])} deg",
        f"{_num(f['p99_mm'])} mm, {_num(f['p99_deg'])} deg",
        f"{_num(f['moves_mean'])} mean, {f['moves_max']} max", "", "",
    ]  # fmt: skip


def render_dof(results: Path) -> str:
    """Positioning in 4 and 6 DOF: ``results/dof.json`` (``bench dof``), the same
    cases at other seeds (:data:`DOF_REPEATS`) and their own single-shot models
    (:data:`DOF_SINGLE`)."""
    cmd = "eigenservo bench dof --json results/dof.json"
    data = _load(results / "dof.json", cmd)
    singles: dict[str, Any] = {}
    if (results / DOF_SINGLE).is_file():
        singles = _load(results / DOF_SINGLE, "eigenservo bench dof --single-shot")["cases"]
    head = ["case", "stages (box, samples or grid, K; inverse: q from the inverse network)", "mode", "mean", "p99", "moves",
            "within the closed-loop target", "Cramer-Rao std at q = 0"]  # fmt: skip
    rows: list[list[str]] = []
    tg: list[str] = []
    for name, c in data["cases"].items():
        # a stage's learning set: its Sobol sample count, or its tensor grid (21x21x...)
        stages = "; ".join(
            # a shaped stage's box lies along the previous stage's error axes (bench dof)
            f"{'shaped' if st.get('shaped_margin') else _box(st['box_fraction'])}, "
            f"{st['samples'] if st.get('samples') is not None else 'x'.join(map(str, st['grid']))}, "
            f"{st['dims']}{' (inverse)' if st.get('estimate') == 'inverse' else ''}"
            + _follow_text(st) + _assist_text(st)
            for st in c["stages"]
        )
        crb = c["cramer_rao"]
        bound = f"{_num(crb['translation_mm'])} mm, {_num(crb['rotation_deg'])} deg"
        fusion = c.get("closed_loop_fusion") or {}
        fused = [k for k in ("moves", "stages") if fusion.get(k)]
        loop = "closed loop" + (f" ({' and '.join(fused)} fused)" if fused else "")
        if c.get("precision", "float64") != "float64":  # the trials' locate arithmetic
            loop += f", {c['precision']}"
        for mode, label in (("single_shot", "single shot"), ("closed_loop", loop)):
            f = c[mode]
            rows.append([
                f"{name} ({c['robot']}, {','.join(c['dofs'])}, {c['window_px']} px)"
                if mode == "single_shot" else "",
                stages if mode == "closed_loop" else f"{stages.split(';')[0]} (coarse)",
                label, f"{_num(f['mean_mm'])} mm, {_num(f['mean_deg'])} deg",
                f"{_num(f['p99_mm'])} mm, {_num(f['p99_deg'])} deg",
                f"{_num(f['moves_mean'])} mean, {f['moves_max']} max",
                _pct(f.get("success_fraction")), bound if mode == "closed_loop" else "",
            ])  # fmt: skip
            if mode == "single_shot" and name in singles:
                rows.append(_single_row(singles[name]))
        own = singles.get(name)
        for t in [*(own["targets"] if own else []), *c["targets"]]:
            if own and t in c["targets"] and t["figure"].startswith("single-shot"):
                continue  # the case's single-shot model stands for these targets
            lim = f"<= {t['at_most']:g}" if "at_most" in t else f">= {_pct(t['at_least'])}"
            val = _pct(t["measured"]) if t["unit"] == "of starts" else f"{_num(t['measured'])}"
            unit = "" if t["unit"] == "of starts" else f" {t['unit']}"
            tg.append(f"- {name}, {t['figure']}: {val}{unit} ({lim}{unit}) — {_verdict(t['met'])}")
    captions = []
    for name, c in data["cases"].items():
        what = f"{name}: {c['single_shot']['trials']} seeded starts uniform in the box"
        reused = [str(k) for k, st in enumerate(c["stages"]) if st.get("reused")]
        if reused:
            what += (
                f"; stage(s) {', '.join(reused)} loaded from an earlier run (--reuse): "
                "the time excludes their learning"
            )
        captions.append(_caption(c, what=what))
        if name in singles:
            s = singles[name]
            learned = ("; the model loaded from an earlier run (--reuse): the time excludes "
                       "its learning" if s["single_model"].get("reused") else "")  # fmt: skip
            captions.append(_caption(s, what=(
                f"{name}'s single-shot model, `results/{DOF_SINGLE}`: "
                f"{s['single_shot']['trials']} seeded starts, the same as above{learned}")))  # fmt: skip
    more_captions, more = _dof_repeats(results, data)
    return "\n".join(
        [*captions, *more_captions, "", _table(head, rows), "", "Targets:", "", *tg, *more]
    )


def render_dof_timing(results: Path) -> str:
    """The six-axis arm's speed targets: ``results/dof_timing.json`` (``bench dof-timing``)."""
    cmd = "eigenservo bench dof-timing --json results/dof_timing.json"
    data = _load(results / "dof_timing.json", cmd)
    tg = {t["figure"]: t for t in data["targets"]}
    rows: list[list[str]] = []
    learn = data.get("learn")
    if learn is not None:
        t = tg["learn_s"]
        # the learn command keeps both cores busy (two render workers, then BLAS)
        verdict = f"<= {t['at_most']:g} s: {_timing_verdict(t['met'], data, own=2)}"
        if t["measured"] is None:  # the target is for 8192 poses, not a development run's
            verdict = f"<= {t['at_most']:g} s for 8192 poses: not measured ({learn['samples']})"
        rows.append([f"`{learn['command']}`", f"{_num(learn['wall_s'])} s wall, "
                     f"{_num(learn['cpu_s'])} s CPU (all processes)", verdict])  # fmt: skip
        rows += [[f"&nbsp;&nbsp;{k}", f"{_num(v)} s wall", ""] for k, v in learn["stage_s"].items()]
    loc, t = data["locate"], tg["locate_ms"]
    rows.append([f"locate after a render ({loc['precision']}, one thread), median",
                 f"{_num(loc['locate_ms'])} ms (p90 {_num(loc['locate_p90_ms'])} ms)",
                 f"<= {t['at_most']:g} ms: {_timing_verdict(t['met'], data)}"])  # fmt: skip
    rows += [[f"&nbsp;&nbsp;{k}", f"{_num(v)} ms", ""] for k, v in loc["parts_ms"].items()]
    rows.append(["&nbsp;&nbsp;refinement iterations", f"{_num(loc['iterations_mean'])} mean, "
                 f"{loc['at_iteration_cap']} of {loc['renders']} at the cap", ""])  # fmt: skip
    # the same test renders located by the timed (float32) path and by the exact one
    for key, what in (("held_out", loc["precision"]), ("held_out_float64", "float64")):
        h = data.get(key)
        if h is None:
            continue
        err = ", ".join(f"{d} {_num(v)} {h['units'][d]}" for d, v in h["mean_abs"].items())
        rows.append([f"single-shot mean abs error, {what} locate, {h['renders']} test renders "
                     f"({_pct(h['in_range'])} in range)", err, ""])  # fmt: skip
    captions = [_caption(data)]
    single = results / DOF_TIMING_SINGLE
    if single.is_file():
        # the arm's first-move model (a window that follows the object), timed alike
        sd = _load(single, "eigenservo bench dof-timing --model M.npz")
        sl, st = sd["locate"], {t["figure"]: t for t in sd["targets"]}["locate_ms"]
        rows.append([f"the arm's first-move model (window following within "
                     f"{sd['model'].get('follow_margin_px')} px): locate after a render "
                     f"({sl['precision']}, one thread), median",
                     f"{_num(sl['locate_ms'])} ms (p90 {_num(sl['locate_p90_ms'])} ms)",
                     f"<= {st['at_most']:g} ms: {_timing_verdict(st['met'], sd)}"])  # fmt: skip
        rows += [[f"&nbsp;&nbsp;{'registration and projection' if k == 'project' else k}",
                  f"{_num(v)} ms", ""] for k, v in sl["parts_ms"].items()]  # fmt: skip
        captions.append(_caption(sd, what=f"the arm's first-move model, `results/{DOF_TIMING_SINGLE}`"))
    return "\n".join([*captions, "", _table(["measurement", "measured", "target"], rows)])


#: ``bench dof-timing --model`` of the arm's first-move model (its stage 0, a window that follows).
DOF_TIMING_SINGLE = "dof_timing-single.json"


RENDERERS: dict[str, Callable[[Path], str]] = {
    "paper": render_paper,
    "tracking": render_tracking,
    "eigenspace": render_eigenspace,
    "rig": render_rig,
    "peers": render_peers,
    "user": render_user,
    "basin": render_basin,
    "robustness": render_robustness,
    "robustness-full": render_robustness_full,
    "insertion": render_insertion,
    "scattered": render_scattered,
    "dof": render_dof,
    "dof-timing": render_dof_timing,
    "cluster": render_cluster,
    "recorded": render_recorded,
}

#: The files whose marked tables are rendered (relative to the repository root).
DOCUMENTS = ("README.md", "docs/robustness.md")


# ------------------------------------------------------------------ README
def render_table(name: str, results: Path = RESULTS) -> str:
    """The body of the ``<!-- table:name -->`` block (without the markers)."""
    if name not in RENDERERS:
        raise ValueError(f"unknown table {name!r} (known: {', '.join(RENDERERS)})")
    return RENDERERS[name](results).rstrip("\n") + "\n"


def render_readme(text: str, results: Path = RESULTS) -> str:
    """``text`` with every marked table replaced by its rendering from ``results``."""

    def sub(m: re.Match[str]) -> str:
        try:
            body = render_table(m.group(2), results)
        except ResultsMissing as exc:  # said in the document, not left stale
            body = f"*Not measured yet: {exc}.*\n"
        return m.group(1) + body + m.group(4)

    return _BLOCK.sub(sub, text)


def main(argv: list[str] | None = None) -> int:
    """``python -m app.experiments.readme [--check] [FILE ...]``."""
    ap = argparse.ArgumentParser(
        prog="python -m app.experiments.readme", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--check", action="store_true", help="exit 1 if a file differs")
    ap.add_argument(
        "files", nargs="*", type=Path, help=f"documents (default: {', '.join(DOCUMENTS)})"
    )
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    status = 0
    for path in args.files or [ROOT / d for d in DOCUMENTS]:
        try:
            text = path.read_text(encoding="utf-8")
            new = render_readme(text, args.results)
        except (OSError, ValueError) as exc:
            print(f"readme: {path}: {exc}", file=sys.stderr)
            return 2
        if args.check:
            if new != text:
                sys.stdout.writelines(
                    difflib.unified_diff(
                        text.splitlines(True), new.splitlines(True), str(path), "rendered"
                    )
                )
                status = 1
        elif new != text:
            path.write_text(new, encoding="utf-8")
            print(f"rendered {path}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
