"""``eigenservo locate``: the displacement of the hand in each of some images, from a model."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="window images (PNG)")
    parser.add_argument("--json", metavar="OUT.json", help="write the results there too")


def locate_files(model: Any, files: list[str]) -> dict[str, Any]:
    """Locate each image file; the results in the poses.csv units (mm, deg).

    Returns ``{"results": [{"file", "q": {"x_mm": ...}, "distance", "in_range"
    [, "covariance"]}]}``; the covariance (when the model gives one) is in
    the same units, rows and columns in the order of ``q``.
    """
    import numpy as np

    from ..errors import ConfigError
    from ..recorded import COLUMNS, read_image

    dofs = list((getattr(model, "metadata", {}) or {}).get("dofs") or [])
    m = len(model.axes)
    if len(dofs) != m or any(d not in COLUMNS for d in dofs):
        dofs = [f"q{i}" for i in range(m)]
    names = [COLUMNS[d][0] if d in COLUMNS else d for d in dofs]
    factor = np.array([COLUMNS[d][1] if d in COLUMNS else 1.0 for d in dofs])
    images = []
    for f in files:
        img = read_image(f)
        if img.shape != tuple(model.image_shape):
            h, w = model.image_shape
            raise ConfigError(
                f"{f} is {img.shape[1]}x{img.shape[0]} px, the model's window is {w}x{h} px"
            )
        images.append(img)
    results = []
    for f, img in zip(files, images, strict=True):
        loc = model.locate(img)
        q = np.asarray(loc.q, dtype=float) * factor
        row: dict[str, Any] = {
            "file": f,
            "q": {n: float(v) for n, v in zip(names, q, strict=True)},
            "distance": float(loc.distance),
            "in_range": bool(loc.in_range),
        }
        cov = getattr(loc, "covariance", None)
        if cov is not None:
            c = np.asarray(cov, dtype=float) * np.outer(factor, factor)
            row["covariance"] = [[float(v) if math.isfinite(v) else None for v in r] for r in c]
        results.append(row)
    return {"results": results}


def run(args: argparse.Namespace) -> int:
    import eigenspace

    model = eigenspace.load(args.model)
    out = locate_files(model, list(args.images))
    for r in out["results"]:
        q = ", ".join(f"{k}={v:+.4f}" for k, v in r["q"].items())
        flag = "in range" if r["in_range"] else "OUT OF RANGE"
        print(f"{r['file']}: {q}  d={r['distance']:.4g}  {flag}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0
