"""``eigenservo bench recorded``: learning sets from other software, locate start-up, video rate.

Three measurements (issue 15):

* ``accuracy`` — one simulated learning set (pcb, x, y over +-5 mm, 128 px)
  learned three ways: by the simulator's ``learn`` (acquire + fit), from the
  folder ``record`` writes (``learn --images``), and from a folder written by
  plain code that knows only the documented format (:func:`write_foreign_set`:
  its own PNG encoder, 16-bit grey and RGB images, shuffled rows, columns in
  another order, 6-decimal poses).  Each model locates the same noisy test
  images rendered at random displacements in 90% of the box; the foreign
  set's mean error must equal the simulated set's (within
  ``TARGETS["same_accuracy_mm"]``).
* ``startup`` — wall time of the whole ``eigenservo locate --model M.npz
  IMAGE`` command on one 128 px image (a subprocess, median of ``--reps``),
  beside an empty interpreter's, and what its imports cost (``python -X
  importtime``, cumulative per top-level package).
* ``video`` — ``eigenservo track --camera video.mp4`` on a 30 fps mp4v video
  of simulated frames (640 x 480, the window at the centre) moving on a known
  circle: the per-frame cycle (grab, decode, locate) against 1/30 s.
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TARGETS", "add_arguments", "run", "targets", "write_foreign_set"]

CASES = ("accuracy", "startup", "video")
#: The issue's targets: the foreign set's mean locate error equals the simulated set's within
#: this [mm]; the whole locate command within this wall time [s]; one video frame's cycle
#: within a 30 fps frame interval [ms].
TARGETS: dict[str, float] = {"same_accuracy_mm": 1e-3, "locate_wall_s": 1.0,
                             "video_cycle_ms": 1e3 / 30.0}  # fmt: skip
_WINDOW_PX = 128
_FRAME_HW = (480, 640)


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def _write_png(path: Path, image: np.ndarray) -> None:
    """A PNG by hand (zlib and struct, no imaging library): (H, W) uint16 grey or (H, W, 3) RGB."""
    if image.ndim == 2 and image.dtype == np.uint16:
        depth, colour, rows = 16, 0, image.astype(">u2")
    elif image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        depth, colour, rows = 8, 2, image
    else:
        raise ValueError(f"cannot write {image.dtype} {image.shape}")
    h, w = image.shape[:2]
    raw = b"".join(b"\x00" + rows[r].tobytes() for r in range(h))  # filter 0 on every row
    head = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", head)
                     + _png_chunk(b"IDAT", zlib.compress(raw, 6)) + _png_chunk(b"IEND", b""))  # fmt: skip


def write_foreign_set(
    folder: str | Path, images: np.ndarray, q_mm: np.ndarray, *, seed: int = 0
) -> Path:
    """Write a learning set as other software would, from the documented format alone.

    Rows in a random order; columns ``y_mm, file, x_mm``; poses with 6
    decimals; even rows 16-bit grey PNGs (8-bit values scaled by 257, as an
    8 -> 16 bit conversion does), odd rows RGB PNGs with equal channels; file
    names of its own.  Every PNG is encoded here (:func:`_write_png`), not by OpenCV.

    Parameters
    ----------
    folder : path
    images : ndarray of shape (M, H, W) uint8
    q_mm : ndarray of shape (M, 2)
        x, y of each image [mm].

    Returns
    -------
    Path
        ``poses.csv``.
    """
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    order = np.random.default_rng(seed).permutation(len(images))
    lines = ["y_mm,file,x_mm"]
    for k, i in enumerate(order):
        name = f"frame-{k + 1:04d}.png"
        img = images[i]
        if k % 2 == 0:
            _write_png(root / name, img.astype(np.uint16) * 257)
        else:
            _write_png(root / name, np.dstack([img] * 3))
        lines.append(f"{q_mm[i, 1]:.6f},{name},{q_mm[i, 0]:.6f}")
    path = root / "poses.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def _config(grid: int) -> Any:
    from .learning import learn_config_for_scene

    return learn_config_for_scene(
        "pcb", dofs=("x", "y"), half_range=(0.005, 0.005), grid=(grid, grid),
        window_px=_WINDOW_PX, dims=15, threshold_images=0, workers=1,
    )  # fmt: skip


def _fit_folder(folder: Path) -> Any:
    """``learn --images`` of a folder with its defaults (1 px Gaussian prefilter, 15-D)."""
    from .recorded import fit_recorded, read_set

    pre = {"kind": "gaussian", "sigma_px": 1.0}
    return fit_recorded(read_set(folder), dims=15, prefilter=pre, seed=0)


def _test_images(config: Any, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n noisy windows at displacements uniform in 90% of the box (noise apart from learning's)."""
    import rig

    from .learning import rig_config

    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.9, 0.9, (n, 2)) * np.asarray(config.half_range)
    out = []
    with rig.World(rig_config(config, noise_seed=1000 + seed)) as world:
        for x, y in q:
            world.move_to(np.array([x, y, 0.0, 0.0]), teleport=True)
            out.append(world.window())
    return np.stack(out), q


