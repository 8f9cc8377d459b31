"""The arm's departure from smoothness without the renderer.  ``python -m app.experiments.plane_smoothness``

:func:`app.experiments.render_smoothness.polynomial_departure` on the rig's arm
window grows with the box (in the arm6 case's 6-D box, x: 17 um at 0.005 of it,
35 at 0.015, 210 at 0.045).  Here the same measure is taken on the pcb's board
texture alone, on a flat plane seen by the arm6 case's pinhole camera (256 px,
120 mm, 0.25 mm pixels), every render sample mapped to the board by the exact
homography of its pose (:func:`eigenspace.synthetic.plane_homographies`) and
the texture looked up there either

* ``nearest`` -- the texel the sample falls in, as TinyRenderer looks it up
  (the integer part of the texel coordinate), or
* ``smooth`` -- by a cubic spline through the texels,

then area-averaged from ``supersample`` and rounded to 8 bits (noise off, as the
rig's measure).  No chips, lighting, fall-off or TinyRenderer: what this
reproduces of the rig's figures is the texture's and the camera's own.
Variants are ``LOOKUP:SUPERSAMPLE[:BLUR_PX[:TEXTURE_SCALE]]`` (the texture
low-passed by a Gaussian of BLUR_PX window pixels, resampled by TEXTURE_SCALE
as ``rig.RigConfig.texture_scale``).

JSON (``--json``): ``{"variants": [{"lookup", "supersample", "blur_px",
"texture_scale", "boxes": [{"fraction", "renders", "rms": {DOF: ...}}]}],
"units": {DOF: unit}, "provenance": {...}}``.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from .render_smoothness import polynomial_departure

__all__ = ["PlaneScene", "main", "plane_departure"]

DOFS = ("x", "y", "z", "rx", "ry", "rz")
WINDOW = 256  # the arm6 case's window [px]


class PlaneScene:
    """The pcb's board texture (grey) on a plane, rendered by homography per sample.

    ``blur_px``: a Gaussian low-pass of the texture [window pixels on the board];
    ``texture_scale``: the texture resampled (cubic) by this factor, its texels that
    much finer.
    """

    def __init__(self, seed: int = 0, *, blur_px: float = 0.0, texture_scale: float = 1.0):
        import cv2

        from eigenspace.synthetic import PlaneCamera
        from rig import camera as cam
        from rig import scenes

        rgb, _ = scenes._pcb_texture(seed)  # the board texture the rig loads
        grey = rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
        self.texels_per_mm = scenes.TPM * texture_scale
        if texture_scale != 1.0:
            grey = cv2.resize(grey, None, fx=texture_scale, fy=texture_scale,
                              interpolation=cv2.INTER_CUBIC)  # fmt: skip
        if blur_px > 0:
            sigma = blur_px * cam.PIXEL_FOOTPRINT * 1e3 * self.texels_per_mm
            grey = ndimage.gaussian_filter(grey, sigma, mode="mirror")
        self.grey = grey
        self._coeffs: np.ndarray | None = None
        self.camera = PlaneCamera(cam.WORKING_DISTANCE * 1e3, cam.PIXEL_FOOTPRINT * 1e3)

    def window(self, q: np.ndarray, supersample: int, lookup: str) -> np.ndarray:
        """The 8-bit window (noise off) at pose ``q`` (x, y, z [mm], rx, ry, rz [deg])."""
        from eigenspace.synthetic import plane_homographies

        n = WINDOW * supersample
        c = (np.arange(n) + 0.5) / supersample  # sample centres [window px]
        vv, uu = np.meshgrid(c, c, indexing="ij")
        pix = np.stack([uu.ravel(), vv.ravel(), np.ones(n * n)])
        w = plane_homographies(np.asarray(q, float)[None], WINDOW, self.camera)[0] @ pix
        h, wd = self.grey.shape
        col = w[0] / w[2] * self.texels_per_mm + wd / 2.0  # texel coordinates, corner origin
        row = -w[1] / w[2] * self.texels_per_mm + h / 2.0
        if lookup == "nearest":
            v = self.grey[np.floor(row).astype(int), np.floor(col).astype(int)]
        elif lookup == "smooth":
            if self._coeffs is None:
                self._coeffs = ndimage.spline_filter(self.grey, order=3, mode="mirror")
            v = ndimage.map_coordinates(self._coeffs, np.stack([row - 0.5, col - 0.5]), order=3,
                                        mode="mirror", prefilter=False)  # fmt: skip
        else:
            raise ValueError(f"lookup must be 'nearest' or 'smooth', got {lookup!r}")
        img = v.reshape(WINDOW, supersample, WINDOW, supersample).mean(axis=(1, 3))
        return np.clip(np.rint(img), 0, 255)


def plane_departure(
    scene: PlaneScene, half_range: np.ndarray, fraction: float, *, supersample: int,
    lookup: str, renders: int, seed: int = 0,
) -> np.ndarray:  # fmt: skip
    """Per-DOF RMS departure from a quadratic [mm, deg] in the box ``fraction`` x
    ``half_range`` (mm, deg), ``renders`` uniform poses (render_smoothness's seed)."""
    rng = np.random.default_rng([seed, 0x5300])
    b = np.diag(np.asarray(half_range, float) * fraction)
    u = rng.uniform(-1.0, 1.0, (renders, len(DOFS)))
    ims = np.stack([scene.window(q, supersample, lookup) for q in u @ b.T])
    return polynomial_departure(u, ims, b, 2)


def main(argv: list[str] | None = None) -> int:
    from .dof_cases import CASES
    from .provenance import RunRecord
    from .runs import write_json_atomic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--variants", default="nearest:2,nearest:3,smooth:2,smooth:2:1,nearest:2:0:2",
        help="LOOKUP:SUPERSAMPLE[:BLUR_PX[:TEXTURE_SCALE]],... (default %(default)s)",
    )  # fmt: skip
    ap.add_argument("--fractions", default="0.0015,0.005,0.015,0.045",
                    help="boxes, of the arm6 case's half-range")  # fmt: skip
    ap.add_argument("--renders", type=int, default=120, help="renders per box")
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    case = CASES["arm6"]
    half = np.array([h * (1e3 if d in ("x", "y", "z") else 180.0 / np.pi)
                     for d, h in zip(case.dofs, case.half_range, strict=True)])  # fmt: skip
    if case.dofs != DOFS or case.window_px != WINDOW:
        raise SystemExit("the arm6 case no longer has this module's DOFs and window")
    fractions = [float(f) for f in args.fractions.split(",")]
    words = sys.argv[1:] if argv is None else argv
    record = RunRecord("eigenservo python -m app.experiments.plane_smoothness " + shlex.join(words))
    out: dict[str, Any] = {"variants": []}
    for spec in args.variants.split(","):
        parts = spec.split(":")
        if not 2 <= len(parts) <= 4:
            ap.error(f"--variants: {spec!r} is not LOOKUP:SUPERSAMPLE[:BLUR_PX[:TEXTURE_SCALE]]")
        lookup, ss = parts[0], int(parts[1])
        blur = float(parts[2]) if len(parts) > 2 else 0.0
        ts = float(parts[3]) if len(parts) > 3 else 1.0
        scene = PlaneScene(blur_px=blur, texture_scale=ts)
        row: dict[str, Any] = {"lookup": lookup, "supersample": ss, "blur_px": blur,
                               "texture_scale": ts, "boxes": []}  # fmt: skip
        for f in fractions:
            d = plane_departure(scene, half, f, supersample=ss, lookup=lookup,
                                renders=args.renders)  # fmt: skip
            row["boxes"].append({"fraction": f, "renders": args.renders,
                                 "rms": dict(zip(DOFS, d.tolist(), strict=True))})  # fmt: skip
            print(f"{spec} box {f:g}: " + ", ".join(f"{k} {v:.3g}" for k, v in zip(DOFS, d, strict=True)),
                  flush=True)  # fmt: skip
        out["variants"].append(row)
    out["units"] = {d: ("mm" if d in ("x", "y", "z") else "deg") for d in DOFS}
    out["provenance"] = record.finish()
    if args.json:
        write_json_atomic(Path(args.json), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
