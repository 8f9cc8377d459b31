"""``eigenservo locate``: the displacement of the hand in each of some images, or in the
frames of a camera, from a model."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

# kept light: a locate of one image is mostly start-up (numpy, scipy, OpenCV, the model)
from ..config import CameraConfig
from ..options import add_options, options_from_args, read_options

#: the CameraConfig options of locate
_DEVICE_KEYS = ("camera", "window_at", "frames")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.npz", help="a learned model")
    parser.add_argument("images", nargs="*", metavar="IMAGE", help="window images (PNG)")
    add_options(parser, CameraConfig, only=_DEVICE_KEYS)
    parser.add_argument("--json", metavar="OUT.json", help="write the results there too")


def _columns(model: Any) -> tuple[list[str], Any]:
    """The model's DOFs as poses.csv column names, and the factors from SI to their units."""
    import numpy as np

    from ..recorded import COLUMNS

    dofs = list((getattr(model, "metadata", {}) or {}).get("dofs") or [])
    m = len(model.axes)
    if len(dofs) != m or any(d not in COLUMNS for d in dofs):
        dofs = [f"q{i}" for i in range(m)]
    names = [COLUMNS[d][0] if d in COLUMNS else d for d in dofs]
    factor = np.array([COLUMNS[d][1] if d in COLUMNS else 1.0 for d in dofs])
    return names, factor


def _row(model: Any, image: Any, names: list[str], factor: Any) -> dict[str, Any]:
    """One image's result: ``q`` in the poses.csv units, ``distance``, ``in_range``, covariance."""
    import numpy as np

    loc = model.locate(image)
    q = np.asarray(loc.q, dtype=float) * factor
    row: dict[str, Any] = {
        "q": {n: float(v) for n, v in zip(names, q, strict=True)},
        "distance": float(loc.distance),
        "in_range": bool(loc.in_range),
    }
    cov = getattr(loc, "covariance", None)
    if cov is not None:
        c = np.asarray(cov, dtype=float) * np.outer(factor, factor)
        row["covariance"] = [[float(v) if math.isfinite(v) else None for v in r] for r in c]
    return row


def locate_files(model: Any, files: list[str]) -> dict[str, Any]:
    """Locate each image file; the results in the poses.csv units (mm, deg).

    Returns ``{"results": [{"file", "q": {"x_mm": ...}, "distance", "in_range"
    [, "covariance"]}]}``; the covariance (when the model gives one) is in
    the same units, rows and columns in the order of ``q``.
    """
    from ..errors import ConfigError
    from ..recorded import read_image

    names, factor = _columns(model)
    images = []
    for f in files:
        img = read_image(f)
        if img.shape != tuple(model.input_shape):
            h, w = model.input_shape
            raise ConfigError(
                f"{f} is {img.shape[1]}x{img.shape[0]} px, the model's window is {w}x{h} px"
            )
        images.append(img)
    return {
        "results": [
            {"file": f, **_row(model, img, names, factor)}
            for f, img in zip(files, images, strict=True)
        ]
    }


def locate_camera(
    model: Any, source: str, *, frames: int = 1, window_at_px: tuple[float, float] | None = None
) -> dict[str, Any]:
    """Locate the next ``frames`` frames of a camera (``--camera``); units as :func:`locate_files`.

    Returns ``{"camera": source, "results": [{"frame", "time_s", "q", "distance",
    "in_range" [, "covariance"]}]}``; a video that ends first gives fewer rows
    and says so in ``"ended"``.
    """
    from app.devices.cameras import open_camera
    from app.devices.opencv_camera import CameraEnded

    from ..device_models import window_centre

    names, factor = _columns(model)
    h, w = (int(v) for v in model.input_shape)
    centre = window_centre(model, window_at_px)
    results: list[dict[str, Any]] = []
    out: dict[str, Any] = {"camera": source, "results": results}
    with open_camera(source, window_px=(h, w), window_at_px=centre) as camera:
        for k in range(frames):
            try:
                frame = camera.grab()
            except CameraEnded as exc:
                out["ended"] = str(exc)
                break
            results.append(
                {"frame": k, "time_s": frame.time_s, **_row(model, frame.window, names, factor)}
            )
    return out


def run(args: argparse.Namespace) -> int:
    import eigenspace

    from ..errors import ConfigError

    cam = CameraConfig(
        **read_options(CameraConfig, options_from_args(args, CameraConfig, only=_DEVICE_KEYS),
                       source="cli")
    )  # fmt: skip
    if cam.camera is None and not args.images:
        raise ConfigError("give image files, or --camera 0|FILE|URL|tcp://HOST:PORT")
    if cam.camera is not None and args.images:
        raise ConfigError("give image files or --camera, not both")
    if cam.camera is None and (cam.max_frames is not None or cam.window_at_px is not None):
        raise ConfigError("--frames and --window-at are for --camera (image files are windows)")
    model = eigenspace.load(args.model)
    if cam.camera is not None:
        out = locate_camera(
            model, str(cam.camera), frames=cam.max_frames or 1, window_at_px=cam.window_at_px
        )
        label = [f"frame {r['frame']}" for r in out["results"]]
    else:
        out = locate_files(model, list(args.images))
        label = [r["file"] for r in out["results"]]
    for name, r in zip(label, out["results"], strict=True):
        q = ", ".join(f"{k}={v:+.4f}" for k, v in r["q"].items())
        flag = "in range" if r["in_range"] else "OUT OF RANGE"
        print(f"{name}: {q}  d={r['distance']:.4g}  {flag}")
    if out.get("ended"):
        print(out["ended"])
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0