def _errors(model: Any, images: np.ndarray, q: np.ndarray) -> dict[str, Any]:
    from .stats import summary

    est = np.array([np.asarray(model.locate(img).q, float) for img in images])
    err = np.linalg.norm(est - q, axis=1) * 1e3
    return {"error_mm": summary(err), "estimates_mm": (est * 1e3).tolist()}


def bench_accuracy(grid: int, trials: int, seed: int, work: Path) -> dict[str, Any]:
    """The three models of one simulated set, located on the same test images."""
    from .learning import acquire_images, fit_images, grid_points
    from .recorded import write_set

    config = _config(grid)
    images = acquire_images(config)
    q = grid_points(config)
    write_set(work / "record", images, q, config.dofs)
    write_foreign_set(work / "foreign", images, q * 1e3, seed=seed)
    models = {
        "simulator": fit_images(config, images).model,
        "record": _fit_folder(work / "record"),
        "foreign": _fit_folder(work / "foreign"),
    }
    models["record"].save(work / "record.npz")
    test, q_true = _test_images(config, trials, seed)
    out: dict[str, Any] = {"grid": [grid, grid], "half_range_mm": [5.0, 5.0],
                           "window_px": _WINDOW_PX, "trials": trials}  # fmt: skip
    for name, model in models.items():
        out[name] = _errors(model, test, q_true)
    a = np.array(out["foreign"]["estimates_mm"])
    b = np.array(out["simulator"]["estimates_mm"])
    out["foreign_vs_simulator_max_mm"] = float(np.abs(a - b).max())
    for name in models:
        del out[name]["estimates_mm"]
    return out


def _wall(cmd: list[str], reps: int) -> dict[str, Any]:
    """Median wall time of ``reps`` runs of ``cmd`` (after one warm-up run), with the load."""
    import resource

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    subprocess.run(cmd, check=True, capture_output=True)
    times, cpus, loads = [], [], []
    for _ in range(reps):
        loads.append(os.getloadavg()[0])
        t0, c0 = time.perf_counter(), cpu()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
        cpus.append(cpu() - c0)
    # CPU time (user + system) is what the command costs on an idle machine; on a loaded
    # one its wall time is mostly waiting for a core
    return {"median_s": float(np.median(times)), "min_s": float(min(times)),
            "max_s": float(max(times)), "cpu_median_s": float(np.median(cpus)),
            "runs": len(times), "loadavg_1min": [round(v, 2) for v in loads]}  # fmt: skip


