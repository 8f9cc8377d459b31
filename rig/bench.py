"""Benchmark of the rig: acquisition, per-frame render time, supersampling choice, arm IK.

``python -m rig.bench`` (or ``eigenservo bench rig``) prints a table
(``--json OUT`` also writes the figures: ``frames``, ``acquire``, ``jitter``, ``arm6``). The
supersampling section measures, per factor, how well the window's
appearance interpolates between displacements one pixel apart: images along
a fine x sweep (noise off) are located by least squares between the two
bracketing 1-pixel-grid images; without area integration the window is a
step function of q (nearest-neighbour texture sampling, hard geometry edges)
and the sub-pixel error grows. The arm section checks the six-axis arm's
inverse kinematics against its forward kinematics over random displacements
in the 6-DOF learning box (+-5 mm, +-3, +-3, +-5 deg).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from typing import cast

import numpy as np

from . import arm6
from .acquire import acquire, default_workers
from .config import DEFAULT_SUPERSAMPLE, RigConfig, SceneName, scene_defaults
from .displacement import compose
from .frames import rotvec_from_matrix
from .robots import T_TOOL_CAMERA, Arm6Kinematics
from .world import World

__all__ = ["add_arguments", "arm_ik_accuracy", "grid_qs", "run"]

# half-ranges of the 6-DOF box: x, y, z [m], theta, rx, ry, rz [rad]
ARM_BOX = np.array([5e-3, 5e-3, 5e-3, 0.0, *np.radians([3.0, 3.0, 5.0])])


def grid_qs(scene: str) -> np.ndarray:
    """The paper's learning grid for ``scene``: (grid**m, m) displacements [m, rad]."""
    d = scene_defaults(scene)
    axes = [np.linspace(-h, h, d.grid) for h in d.half_range]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def time_frames(config: RigConfig, n: int = 40) -> tuple[float, float]:
    """Median wall time and mean CPU time [s] of move_to + window() at random poses in range.

    On the arm the poses are in the 6-DOF box :data:`ARM_BOX`.
    """
    d = scene_defaults(config.scene)
    rng = np.random.default_rng(0)
    with World(config) as w:
        w.window()
        ts = []
        c0 = time.process_time()
        for _ in range(n):
            if config.robot == "arm6":
                q = rng.uniform(-1, 1, 7) * ARM_BOX
            else:
                q = rng.uniform(-1, 1, len(d.dofs)) * np.array(d.half_range)
            t0 = time.perf_counter()
            w.move_to(q)
            w.window()
            ts.append(time.perf_counter() - t0)
        cpu = (time.process_time() - c0) / n
    return float(np.median(ts)), cpu


def arm_ik_accuracy(n: int, *, scene: str = "pcb", seed: int = 0) -> tuple[float, float, float]:
    """Worst camera-pose error of FK(IK(q)) over ``n`` random q in :data:`ARM_BOX`.

    Returns (translation [m], rotation [deg], mean IK time [s]).
    """
    rng = np.random.default_rng(seed)
    with World(RigConfig(scene=cast(SceneName, scene), robot="arm6", window_px=32)) as w:
        kin = w._kin
        assert isinstance(kin, Arm6Kinematics)
        T_ct = np.linalg.inv(T_TOOL_CAMERA)
        worst_t = worst_r = 0.0
        t_ik = 0.0
        for _ in range(n):
            T_want = compose(rng.uniform(-1, 1, 7) * ARM_BOX, kin.T_world_camera0, kin.pivot)
            t0 = time.perf_counter()
            j = arm6.ik(T_want @ T_ct)
            t_ik += time.perf_counter() - t0
            T = arm6.fk(j) @ T_TOOL_CAMERA
            worst_t = max(worst_t, float(np.linalg.norm(T[:3, 3] - T_want[:3, 3])))
            dr = np.linalg.norm(rotvec_from_matrix(T_want[:3, :3].T @ T[:3, :3]))
            worst_r = max(worst_r, float(np.degrees(dr)))
    return worst_t, worst_r, t_ik / n


def render_jitter(scene: str, factor: int, *, steps: int = 26, step_m: float = 0.02e-3) -> float:
    """Position-equivalent roughness [m] of the window along a fine x sweep (noise off).

    Each pixel's radiance over a 0.5 mm sweep is fitted by a cubic in x; the RMS
    residual divided by the RMS slope dI/dx is the displacement that the
    rendering's staircase (nearest-neighbour texels, pixel-centre rasterising)
    is worth. Area integration (supersampling) shrinks it.
    """
    cfg = RigConfig(
        scene=cast(SceneName, scene),
        supersample=factor,
        noise=False,
        window_px=scene_defaults(scene).window_px,
    )
    rows = []
    with World(cfg) as w:
        for k in range(steps):
            w.move_to([k * step_m + 0.0013, 0.0, 0.0, 0.0])
            rows.append(w._window_radiance().ravel() * 255.0)
    img = np.array(rows)
    x = np.arange(steps) * step_m
    V = np.vander(x - x.mean(), 4)
    coef = np.linalg.lstsq(V, img, rcond=None)[0]
    resid = img - V @ coef
    return float(np.sqrt(np.mean(resid**2)) / np.sqrt(np.mean(coef[2] ** 2)))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--workers", type=int, default=None, help="processes for acquisition (default: all cores)"
    )
    parser.add_argument("--quick", action="store_true", help="skip the full-size acquisitions")
    parser.add_argument("--factors", default="1,2,3,4", help="supersampling factors to measure")
    parser.add_argument("--json", metavar="OUT", help="also write the figures as JSON here")
    parser.add_argument(
        "--robots", default="scara,arm6", help="scara,arm6: also the six-axis arm's frames and IK"
    )
    parser.add_argument(
        "--ik-poses", type=int, default=10000, help="random poses for the arm's IK accuracy"
    )


