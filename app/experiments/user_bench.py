"""``eigenservo bench user``: a user's object, several windows, and calibrated uncertainty.

Cases (``--only``):

* ``board`` — a textured board written by trimesh (``board.obj`` +
  ``material.mtl`` + ``material_0.png``), learned with its own texture (no
  ``--texture``): 21 x 21 over +-5 mm, 128 px, 15-D; single-shot mean error.
* ``untextured`` — the same board without its material: ``learn`` must refuse
  it with the learnability message.
* ``two-windows`` — the hole-slot, 11^3 over +-1 cm / +-10 deg, 10-D, two
  128 px windows placed by the learnability (``--windows 2``), the manifold
  through a grid twice as fine synthesised from the learning images
  (``--inbetween 2``); single shot.
* ``covariance`` — on pcb, hole-slot and socket (the scene defaults): the
  measured single-shot error std per DOF against the mean predicted std of
  ``Location.covariance``; calibrated when the ratio lies in 0.5-2.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TARGETS", "add_arguments", "merge_results", "run", "targets", "textured_board"]

CASES = ("board", "untextured", "two-windows", "covariance")
#: measured / predicted std per DOF for a calibrated ``Location.covariance`` (issue 12)
CALIBRATION_BAND = (0.5, 2.0)
#: The issue's targets: the board's single-shot mean [mm]; the two-window hole-slot's
#: single-shot means [mm, deg].
TARGETS: dict[str, float] = {"board_mm": 0.03, "two_windows_mm": 0.05, "two_windows_deg": 0.05}
DEFAULT_TRIALS: dict[str, int] = {"board": 100, "untextured": 0, "two-windows": 1000,
                                  "covariance": 1000}  # fmt: skip


def textured_board(folder: str | Path, *, seed: int = 3, textured: bool = True) -> Path:
    """Write a 100 x 100 x 4 mm board the way a user would with trimesh; return the OBJ.

    Textured: ``board.obj``, ``material.mtl`` and ``material_0.png`` (1024 px of
    random coloured discs, blurred), planar UVs over the top.
    """
    import cv2
    import trimesh
    from PIL import Image

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    m = trimesh.creation.box(extents=(0.1, 0.1, 0.004))
    m.apply_translation((0, 0, 0.002))
    if textured:
        rng = np.random.default_rng(seed)
        img = np.full((1024, 1024, 3), 128, np.uint8)
        for _ in range(400):
            colour = tuple(int(v) for v in rng.integers(0, 255, 3))
            x, y = (int(v) for v in rng.integers(0, 1024, 2))
            cv2.circle(img, (x, y), int(rng.integers(5, 40)), colour, -1, cv2.LINE_AA)
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), 2), dtype=np.uint8)
        m.unmerge_vertices()
        uv = (m.vertices[:, :2] + 0.05) / 0.1
        m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(img))
    path = out / "board.obj"
    m.export(path)
    return path


def _position(config: Any, trials: int, workers: int | None, seed: int) -> dict[str, Any]:
    from .config import PositionConfig
    from .learning import learn, load_model
    from .positioning import position

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = learn(config, out=Path(tmp) / "model.npz")
        learn_s = time.perf_counter() - t0
        assert res.path is not None
        pr = position(load_model(res.path), PositionConfig(trials=trials, seed=seed,
                                                           workers=workers))  # fmt: skip
    js = pr.to_json()
    keep = ("trials", "translation_error_mm", "rotation_error_deg", "out_of_range",
            "measured_std", "predicted_std", "learnability")  # fmt: skip
    out = {k: js[k] for k in keep if k in js}
    out["learn_s"] = learn_s
    out["window_centers_px"] = res.config.window_centers_px
    return out


def bench_board(trials: int, workers: int | None, seed: int) -> dict[str, Any]:
    from .learning import learn_config_for_scene

    with tempfile.TemporaryDirectory() as tmp:
        obj = textured_board(tmp)
        cfg = learn_config_for_scene(
            "mesh", mesh_path=str(obj), dofs=("x", "y"), half_range=(0.005, 0.005),
            grid=(21, 21), window_px=128, dims=15, workers=workers,
        )  # fmt: skip
        from .learning import user_object_appearance

        appearance = user_object_appearance(cfg)
        out = _position(cfg, trials, workers, seed)
    out["appearance"] = appearance
    mean = out["translation_error_mm"]["mean"]
    out["target_mm"] = TARGETS["board_mm"]
    out["met"] = mean is not None and mean <= TARGETS["board_mm"]
    return out


def bench_untextured(workers: int | None) -> dict[str, Any]:
    from .errors import LearnabilityError
    from .learning import learn, learn_config_for_scene

    with tempfile.TemporaryDirectory() as tmp:
        obj = textured_board(tmp, textured=False)
        cfg = learn_config_for_scene(
            "mesh", mesh_path=str(obj), dofs=("x", "y"), half_range=(0.005, 0.005),
            grid=(21, 21), window_px=128, dims=15, workers=workers,
        )  # fmt: skip
        try:
            learn(cfg)
        except LearnabilityError as exc:
            return {"refused": True, "message": str(exc), "met": True}
    return {"refused": False, "message": None, "met": False}


def bench_two_windows(trials: int, workers: int | None, seed: int) -> dict[str, Any]:
    from .learning import learn_config_for_scene

    # the manifold through a grid twice as fine, its new samples synthesised from the
    # learning images (app.experiments.inbetween): the learning set stays 11^3 renders
    cfg = learn_config_for_scene("hole-slot", grid=(11, 11, 11), window_px=128, dims=10,
                                 windows=2, inbetween=2, workers=workers)  # fmt: skip
    out = _position(cfg, trials, workers, seed)
    t, r = out["translation_error_mm"]["mean"], out["rotation_error_deg"]["mean"]
    tm, td = TARGETS["two_windows_mm"], TARGETS["two_windows_deg"]
    out["target"] = {"mm": tm, "deg": td}
    out["met"] = t is not None and r is not None and t <= tm and r <= td
    return out


def bench_covariance(trials: int, workers: int | None, seed: int) -> dict[str, Any]:
    from .learning import learn_config_for_scene

    lo, hi = CALIBRATION_BAND
    out: dict[str, Any] = {}
    for scene in ("pcb", "hole-slot", "socket"):
        res = _position(learn_config_for_scene(scene, workers=workers), trials, workers, seed)
        measured, predicted = res.get("measured_std") or {}, res.get("predicted_std")
        rows: dict[str, Any] = {}
        for d, m in measured.items():
            p = None if predicted is None else predicted.get(d)
            ratio = None if (p is None or m is None or p <= 0) else m / p
            rows[d] = {"measured_std": m, "predicted_std": p, "ratio": ratio,
                       "met": ratio is not None and lo <= ratio <= hi}  # fmt: skip
        out[scene] = {"dofs": rows, "translation_error_mm": res["translation_error_mm"],
                      "out_of_range": res["out_of_range"], "learn_s": res["learn_s"]}  # fmt: skip
    return out


def _mean(block: dict[str, Any] | None, key: str) -> float | None:
    v = ((block or {}).get(key) or {}).get("mean")
    return None if v is None else float(v)


def targets(data: dict[str, Any]) -> list[tuple[str, bool | None, str]]:
    """The issue's targets judged on a ``bench user`` JSON: (target, met or None, figures).

    Computed from :data:`TARGETS` and :data:`CALIBRATION_BAND`, not from the
    file's own "met" fields; a case the file lacks is None (not measured).
    """
    out: list[tuple[str, bool | None, str]] = []
    b = data.get("board")
    t = _mean(b, "translation_error_mm")
    out.append((
        f"textured board, its own MTL texture: mean <= {TARGETS['board_mm']} mm",
        None if t is None else t <= TARGETS["board_mm"],
        "not measured" if b is None else
        f"{t:.4f} mm over {b['trials']} trials, {b['out_of_range']} flagged",
    ))  # fmt: skip
    u = data.get("untextured")
    out.append(("an untextured mesh: learn refuses it (exit 2, the learnability message)",
                None if u is None else bool(u["refused"]),
                "not measured" if u is None else
                ("refused" if u["refused"] else "learned (not refused)")))  # fmt: skip
    w = data.get("two-windows")
    tm, td = _mean(w, "translation_error_mm"), _mean(w, "rotation_error_deg")
    ok = None if tm is None or td is None else (
        tm <= TARGETS["two_windows_mm"] and td <= TARGETS["two_windows_deg"])  # fmt: skip
    out.append((
        f"hole-slot, two 128 px windows: single-shot mean <= {TARGETS['two_windows_mm']} mm "
        f"and <= {TARGETS['two_windows_deg']} deg",
        ok,
        "not measured" if w is None or tm is None or td is None else
        f"{tm:.4f} mm, {td:.4f} deg over {w['trials']} trials (windows at "
        f"{'; '.join(f'{x:g},{y:g}' for x, y in w.get('window_centers_px') or ())} px)",
    ))  # fmt: skip
    c = data.get("covariance")
    lo, hi = CALIBRATION_BAND
    if c is None:
        out.append((f"measured / predicted std in {lo}-{hi}x", None, "not measured"))
    for scene, rows in (c or {}).items():
        ratios = {d: r.get("ratio") for d, r in rows["dofs"].items()}
        met = all(v is not None and lo <= v <= hi for v in ratios.values())
        out.append((
            f"{scene}: measured / predicted std per DOF in {lo}-{hi}x",
            met,
            ", ".join(f"{d} {'n/a' if v is None else format(v, '.2f')}x"
                      for d, v in ratios.items()),
        ))  # fmt: skip
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="OUT.json", help="also write the bench JSON here")
    parser.add_argument("--trials", type=int, help="trials per case (100 board, 1000 others)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials")
    parser.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    parser.add_argument("--only", help=f"comma-separated subset of {','.join(CASES)}")
    parser.add_argument(
        "--merge", action="store_true",
        help="keep the cases of an existing --json file that this run does not measure "
        "(their provenance is kept beside this run's, under merged_runs)",
    )  # fmt: skip


def merge_results(
    old: dict[str, Any], new: dict[str, Any], cases: tuple[str, ...]
) -> dict[str, Any]:
    """``new`` plus the cases of ``old`` it did not run, with ``old``'s provenance kept.

    ``merged_runs`` lists the provenance of every earlier run still represented,
    each with the ``cases`` it measured (older files without ``cases``: the
    cases they hold); a run none of whose cases is left is dropped.
    """
    out = dict(new)
    kept = [c for c in CASES if c in old and c not in cases]
    for c in kept:
        out[c] = old[c]
    runs = [dict(r) for r in old.get("merged_runs") or []]
    p = old.get("provenance")
    if p:
        runs.append({**p, "cases": p.get("cases") or [c for c in CASES if c in old]})
    left = []
    for r in runs:
        r["cases"] = [c for c in r["cases"] if c in kept]
        r["trials"] = {c: n for c, n in (r.get("trials") or {}).items() if c in r["cases"]}
        if r["cases"]:
            left.append(r)
    if left:
        out["merged_runs"] = left
    return out


def run(args: argparse.Namespace) -> int:
    from .provenance import RunRecord, command_line
    from .runs import write_json_atomic

    cases = CASES if not args.only else tuple(c.strip() for c in args.only.split(","))
    bad = [c for c in cases if c not in CASES]
    if bad:
        raise ValueError(f"unknown case(s) {', '.join(bad)} (choose from {', '.join(CASES)})")
    if args.trials is not None and args.trials < 2:
        raise ValueError(f"--trials must be >= 2, got {args.trials}")
    if args.merge and not args.json:
        raise ValueError("--merge needs --json (the file whose other cases are kept)")
    old: dict[str, Any] = {}
    if args.merge and Path(args.json).exists():
        try:
            old = json.loads(Path(args.json).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"--merge: cannot read {args.json}: {exc}") from None
    record = RunRecord(command_line("bench user", __file__))
    data: dict[str, Any] = {"load_average_start": list(os.getloadavg())}
    t0 = time.perf_counter()
    for case in cases:
        if case == "board":
            data[case] = bench_board(args.trials or 100, args.workers, args.seed)
            b = data[case]
            print(f"board (own texture: {b['appearance']}): mean "
                  f"{b['translation_error_mm']['mean']:.4f} mm, {b['out_of_range']} flagged "
                  f"(target <= 0.03 mm: {'met' if b['met'] else 'MISSED'})")  # fmt: skip
        elif case == "untextured":
            data[case] = bench_untextured(args.workers)
            print(f"untextured board: {'refused' if data[case]['refused'] else 'NOT refused'}")
        elif case == "two-windows":
            data[case] = bench_two_windows(args.trials or 1000, args.workers, args.seed)
            b = data[case]
            print(f"hole-slot two 128 px windows at {b['window_centers_px']}: mean "
                  f"{b['translation_error_mm']['mean']:.4f} mm, "
                  f"{b['rotation_error_deg']['mean']:.4f} deg "
                  f"(target <= 0.05 / 0.05: {'met' if b['met'] else 'MISSED'})")  # fmt: skip
        else:
            data[case] = bench_covariance(args.trials or 1000, args.workers, args.seed)
            for scene, rows in data[case].items():
                cells = ", ".join(
                    f"{d} {r['measured_std']:.4g}/"
                    f"{'n/a' if r['predicted_std'] is None else format(r['predicted_std'], '.4g')}"
                    f" ({'met' if r['met'] else 'missed'})"
                    for d, r in rows["dofs"].items()
                )
                print(f"covariance {scene}: measured/predicted std {cells}")
    data["elapsed_s"] = time.perf_counter() - t0
    data["load_average_end"] = list(os.getloadavg())
    trials = {c: args.trials or DEFAULT_TRIALS[c] for c in cases if c != "untextured"}
    data["provenance"] = record.finish(
        trials=trials,
        reduced=any(n < DEFAULT_TRIALS[c] for c, n in trials.items()),
        cases=list(cases),
    )
    if old:
        data = merge_results(old, data, cases)
    if args.json:
        write_json_atomic(Path(args.json), data)
    return 0