def _import_costs(cmd: list[str]) -> dict[str, float]:
    """Import time [ms] per package (``python -X importtime``), each where first imported
    from another package, cumulative (eigenspace's includes the scipy it imports first)."""
    err = subprocess.run([cmd[0], "-X", "importtime", *cmd[1:]], check=True,
                         capture_output=True, text=True).stderr  # fmt: skip
    rows: list[tuple[int, float, str]] = []
    for line in err.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, total, name = line.split("|", 2)
        if total.strip().isdigit():
            depth = (len(name) - len(name.lstrip()) - 1) // 2
            rows.append((depth, int(total) / 1e3, name.strip().split(".")[0]))
    costs: dict[str, float] = {}
    stack: list[tuple[int, str]] = []
    for depth, ms, pkg in reversed(rows):  # parents precede their children
        while stack and stack[-1][0] >= depth:
            stack.pop()
        if not stack or stack[-1][1] != pkg:
            costs[pkg] = costs.get(pkg, 0.0) + ms
        stack.append((depth, pkg))
    keep = ("numpy", "scipy", "cv2", "eigenspace", "app", "pybullet", "site")
    return {k: round(costs[k], 1) for k in keep if k in costs}


def bench_startup(model: Path, image: Path, reps: int) -> dict[str, Any]:
    """``eigenservo locate`` on one image as a subprocess, against an empty interpreter."""
    cmd = [sys.executable, "-m", "app.cli", "locate", "--model", str(model), str(image)]
    out = {"command": f"eigenservo locate --model {model.name} {image.name}",
           "locate": _wall(cmd, reps), "python": _wall([sys.executable, "-c", "pass"], reps),
           "imports_ms": _import_costs(cmd)}  # fmt: skip
    return out


def bench_video(grid: int, frames: int, work: Path, model: Path) -> dict[str, Any]:
    """``eigenservo track --camera video.mp4``: the cycle per frame against 30 fps."""
    import json

    import cv2

    import rig

    from .learning import rig_config

    config = _config(grid)
    path = work / "video.mp4"
    fh, fw = _FRAME_HW
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (fw, fh))
    truth = []
    with rig.World(rig_config(config)) as world:
        for k in range(frames):
            a = 2 * math.pi * k / frames
            q = np.array([0.003 * math.cos(a), 0.003 * math.sin(a)])
            world.move_to(np.array([*q, 0.0, 0.0]), teleport=True)
            frame = np.full((fh, fw), 40, np.uint8)
            y0, x0 = fh // 2 - _WINDOW_PX // 2, fw // 2 - _WINDOW_PX // 2
            frame[y0 : y0 + _WINDOW_PX, x0 : x0 + _WINDOW_PX] = world.window()
            writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
            truth.append(q)
    writer.release()
    out_json = work / "track.json"
    cmd = [sys.executable, "-m", "app.cli", "track", "--model", str(model), "--camera", str(path),
           "--json", str(out_json), "--run-dir", str(work / "track-run"), "--quiet"]  # fmt: skip
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    data = json.loads(out_json.read_text())
    est = np.array([[r["q"]["x_mm"], r["q"]["y_mm"]] for r in data["results"]])
    err = np.linalg.norm(est - np.array(truth)[: len(est)] * 1e3, axis=1)
    return {"frames": data["frames"], "source_fps": data["source_fps"],
            "frame_px": [fw, fh], "cycle_ms": data["cycle_ms"], "locate_ms": data["locate_ms"],
            "keeps_up": data["keeps_up"], "command_wall_s": wall, "loadavg_1min": load,
            "error_mm_mean": float(err.mean()), "error_mm_max": float(err.max())}  # fmt: skip


def _cpu(row: dict[str, Any]) -> str:
    v = row.get("cpu_median_s")
    return "not measured" if v is None else f"{v:.2f} s"


