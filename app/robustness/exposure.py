"""``python -m app.robustness.exposure``: positioning error with the fixed exposure and with auto-exposure.

For each scene the model is learned twice on the paper's grid, as
``eigenservo learn`` does (``acquire`` + ``app.experiments.fit_images``),
once with the rig's fixed exposure and once with ``RigConfig(auto_exposure=
True)``, and each is used for the same ``--trials`` single-shot positioning
trials (``app.experiments.positioning.run_trial``, the trials of ``eigenservo
position``: the same seeded start displacements) in a rig with the same
exposure mode.  Errors are over the trials acted on (those judged in range,
with the model's own threshold), as ``eigenservo position`` reports them.
Prints a table; ``--json OUT`` writes it.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from app.experiments.runs import write_json_atomic

SCENES = ("pcb", "hole-slot")


def measure(scene: str, auto: bool, trials: int, workers: int | None) -> dict[str, Any]:
    """Learn ``scene`` with auto-exposure on/off and run ``trials`` single-shot trials."""
    import rig
    from app import experiments as ex
    from app.experiments.config import PositionConfig
    from app.experiments.learning import grid_points, rig_config, to_full_q
    from app.experiments.positioning import run_trial

    lcfg = ex.learn_config_for_scene(scene, workers=workers)
    rcfg = dataclasses.replace(rig_config(lcfg), auto_exposure=auto)
    t0 = time.perf_counter()
    images = np.asarray(
        rig.acquire(rcfg, to_full_q(grid_points(lcfg), tuple(lcfg.dofs)), workers=workers)
    )
    model = ex.fit_images(lcfg, images).model
    learn_s = time.perf_counter() - t0
    pc = PositionConfig(trials=trials, workers=1)
    with rig.World(rcfg) as world:
        recs = [run_trial(world, model, lcfg, pc, i) for i in range(trials)]
    acted = [r for r in recs if not r.out_of_range]
    t = np.array([r.translation_error_m for r in acted]) * 1e3
    out: dict[str, Any] = {
        "scene": scene,
        "auto_exposure": auto,
        "trials": trials,
        "acted": len(acted),
        "learn_s": learn_s,
        "learning_p99_grey": float(np.percentile(images, 99)),
        "learning_clipped_fraction": float(np.mean(images == 255)),
        "translation_mm": {
            "mean": float(t.mean()),
            "median": float(np.median(t)),
            "p95": float(np.quantile(t, 0.95)),
            "max": float(t.max()),
        },
    }
    if "theta" in lcfg.dofs:
        r = np.degrees([rec.rotation_error_rad for rec in acted])
        out["rotation_deg"] = {"mean": float(r.mean()), "p95": float(np.quantile(r, 0.95))}
    return out


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`measure` results."""
    lines = [
        "| scene | exposure | acted | mean mm | median mm | p95 mm | mean deg | "
        "learning p99 grey | learning clipped |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = r["translation_mm"]
        deg = f"{r['rotation_deg']['mean']:.3f}" if "rotation_deg" in r else "-"
        lines.append(
            f"| {r['scene']} | {'auto' if r['auto_exposure'] else 'fixed'} | "
            f"{r['acted']}/{r['trials']} | {t['mean']:.4f} | {t['median']:.4f} | "
            f"{t['p95']:.4f} | {deg} | {r['learning_p99_grey']:.0f} | "
            f"{r['learning_clipped_fraction']:.3%} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m app.robustness.exposure``; 2 on bad input."""
    import rig

    parser = argparse.ArgumentParser(
        prog="python -m app.robustness.exposure", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--scenes", default=",".join(SCENES), help="comma-separated")
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--workers", type=int, default=None, help="render processes")
    parser.add_argument("--json", metavar="OUT")
    args = parser.parse_args(argv)
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    bad = [s for s in scenes if s not in rig.SCENES]
    if bad or not scenes:
        print(
            f"exposure: unknown scene {bad[0] if bad else ''!r}; choose from "
            f"{', '.join(rig.SCENES)}",
            file=sys.stderr,
        )
        return 2
    if args.trials < 1 or (args.workers is not None and args.workers < 1):
        print("exposure: --trials and --workers must be >= 1", file=sys.stderr)
        return 2
    rows = []
    for s in scenes:
        for auto in (False, True):
            print(f"{s}: auto-exposure {'on' if auto else 'off'} ...", file=sys.stderr, flush=True)
            rows.append(measure(s, auto, args.trials, args.workers))
    print(format_table(rows))
    if args.json:
        write_json_atomic(args.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