def _cpu_all() -> float:
    """CPU seconds of this process plus its finished children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def run(args: argparse.Namespace) -> int:
    workers = args.workers or default_workers()

    def row(what: str, value: str, note: str = "") -> None:
        print(f"{what:<48} {value:>12}  {note}", flush=True)

    print(
        f"rig benchmark: {workers} worker processes, default supersample {DEFAULT_SUPERSAMPLE}, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times grow with load)"
    )
    row("measurement", "value", "notes")
    out: dict[str, object] = {
        "workers": workers,
        "supersample_default": DEFAULT_SUPERSAMPLE,
        "loadavg_start": list(os.getloadavg()),
    }
    frames: list[dict[str, object]] = []
    acquired: list[dict[str, object]] = []
    jitters: list[dict[str, object]] = []
    for scene, win in (("socket", 96), ("pcb", 128), ("hole-slot", 128)):
        t, cpu = time_frames(RigConfig(scene=cast(SceneName, scene), window_px=win))
        frames.append({"scene": scene, "window_px": win, "wall_ms": t * 1e3, "cpu_ms": cpu * 1e3})
        note = f"cpu {cpu * 1e3:.1f} ms" + (
            "; tracking budget 33 ms incl. locate" if win == 96 else ""
        )
        row(f"frame: move_to + window() {win}x{win} ({scene})", f"{t * 1e3:.1f} ms", note)
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    if "arm6" in robots:
        arm_frames: list[dict[str, object]] = []
        for scene, win in (("socket", 96), ("pcb", 128), ("hole-slot", 128)):
            t, cpu = time_frames(
                RigConfig(scene=cast(SceneName, scene), window_px=win, robot="arm6")
            )
            arm_frames.append(
                {"scene": scene, "window_px": win, "wall_ms": t * 1e3, "cpu_ms": cpu * 1e3}
            )
            what = f"arm6 frame: move_to + window() {win}x{win} ({scene})"
            row(what, f"{t * 1e3:.1f} ms", f"cpu {cpu * 1e3:.1f} ms")
        arm: dict[str, object] = {"frames": arm_frames}
        if args.ik_poses > 0:
            et, er, t_ik = arm_ik_accuracy(args.ik_poses)
            note = (
                f"worst of {args.ik_poses} random q in the 6-DOF box; IK {t_ik * 1e6:.0f} us each"
            )
            row("arm6 IK: camera position error FK(IK(q))", f"{et * 1e6:.2e} um", note)
            row(
                "arm6 IK: camera rotation error FK(IK(q))",
                f"{er:.2e} deg",
                "target 1 um, 0.001 deg",
            )
            arm["ik"] = {
                "poses": args.ik_poses, "max_position_error_um": et * 1e6,
                "max_rotation_error_deg": er, "ik_us": t_ik * 1e6,
            }  # fmt: skip
        out["arm6"] = arm
    if not args.quick:
        for scene, target in (("pcb", 15.0), ("hole-slot", None), ("socket", 60.0)):
            qs = grid_qs(scene)
            d = scene_defaults(scene)
            t0, c0 = time.perf_counter(), _cpu_all()
            imgs = acquire(
                RigConfig(scene=cast(SceneName, scene), window_px=d.window_px), qs, workers=workers
            )
            dt, cpu = time.perf_counter() - t0, _cpu_all() - c0
            note = f"cpu {cpu:.1f} s all processes" + (
                f"; target <= {target:.0f} s" if target else ""
            )
            row(f"acquire {len(qs)} x {d.window_px}x{d.window_px} ({scene})", f"{dt:.1f} s", note)
            assert imgs.shape[0] == len(qs)
            acquired.append(
                {"scene": scene, "images": len(qs), "window_px": d.window_px, "wall_s": dt,
                 "cpu_s": cpu, "target_s": target}
            )  # fmt: skip
    for f in (int(s) for s in args.factors.split(",")):
        for scene in ("pcb", "hole-slot"):
            jit = render_jitter(scene, f)
            t, cpu = time_frames(
                RigConfig(scene=cast(SceneName, scene), supersample=f, window_px=128), n=15
            )
            note = f"frame {t * 1e3:.1f} ms (cpu {cpu * 1e3:.1f} ms)"
            row(f"supersample {f}: render jitter ({scene})", f"{jit * 1e6:.1f} um", note)
            jitters.append(
                {"scene": scene, "supersample": f, "jitter_um": jit * 1e6, "frame_ms": t * 1e3,
                 "cpu_ms": cpu * 1e3}
            )  # fmt: skip
    if args.json:
        out.update(frames=frames, acquire=acquired, jitter=jitters, quick=bool(args.quick))
        out["loadavg_end"] = list(os.getloadavg())
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
            fh.write("\n")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m rig.bench", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