def targets(data: dict[str, Any]) -> list[tuple[str, bool | None, str, bool]]:
    """``(target, met or None, measured, is_timing)`` per target (rendered in the README)."""
    out: list[tuple[str, bool | None, str, bool]] = []
    acc = data.get("accuracy")
    tol = TARGETS["same_accuracy_mm"]
    if acc is not None:
        f, s = acc["foreign"]["error_mm"]["mean"], acc["simulator"]["error_mm"]["mean"]
        out.append((
            f"a set written by other software locates as the simulated set (mean error within "
            f"{tol:g} mm)", abs(f - s) <= tol,
            f"{f:.4f} mm vs {s:.4f} mm ({acc['trials']} images; estimates differ by at most "
            f"{acc['foreign_vs_simulator_max_mm']:.2g} mm)", False,
        ))  # fmt: skip
    st = data.get("startup")
    if st is not None:
        m = st["locate"]["median_s"]
        out.append((
            f"`locate` of one {_WINDOW_PX} px image: whole command <= {TARGETS['locate_wall_s']:g} s",
            m <= TARGETS["locate_wall_s"],
            f"median {m:.2f} s of {st['locate']['runs']}, CPU (user + system) "
            f"{_cpu(st['locate'])} (empty interpreter {st['python']['median_s']:.2f} s, CPU "
            f"{_cpu(st['python'])})", True,
        ))  # fmt: skip
    v = data.get("video")
    if v is not None:
        c = v["cycle_ms"]["median"]
        out.append((
            f"`track --camera video.mp4` keeps up with 30 fps (cycle <= "
            f"{TARGETS['video_cycle_ms']:.1f} ms)", c <= TARGETS["video_cycle_ms"],
            f"median {c:.1f} ms, p95 {v['cycle_ms']['p95']:.1f} ms over {v['frames']} frames "
            f"of {v['frame_px'][0]}x{v['frame_px'][1]} px", True,
        ))  # fmt: skip
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="OUT.json", help="also write the bench JSON here")
    parser.add_argument("--grid", type=int, default=15, help="learning samples per axis")
    parser.add_argument("--trials", type=int, default=200, help="test images (accuracy)")
    parser.add_argument("--reps", type=int, default=7, help="locate commands timed (startup)")
    parser.add_argument("--frames", type=int, default=300, help="video frames (video)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the test displacements")
    parser.add_argument("--only", help=f"comma-separated subset of {','.join(CASES)}")


def run(args: argparse.Namespace) -> int:
    from .provenance import RunRecord, command_line
    from .runs import write_json_atomic

    cases = CASES if not args.only else tuple(c.strip() for c in args.only.split(","))
    bad = [c for c in cases if c not in CASES]
    if bad:
        raise ValueError(f"unknown case(s) {', '.join(bad)} (choose from {', '.join(CASES)})")
    for name in ("grid", "trials", "reps", "frames"):
        if getattr(args, name) < 3:
            raise ValueError(f"--{name} must be >= 3, got {getattr(args, name)}")
    record = RunRecord(command_line("bench recorded", __file__))
    data: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="eigenservo-recorded-") as tmp:
        work = Path(tmp)
        model = work / "record.npz"
        if "accuracy" in cases or not model.exists():
            acc = bench_accuracy(args.grid, args.trials, args.seed, work)
            if "accuracy" in cases:
                data["accuracy"] = acc
                print("mean locate error: " + ", ".join(
                    f"{n} {acc[n]['error_mm']['mean']:.4f} mm"
                    for n in ("simulator", "record", "foreign")))  # fmt: skip
        if "startup" in cases:
            import cv2

            from .recorded import read_set

            image = work / "one.png"
            cv2.imwrite(str(image), read_set(work / "record").images[0])
            data["startup"] = bench_startup(model, image, args.reps)
            s = data["startup"]
            print(f"locate command: median {s['locate']['median_s']:.2f} s (python alone "
                  f"{s['python']['median_s']:.2f} s); imports (ms): {s['imports_ms']}")  # fmt: skip
        if "video" in cases:
            data["video"] = bench_video(args.grid, args.frames, work, model)
            v = data["video"]
            print(f"track --camera video.mp4: cycle median {v['cycle_ms']['median']:.1f} ms, "
                  f"p95 {v['cycle_ms']['p95']:.1f} ms over {v['frames']} frames")  # fmt: skip
    for desc, ok, measured, _ in targets(data):
        print(f"{desc}: {measured} -> {'met' if ok else 'MISSED'}")
    data["provenance"] = record.finish(trials=args.trials)
    if args.json:
        write_json_atomic(Path(args.json), data)
    return 0
