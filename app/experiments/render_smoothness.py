"""Is the rendered window a smooth function of the pose?  ``python -m app.experiments.render_smoothness``

A cascade's fine stage learns a box of a pixel or less; its model can only be as
good as the images are smooth in q there.  Two measures on noise-free renders of a
learn config's world, both in pose units (what the departure from smoothness is
worth to an estimator that assumes it):

* :func:`line_roughness` -- along one DOF at a time (q = t e_j, t in [-h, h]),
  each pixel fitted by a cubic in t; the residual images projected on the fitted
  slope.  A staircase here is the renderer's: TinyRenderer samples textures
  nearest-texel, and when the render samples' pitch is commensurate with the
  texel pitch (the pcb at supersample 2 or 4: 3.2 or 1.6 texels at q = 0, 5
  phases) their rounding errors add up coherently.  A low-pass of the texture
  (``texture_prefilter_px``, as a mipmap's) does not help: the rounding is a position
  error, and the blur lowers the render's departure and the pose's signal alike.
* :func:`polynomial_departure` -- uniform in a box of all DOFs, each pixel fitted
  by a polynomial of degree ``order`` in q; the residual images mapped to q by
  least squares on the fitted linear term.  In 6 DOF this is dominated by the
  weak directions (x - ry, y - rx on the arm): a small departure along them is a
  large pose error.  Its growth with the box (x: 17 um at 0.005 of the arm6 box, 35
  at 0.015, 210 at 0.045) is not the renderer's: the pcb's texture alone on a flat
  plane, every sample mapped by its exact homography (:mod:`.plane_smoothness`,
  results/render-smoothness-arm6-plane.json), gives 19, 32 and 209 um with
  TinyRenderer's nearest-texel lookup, and 5, 52 and 215 um with a smooth (cubic)
  one.  Above a few thousandths of the box the view itself is far from quadratic in
  the pose (at 0.045 still 211 um with the texture blurred by a pixel); below, the
  nearest-texel lookup sets the floor (0.0015 of the box: 7.6 um against 0.9 smooth;
  texels twice as fine 6.4 um).

Variants are ``SUPERSAMPLE:TEXTURE_SCALE[:TEXTURE_PREFILTER_PX]``.

JSON (``--json``): ``{"variants": [{"supersample", "texture_scale",
"texture_prefilter_px", "line": {DOF: {"half", "rms", "max"}}, "boxes": [{"fraction",
"order", "rms": {DOF: ...}}]}], "units": {DOF: unit}, "provenance": {...}}``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from itertools import combinations_with_replacement
from pathlib import Path
from typing import Any

import numpy as np

from .config import ANGLE_DOFS, LearnConfig

__all__ = ["line_roughness", "main", "polynomial_basis", "polynomial_departure"]


def line_roughness(t: np.ndarray, images: np.ndarray) -> tuple[float, float]:
    """RMS and max pose-equivalent departure of images along a line from a cubic in t.

    Parameters
    ----------
    t : ndarray of shape (n,)
        Positions along the line (n >= 6) [any unit].
    images : ndarray of shape (n, ...)
        The images at ``t``.

    Returns
    -------
    rms, max : float
        Of r_i . s / |s|^2 over the renders, with s the fitted slope at t = 0 and r_i
        the residual image [t's unit].
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(images, dtype=float).reshape(len(t), -1)
    if t.ndim != 1 or len(t) < 6:
        raise ValueError(f"t must be (n >= 6,), got {t.shape}")
    c = float(np.max(np.abs(t - t.mean()))) or 1.0
    v = np.vander((t - t.mean()) / c, 4)
    coef = np.linalg.lstsq(v, x, rcond=None)[0]
    slope = coef[2] / c
    d = (x - v @ coef) @ slope / float(slope @ slope)
    return float(np.sqrt(np.mean(d**2))), float(np.max(np.abs(d)))


def polynomial_basis(u: np.ndarray, order: int) -> np.ndarray:
    """All monomials of (n, m) ``u`` up to ``order``: (n, C(m + order, order)), constant and
    the m linear terms first."""
    u = np.asarray(u, dtype=float)
    cols = [np.ones(len(u))]
    for o in range(1, order + 1):
        cols += [
            np.prod(u[:, list(c)], axis=1)
            for c in combinations_with_replacement(range(u.shape[1]), o)
        ]
    return np.stack(cols, axis=1)


def polynomial_departure(
    u: np.ndarray, images: np.ndarray, box: np.ndarray, order: int = 2
) -> np.ndarray:
    """Per-DOF RMS pose-equivalent residual of images from a polynomial in the pose.

    Parameters
    ----------
    u : ndarray of shape (n, m)
        Box coordinates of the renders, q = B u (n well above the basis size).
    images : ndarray of shape (n, ...)
    box : ndarray of shape (m, m)
        B [m, rad].
    order : int
        Degree of the fitted polynomial (2: quadratic).

    Returns
    -------
    ndarray of shape (m,)
        RMS over the renders of B d_i, d_i the least-squares solution of J d = r_i
        (J the fitted linear term, r_i the residual image) [m, rad].
    """
    u = np.asarray(u, dtype=float)
    x = np.asarray(images, dtype=float).reshape(len(u), -1)
    a = polynomial_basis(u, order)
    if len(u) <= a.shape[1]:
        raise ValueError(f"{len(u)} renders for {a.shape[1]} polynomial terms: need more")
    coef = np.linalg.lstsq(a, x, rcond=None)[0]
    jac = coef[1 : 1 + u.shape[1]].T
    d = np.linalg.lstsq(jac, (x - a @ coef).T, rcond=None)[0]
    dq = (np.asarray(box, dtype=float) @ d).T
    return np.sqrt(np.mean(dq**2, axis=0))


def _units(dofs: tuple[str, ...]) -> np.ndarray:
    return np.array([math.degrees(1.0) if d in ANGLE_DOFS else 1e3 for d in dofs])


def measure(
    config: LearnConfig,
    *,
    line_half_m: float,
    fractions: tuple[float, ...],
    renders: int,
    orders: tuple[int, ...] = (2,),
    steps: int = 41,
    workers: int | None = None,
    seed: int = 0,
    line_dofs: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """Both measures for one world (``config``'s rig, noise off) [mm, deg].

    ``line_half_m``: the line's half-length for the length DOFs [m]; an angle DOF's
    moves the view as much (line_half_m / working distance).  ``fractions``: boxes of
    the config's half-range times each, ``renders`` uniform poses in each.
    ``line_dofs``: the DOFs swept (None: all).
    """
    import rig

    from .learning import rig_config, to_full_q

    rc = rig_config(config, noise=False)
    dofs = config.dofs
    m = len(dofs)
    conv = _units(dofs)
    line: dict[str, Any] = {}
    half = [line_half_m / rig.camera.WORKING_DISTANCE if d in ANGLE_DOFS else line_half_m
            for d in dofs]  # fmt: skip
    swept = [j for j, d in enumerate(dofs) if line_dofs is None or d in line_dofs]
    t = np.linspace(-1.0, 1.0, steps)
    qs = np.zeros((len(swept) * steps, m))
    for i, j in enumerate(swept):
        qs[i * steps : (i + 1) * steps, j] = t * half[j]
    ims = np.asarray(rig.acquire(rc, to_full_q(qs, dofs), workers=workers))
    for i, j in enumerate(swept):
        d = dofs[j]
        rms, mx = line_roughness(t * half[j], ims[i * steps : (i + 1) * steps])
        line[d] = {"half": half[j] * conv[j], "rms": rms * conv[j], "max": mx * conv[j]}
    boxes = []
    rng = np.random.default_rng([seed, 0x5300])
    for f in fractions:
        b = np.diag(np.asarray(config.half_range, dtype=float) * f)
        u = rng.uniform(-1.0, 1.0, (renders, m))
        ims = np.asarray(rig.acquire(rc, to_full_q(u @ b.T, dofs), workers=workers))
        for order in orders:
            rms = polynomial_departure(u, ims, b, order) * conv
            boxes.append({"fraction": f, "order": order, "renders": renders,
                          "rms": dict(zip(dofs, rms.tolist(), strict=True))})  # fmt: skip
    return {"line": line, "boxes": boxes}


def relearned_stage_errors(
    path: str | Path, supersample: int, texture_scale: float, *, count: int, seed: int,
    workers: int | None, out: Path, texture_prefilter_px: float = 0.0,
) -> dict[str, Any]:  # fmt: skip
    """A stage model's config learned again in another world; its held-out error.

    The stage's learn config (box, samples, K, prefilter, ridge) with ``supersample``,
    ``texture_scale`` and ``texture_prefilter_px`` replaced, learned to ``out``; then ``count`` held-out renders as
    ``bench dof`` measures a stage's (:func:`app.experiments.dof_bench.stage_errors`,
    ``seed`` 1000 + the stage's index there: the same poses) [mm, deg].
    """
    from .dof_bench import _error_summary, stage_errors
    from .dof_cases import CASES
    from .learning import learn, load_model

    cfg = replace(
        load_model(path).config, supersample=supersample, texture_scale=texture_scale,
        texture_prefilter_px=texture_prefilter_px, workers=workers,
    )  # fmt: skip
    res = learn(cfg, out=out)
    err, ok, _ = stage_errors(res.model, cfg, count, seed=seed, workers=workers)
    case = next(c for c, v in CASES.items() if v.dofs == cfg.dofs and v.robot == cfg.robot)
    return {"model": str(path), "supersample": supersample, "texture_scale": texture_scale,
            "texture_prefilter_px": texture_prefilter_px,
            "held_out": _error_summary(CASES[case], err, ok)}  # fmt: skip


def _variant(spec: str) -> tuple[int, float, float]:
    """``SUPERSAMPLE:TEXTURE_SCALE[:TEXTURE_PREFILTER_PX]`` -> (int, float, float)."""
    parts = spec.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"{spec!r} is not SUPERSAMPLE:TEXTURE_SCALE[:TEXTURE_PREFILTER_PX]")
    return int(parts[0]), float(parts[1]), float(parts[2]) if len(parts) == 3 else 0.0


def main(argv: list[str] | None = None) -> int:
    from .dof_cases import CASES, Stage, stage_config
    from .provenance import RunRecord
    from .runs import write_json_atomic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="arm6", help="a bench dof case (default arm6)")
    ap.add_argument(
        "--variants", default="2:1,4:1,3:1,2:1.37,2:1:0.5",
        help="SUPERSAMPLE:TEXTURE_SCALE[:TEXTURE_PREFILTER_PX],... (default %(default)s)",
    )  # fmt: skip
    ap.add_argument(
        "--fractions", default="0.044,0.011",
        help="boxes, of the case's half-range ('' for none)",
    )  # fmt: skip
    ap.add_argument("--line-dofs", help="comma-separated DOFs to sweep (default all)")
    ap.add_argument("--renders", type=int, default=120, help="renders per box")
    ap.add_argument("--line-mm", type=float, default=0.056, help="line half-length [mm]")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument(
        "--stage-model", metavar="M.npz",
        help="instead: learn this bench dof stage's config again in each variant's world and "
        "measure its held-out error (--stage-seed: 1000 + the stage's index)",
    )  # fmt: skip
    ap.add_argument("--stage-seed", type=int, default=1004)
    ap.add_argument("--stage-renders", type=int, default=96)
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    if args.case not in CASES:
        raise SystemExit(f"unknown case {args.case!r} (choose from {', '.join(CASES)})")
    case = CASES[args.case]
    base = replace(stage_config(case, Stage(1.0, 64, 8, None)), workers=args.workers)
    try:
        variants = [_variant(v) for v in args.variants.split(",")]
    except ValueError as e:
        ap.error(f"--variants: {e}")
    import shlex
    import sys

    words = sys.argv[1:] if argv is None else argv
    record = RunRecord(
        "eigenservo python -m app.experiments.render_smoothness " + shlex.join(words)
    )
    out: dict[str, Any] = {"case": args.case, "variants": []}
    if args.stage_model:
        for ss, ts, pf in variants:
            row = relearned_stage_errors(
                args.stage_model, ss, ts, count=args.stage_renders,
                seed=args.stage_seed, workers=args.workers, texture_prefilter_px=pf,
                out=Path(args.json or "smoothness.json").with_suffix(f".ss{ss}-t{ts:g}-p{pf:g}.npz"),
            )  # fmt: skip
            out["variants"].append(row)
            print(f"supersample {ss}, texture x{ts:g}, prefilter {pf:g} px: held-out rms "
                  + ", ".join(f"{d} {v:.3g}" for d, v in row["held_out"]["rms"].items()))  # fmt: skip
        out["provenance"] = record.finish()
        if args.json:
            write_json_atomic(Path(args.json), out)
        return 0
    for ss, ts, pf in variants:
        cfg = replace(base, supersample=ss, texture_scale=ts, texture_prefilter_px=pf)
        res = measure(
            cfg, line_half_m=args.line_mm * 1e-3,
            fractions=tuple(float(f) for f in args.fractions.split(",") if f.strip()),
            renders=args.renders, orders=(2, 3) if args.renders > 200 else (2,),
            workers=args.workers,
            line_dofs=None if not args.line_dofs else tuple(args.line_dofs.split(",")),
        )  # fmt: skip
        row = {"supersample": ss, "texture_scale": ts, "texture_prefilter_px": pf, **res}
        out["variants"].append(row)
        print(
            f"supersample {ss}, texture x{ts:g}, prefilter {pf:g} px: line "
            + ", ".join(f"{d} {v['rms']:.2g}/{v['max']:.2g}" for d, v in res["line"].items())
        )
        for b in res["boxes"]:
            print(f"  box {b['fraction']:g} order {b['order']}: "
                  + ", ".join(f"{d} {v:.3g}" for d, v in b["rms"].items()))  # fmt: skip
    out["units"] = {d: ("deg" if d in ANGLE_DOFS else "mm") for d in case.dofs}
    out["provenance"] = record.finish()
    if args.json:
        write_json_atomic(Path(args.json), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
