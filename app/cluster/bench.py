"""``eigenservo bench cluster``: the learning stage on a Dask cluster against the local pool.

Measured here (one run; timings on a shared machine say its load average):

* local-cluster start overhead: ``open_cluster("local:N")`` until the client
  has its N workers (the first cluster of a process, which starts the fork
  server, and a second one), the rig-world registration on them, and the stop;
* per-image render cost (CPU seconds, one process) and per-chunk PCA costs
  (normalise one chunk; one streamed product with it);
* equality: a model learned on ``local:N`` against ``eigenservo learn``'s
  local path on the same config (eigenvalues relative, eigenvectors up to
  sign, positioning errors of the same trials in mm);
* full size (each side in its own process, so that its peak RSS is its own):
  M images through ``--cluster local:N`` (driver and worker peak RSS, wall) and
  the local process pool's acquisition of the same images (the local fit of
  20,000 windows of 256 px needs ~26 GB, ``local_fit_full``, and is not run);
* the wall-time pair: ``ratio_images`` images learned completely (acquisition
  and fit) on ``local:N`` and by the engine's local path (process pool and
  in-memory fit), each in its own process;
* a scaling model for 10^5 and 10^6 images on 8, 32 and 128 workers from the
  measured costs.

Targets (issue 13) with met/missed computed: driver peak RSS <= 2 GB, wall
within 15% of the local pool, eigenvalues 1e-5 relative, eigenvectors 1e-4
up to sign, positioning identical to 1e-6 mm, start overhead <= 5 s.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ClusterBenchConfig", "add_arguments", "run", "scaling_model"]

RESULTS_DIR = Path(__file__).resolve().parents[2] / "results"
#: The local side of the wall-time pair holds the normalised images in memory
#: (``eigenspace.fit``: about 2.5 x 8 M N bytes); past this it is refused.
LOCAL_FIT_MAX_BYTES = 6 << 30
#: Bytes per pixel of the local in-memory fit (``eigenspace.fit``, 2.5 float64 copies).
LOCAL_FIT_FACTOR = 20
TARGETS = {
    "driver_peak_rss_gb": 2.0,
    "full_acquire_ratio_vs_local_pool": 1.15,
    "wall_ratio_vs_local_pool": 1.15,
    "eigenvalues_rel": 1e-5,
    "eigenvectors_abs": 1e-4,
    "positioning_mm": 1e-6,
    "start_overhead_s": 5.0,
}


@dataclass(frozen=True)
class ClusterBenchConfig:
    """What the cluster bench runs.

    Attributes
    ----------
    images : int
        M of the full-size run (a near-square x, y grid with exactly M points).
    window_px : int
        Window side of the full-size run [px].
    supersample : int or None
        Render supersampling of the full-size run (None: the rig's default).
    workers : int
        N of ``local:N`` and of the local pool.
    equality_grid, equality_window_px : int
        The equality run: an n x n pcb grid at that window (10^4 images select
        the randomised solver on both sides; fewer, the Gram solver).
    trials : int
        Positioning trials compared between the two equality models.
    ratio_images : int or None
        M of the wall-time pair (the whole learning stage on the cluster and
        on the local path, same window); None = ``images``.  It must fit the
        local in-memory fit (:data:`LOCAL_FIT_MAX_BYTES`).  The driver's peak
        RSS is measured on ``images``.
    full : bool
        Run the full-size pair (heavy).
    """

    images: int = 20_000
    window_px: int = 256
    supersample: int | None = None
    workers: int = 2
    equality_grid: int = 100
    equality_window_px: int = 32
    trials: int = 30
    ratio_images: int | None = None
    full: bool = True

    def __post_init__(self) -> None:
        for name in ("images", "window_px", "workers", "equality_grid", "equality_window_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        m2 = self.ratio_images or self.images
        if self.full and LOCAL_FIT_FACTOR * m2 * self.window_px**2 > LOCAL_FIT_MAX_BYTES:
            raise ValueError(
                f"ratio_images={m2} at {self.window_px} px is too large for the local "
                f"in-memory fit of the wall-time pair (choose --ratio-images <= "
                f"{LOCAL_FIT_MAX_BYTES // (LOCAL_FIT_FACTOR * self.window_px**2)})"
            )


def _grid_for(m: int) -> tuple[int, ...]:
    """A grid of exactly m points over (x, y), or (x, y, theta) when no 2-D one fits.

    The most square factorisation with 3..129 samples per DOF (``LearnConfig``'s
    limits): 20,000 images are 25 x 25 x 32 over x, y, theta.
    """
    ok = range(3, 130)
    two = [(a, m // a) for a in ok if m % a == 0 and m // a in ok and a <= m // a]
    if two:
        return two[-1]
    three = [
        (a, b, m // (a * b))
        for a in ok
        for b in ok
        if a <= b and m % (a * b) == 0 and b <= m // (a * b) <= 129
    ]
    if not three:
        raise ValueError(f"images={m} has no grid of 3..129 samples per DOF over 2 or 3 DOFs")
    return min(three, key=lambda g: g[2] - g[0])


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # Linux: KiB


def _learn_config(grid: tuple[int, ...], window_px: int, supersample: int | None, workers: int):
    from app.experiments.learning import learn_config_for_scene

    dofs = ("x", "y") if len(grid) == 2 else ("x", "y", "theta")
    half = (0.01, 0.01) if len(grid) == 2 else (0.01, 0.01, math.radians(10.0))
    return learn_config_for_scene(
        "pcb", dofs=dofs, half_range=half, grid=grid, window_px=window_px, dims=15,
        workers=workers, supersample=supersample, threshold_images=30,
    )  # fmt: skip


# ---------------------------------------------------------------- measurements


def start_overhead(workers: int) -> dict[str, float]:
    """Seconds to start ``local:N`` (client up, N workers), register the rig world, stop.

    Twice: the first cluster of a process also starts the fork server its
    workers fork from (and imports the workers' modules there); a second one
    reuses it.
    """
    import rig

    from .address import open_cluster
    from .render import RigWorldPlugin

    out: dict[str, float] = {}
    for run in ("", "warm_"):
        t0 = time.perf_counter()
        with open_cluster(f"local:{workers}") as client:
            t1 = time.perf_counter()
            client.register_plugin(RigWorldPlugin(rig.RigConfig(scene="pcb", window_px=64)))
            t2 = time.perf_counter()
        out[f"{run}start_s"] = t1 - t0
        out[f"{run}world_setup_s"] = t2 - t1
        out[f"{run}stop_s"] = time.perf_counter() - t2
    return out


def unit_costs(window_px: int, supersample: int | None, block: int) -> dict[str, float]:
    """CPU seconds per rendered image and per PCA chunk operation, in this process."""
    import rig
    from eigenspace.normalize import Prefilter
    from rig.acquire import render_block

    from .outofcore import _normalize_block

    kw: dict[str, Any] = {"scene": "pcb", "window_px": window_px}
    if supersample is not None:
        kw["supersample"] = supersample
    rng = np.random.default_rng(0)
    qs = np.zeros((12, 4))
    qs[:, :2] = rng.uniform(-0.01, 0.01, (12, 2))
    with rig.World(rig.RigConfig(**kw)) as w:
        render_block(w, qs[:2])
        c0 = time.process_time()
        imgs = render_block(w, qs[2:])
        render = (time.process_time() - c0) / 10
    chunk = np.resize(imgs, (block, window_px, window_px))
    pf = Prefilter("gaussian", 1.0)
    n = window_px * window_px
    c0 = time.process_time()
    x32 = _normalize_block(chunk.reshape(block, n), (window_px, window_px), pf, np.float32)
    norm = time.process_time() - c0
    omega = rng.standard_normal((n, 25)).astype(np.float32)
    c0 = time.process_time()
    for _ in range(3):
        y = x32 @ omega
        _ = x32.T @ y
    product = (time.process_time() - c0) / 6
    return {
        "render_cpu_s_per_image": render,
        "chunk_images": block,
        "normalize_cpu_s_per_chunk": norm,
        "product_cpu_s_per_chunk": product,
    }


def _compare(a: Any, b: Any) -> dict[str, float]:
    ev = float(np.max(np.abs(b.eigenvalues / a.eigenvalues - 1.0)))
    va = a.eigenvectors.reshape(a.dims, -1).astype(np.float64)
    vb = b.eigenvectors.reshape(b.dims, -1).astype(np.float64)
    s = np.sign(np.sum(va * vb, axis=1))
    s[s == 0] = 1.0
    vec = float(np.max(np.abs(va - s[:, None] * vb)))
    return {"eigenvalues_rel": ev, "eigenvectors_abs": vec}


def equality(cfg: ClusterBenchConfig, folder: Path) -> dict[str, Any]:
    """The cluster model against the local one on one config, and positioning on the same trials."""
    from app.experiments.config import PositionConfig
    from app.experiments.learning import learn, load_model
    from app.experiments.positioning import position

    from .engine import learn_on_cluster
    from .outofcore import solver_for

    g = cfg.equality_grid
    lcfg = _learn_config((g, g), cfg.equality_window_px, cfg.supersample, cfg.workers)
    t0 = time.perf_counter()
    local = learn(lcfg, out=folder / "local.npz")
    t_local = time.perf_counter() - t0
    t0 = time.perf_counter()
    learn_on_cluster(lcfg, f"local:{cfg.workers}", out=folder / "cluster.npz", work_dir=folder)
    t_cluster = time.perf_counter() - t0
    out: dict[str, Any] = {
        "images": g * g,
        "window_px": cfg.equality_window_px,
        "solver": solver_for(g * g),
        "local_learn_s": t_local,
        "cluster_learn_s": t_cluster,
        **_compare(local.model, load_model(folder / "cluster.npz").model),
    }
    pc = PositionConfig(trials=cfg.trials, workers=1)
    ra = position(load_model(folder / "local.npz"), pc)
    rb = position(load_model(folder / "cluster.npz"), pc)
    qa = np.array([r.q_end for r in ra.records])
    qb = np.array([r.q_end for r in rb.records])
    out["trials"] = cfg.trials
    out["positioning_mm"] = float(np.max(np.abs(qa[:, :3] - qb[:, :3])) * 1e3)
    out["positioning_rad"] = float(np.max(np.abs(qa[:, 3] - qb[:, 3])))
    return out


def _worker_peak_rss_gb(dask_worker: Any = None) -> float:
    return _peak_rss_gb()


def _child(side: str, cfg: ClusterBenchConfig, folder: Path, m: int) -> dict[str, Any]:
    """One side of M images, in this (child) process: its wall, stages and peak RSS.

    ``side``: ``"cluster"`` (the whole learning stage on ``local:N``),
    ``"local"`` (the engine's local path: process pool and in-memory fit) or
    ``"local-acquire"`` (the process pool's acquisition only).
    """
    grid = _grid_for(m)
    lcfg = _learn_config(grid, cfg.window_px, cfg.supersample, cfg.workers)
    t0 = time.perf_counter()
    workers_gb: list[float] | None = None
    if side == "cluster":
        from .address import open_cluster
        from .engine import learn_on_cluster

        with open_cluster(f"local:{cfg.workers}") as client:
            t0 = time.perf_counter()  # the start overhead is measured on its own
            res = learn_on_cluster(
                lcfg, f"local:{cfg.workers}", out=folder / "cluster-full.npz", work_dir=folder,
                client=client,
            )  # fmt: skip
            workers_gb = sorted(client.run(_worker_peak_rss_gb).values())
        stages: dict[str, float | None] = {"acquire_s": res.acquire_s, "fit_s": res.fit_s}
    elif side == "local":
        from app.experiments.learning import learn

        res = learn(lcfg, out=folder / "local-full.npz")
        stages = {"acquire_s": res.acquire_s, "fit_s": res.fit_s}
    else:
        import rig
        from app.experiments.learning import grid_points, rig_config, to_full_q

        qs = to_full_q(grid_points(lcfg), lcfg.dofs)
        imgs = rig.acquire(rig_config(lcfg), qs, workers=cfg.workers)
        assert imgs.shape == (m, cfg.window_px, cfg.window_px)
        stages = {"acquire_s": time.perf_counter() - t0, "fit_s": None}
    return {
        "side": side,
        "images": m,
        "grid": list(grid),
        "wall_s": time.perf_counter() - t0,
        **stages,
        "driver_peak_rss_gb": _peak_rss_gb(),
        "worker_peak_rss_gb": workers_gb,
        "load_average_end": os.getloadavg()[0],
    }


def _run_child(side: str, cfg: ClusterBenchConfig, folder: Path, m: int) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "app.cluster.bench", "--child", side, "--images", str(m),
           "--config", json.dumps(asdict(cfg)), "--folder", str(folder)]  # fmt: skip
    # the 1-minute load average every 5 s while the child runs: a wall time on a shared
    # machine is read beside the load it met
    loads = [os.getloadavg()[0]]
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True)
        while True:
            try:
                proc.wait(timeout=5.0)
                break
            except subprocess.TimeoutExpired:
                loads.append(os.getloadavg()[0])
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        raise RuntimeError(f"bench child {side} failed:\n{stderr[-3000:]}")
    res = dict(json.loads(stdout.strip().splitlines()[-1]))
    res["load_average_mean"] = sum(loads) / len(loads)
    res["load_average_max"] = max(loads)
    return res


def scaling_model(
    costs: dict[str, float], *, window_px: int, dims: int = 15, blocks: int = 8,
    start_s: float = 5.0, pass_latency_s: float = 0.5,
) -> list[dict[str, Any]]:  # fmt: skip
    """Time and memory of learning 10^5 and 10^6 images on 8, 32 and 128 workers.

    Model: workers are single cores; render time = M r / W; the randomised PCA
    (M >= 10^4) runs 2 normalising passes (cost n per chunk) and 11 streamed
    products (cost p per chunk) over M / c chunks, spread over W workers, plus
    a scheduling latency per pass (``pass_latency_s``, assumed, not measured); the
    driver's thin QR factorisations cost O(M (K + 10)^2) each (at an assumed 5 GFlop/s).
    Render and chunk costs are the measured single-process CPU seconds, so the model
    assumes one uncontended core per worker and a network that keeps up.  Memory: driver 4 (M + 2 N)(K + 10) + 8 M K (1 + b^2)
    bytes; disk (or cluster memory) M N uint8 images + 4 M N float32 rows.
    """
    n = window_px * window_px
    c = costs["chunk_images"]
    ell = dims + 10
    rows = []
    for m in (100_000, 1_000_000):
        chunks = math.ceil(m / c)
        for w in (8, 32, 128):
            render = m * costs["render_cpu_s_per_image"] / w
            waves = math.ceil(chunks / w)
            pca = waves * (2 * costs["normalize_cpu_s_per_chunk"]
                           + 11 * costs["product_cpu_s_per_chunk"]) + 13 * pass_latency_s  # fmt: skip
            qr = 10 * 2.0 * m * ell * ell / 5e9  # ~5 GFlop/s in the driver
            driver_b = 4 * (m + 2 * n) * ell + 8 * m * dims * (1 + blocks * blocks)
            rows.append({
                "images": m, "workers": w, "render_min": render / 60,
                "pca_min": (pca + qr) / 60, "total_min": (start_s + render + pca + qr) / 60,
                "driver_gb": driver_b / 1e9, "storage_gb": 5 * m * n / 1e9,
            })  # fmt: skip
    return rows


# ---------------------------------------------------------------- command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="small sizes for development: a 400-image pair at 64 px, a 15 x 15 "
                        "equality grid at 32 px")  # fmt: skip
    parser.add_argument("--images", type=int, default=20_000, help="M of the full-size run")
    parser.add_argument("--window", type=int, default=256, help="window of the full-size run [px]")
    parser.add_argument("--supersample", type=int, default=None,
                        help="render supersampling of the full-size run (default: the rig's)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="N of local:N and of the pool")
    parser.add_argument("--trials", type=int, default=30, help="positioning trials compared")
    parser.add_argument("--equality-grid", type=int, default=100,
                        help="n of the n x n equality run (n >= 100: the randomised solver)")  # fmt: skip
    parser.add_argument("--ratio-images", type=int, default=None,
                        help="M of the wall-time pair, learned completely on both sides "
                        "(default: --images; it must fit the local in-memory fit)")  # fmt: skip
    parser.add_argument("--json", metavar="PATH", help="where to write the results JSON "
                        "(default results/cluster.json; --quick: results/cluster_quick.json)")  # fmt: skip
    parser.add_argument("--table", metavar="JSON",
                        help="print the README's scaling table from a results JSON and exit")  # fmt: skip
    parser.add_argument("--finish", metavar="PARTIAL",
                        help="write the results file of a stopped run from its partial file")  # fmt: skip
    parser.add_argument("--resume", metavar="PARTIAL",
                        help="continue a stopped run from its partial file: its config, the "
                        "stages it has; the others are run")  # fmt: skip
    parser.add_argument("--rerun", metavar="STAGES", default="",
                        help="with --resume: stages to measure again (comma-separated, e.g. "
                        "start after a change to the cluster's start)")  # fmt: skip
    parser.add_argument("--skip-pair", action="store_true",
                        help="do not run the wall-time pair (--ratio-images) stages")  # fmt: skip
    parser.add_argument("--command", default="eigenservo bench cluster",
                        help="with --finish or --resume: the command the stopped run was "
                        "started with")  # fmt: skip
    parser.add_argument("--child", choices=("cluster", "local", "local-acquire"),
                        help=argparse.SUPPRESS)  # fmt: skip
    parser.add_argument("--config", help=argparse.SUPPRESS)
    parser.add_argument("--folder", help=argparse.SUPPRESS)


def _met(value: float | None, target: float) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return "met" if value <= target else "missed"


_STAGES = ("start", "costs", "cluster", "local_pool", "ratio_cluster", "ratio_local", "equality")


def _assemble(results: dict[str, Any], cfg: ClusterBenchConfig) -> None:
    """The scaling model, the ratios and the targets from the measured stages (any may be absent)."""
    results["scaling"] = scaling_model(
        results["costs"], window_px=cfg.window_px, start_s=results["start"]["start_s"]
    )
    eq = results.get("equality") or {}
    full = results.get("cluster")
    pool = results.get("local_pool")
    pair, pair_local = results.get("ratio_cluster"), results.get("ratio_local")
    # acquisition of the full size on both sides; the whole stage on the pair
    acq_ratio = full["acquire_s"] / pool["acquire_s"] if full and pool else None
    wall_ratio = pair["wall_s"] / pair_local["wall_s"] if pair and pair_local else None
    measured = {
        "driver_peak_rss_gb": full["driver_peak_rss_gb"] if full else None,
        # at full size only the acquisition has a local counterpart on this machine: the
        # local in-memory fit of 20,000 windows of 256 px needs ~26 GB (local_fit_full)
        "full_acquire_ratio_vs_local_pool": acq_ratio,
        "wall_ratio_vs_local_pool": wall_ratio,
        "eigenvalues_rel": eq.get("eigenvalues_rel"),
        "eigenvectors_abs": eq.get("eigenvectors_abs"),
        "positioning_mm": eq.get("positioning_mm"),
        "start_overhead_s": results["start"]["start_s"],
    }
    results["acquire_ratio_vs_local_pool"] = acq_ratio
    # why the whole stage is compared on the pair only: the local path's in-memory
    # fit of the full size against this machine's memory
    results["local_fit_full"] = {
        "images": cfg.images,
        "bytes_needed": LOCAL_FIT_FACTOR * cfg.images * cfg.window_px**2,
        "machine_bytes": os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"),
    }
    results["targets"] = {
        k: {"measured": measured[k], "target": t, "status": _met(measured[k], t)}
        for k, t in TARGETS.items()
    }


def finish_partial(partial: Path, command: str, out: Path) -> dict[str, Any]:
    """The results file of a run stopped after some stages, from its partial file.

    Each stage's figures are as that stage wrote them; the stages it did not
    reach are listed in ``provenance.stages_missing`` and their targets are
    "n/a".  The load figures are the 1-minute load averages recorded after each
    stage (the run's own sampler stopped with it).
    """
    from app.experiments.provenance import _git_commit
    from app.experiments.runs import write_json_atomic

    results = json.loads(partial.read_text())
    cfg = ClusterBenchConfig(**results["config"])
    if cfg.ratio_images in (None, cfg.images) and "cluster" in results:
        results["ratio_cluster"] = results["cluster"]
    _assemble(results, cfg)
    loads = [results["load_average_start"][0]] + [
        results[f"load_average_after_{st}"][0] for st in _STAGES
        if f"load_average_after_{st}" in results
    ]  # fmt: skip
    results["provenance"] = {
        "command": command,
        "date_utc": _dt.datetime.fromtimestamp(partial.stat().st_mtime, _dt.UTC).isoformat(
            timespec="seconds"
        ),
        "cpus": os.cpu_count(),
        "git_commit": _git_commit(),
        "loadavg_start": [round(v, 2) for v in results["load_average_start"]],
        "loadavg_1min_mean": round(sum(loads) / len(loads), 2),
        "loadavg_1min_max": round(max(loads), 2),
        "stages_missing": [st for st in _STAGES if st not in results],
        "quick": False,
        "images": cfg.images,
        "ratio_images": cfg.ratio_images or cfg.images,
        "trials": cfg.trials,
    }
    write_json_atomic(out, results)
    return results


def run(args: argparse.Namespace) -> int:
    if args.finish:
        res = finish_partial(
            Path(args.finish), args.command, Path(args.json or RESULTS_DIR / "cluster.json")
        )
        print(format_table(res))
        return 0
    if args.table:
        print(format_scaling(json.loads(Path(args.table).read_text())["scaling"]))
        return 0
    if args.child:
        cfg = ClusterBenchConfig(**json.loads(args.config))
        print(json.dumps(_child(args.child, cfg, Path(args.folder), args.images)))
        return 0
    resumed: dict[str, Any] = {}
    if args.resume:
        resumed = json.loads(Path(args.resume).read_text())
        cfg = ClusterBenchConfig(**resumed["config"])
        rerun = [st.strip() for st in args.rerun.split(",") if st.strip()]
        unknown = sorted(set(rerun) - set(_STAGES))
        if unknown:
            raise ValueError(f"--rerun: unknown stage(s) {', '.join(unknown)} "
                             f"(stages: {', '.join(_STAGES)})")  # fmt: skip
        for st in rerun:
            resumed.pop(st, None)
            resumed.pop(f"load_average_after_{st}", None)
        resumed.pop("provenance", None)
    elif args.quick:
        cfg = ClusterBenchConfig(images=400, window_px=64, supersample=args.supersample,
                                 workers=args.workers, equality_grid=15, equality_window_px=32,
                                 trials=min(args.trials, 10))  # fmt: skip
    else:
        cfg = ClusterBenchConfig(images=args.images, window_px=args.window,
                                 supersample=args.supersample, workers=args.workers,
                                 trials=args.trials, ratio_images=args.ratio_images,
                                 equality_grid=args.equality_grid)  # fmt: skip
    load0 = os.getloadavg()
    print(f"cluster bench: local:{cfg.workers} vs the local pool; load average "
          f"{load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f} on {os.cpu_count()} cores "
          "(wall times grow with load)", flush=True)  # fmt: skip
    from app.experiments.provenance import RunRecord, command_line
    from app.experiments.runs import write_json_atomic

    record = RunRecord(command_line("bench cluster", __file__))

    from .render import block_size

    path = (
        Path(args.json)
        if args.json
        else RESULTS_DIR / ("cluster_quick.json" if args.quick else "cluster.json")
    )
    partial = path.with_suffix(".partial.json")
    results: dict[str, Any] = {"config": asdict(cfg), "load_average_start": list(load0)}
    results.update(resumed)
    kept = [st for st in _STAGES if st in resumed]

    def _stage(name: str, run_it: Any) -> None:
        if name in results:  # measured by the run this one resumes
            return
        if args.skip_pair and name in ("ratio_cluster", "ratio_local"):
            return
        value = run_it()
        # each stage as it finishes, so that a long run that is stopped keeps what it measured
        results[name] = value
        results[f"load_average_after_{name}"] = list(os.getloadavg())
        write_json_atomic(partial, results)
        print(f"  {name}: done (load average {os.getloadavg()[0]:.1f})", flush=True)

    _stage("start", lambda: start_overhead(cfg.workers))
    block = block_size(cfg.images, cfg.window_px**2, cfg.workers)
    _stage("costs", lambda: unit_costs(cfg.window_px, cfg.supersample, block))
    with tempfile.TemporaryDirectory(prefix="bench-cluster-") as tmp:
        folder = Path(tmp)
        if cfg.full:
            # the heaviest first: a run stopped on a loaded machine keeps the driver's RSS;
            # the local pool's acquisition of the same images right after it, so that both
            # halves of the full-size comparison see about the same load
            m2 = cfg.ratio_images or cfg.images
            _stage("cluster", lambda: _run_child("cluster", cfg, folder, cfg.images))
            _stage("local_pool", lambda: _run_child("local-acquire", cfg, folder, cfg.images))
            if m2 != cfg.images:
                _stage("ratio_cluster", lambda: _run_child("cluster", cfg, folder, m2))
            elif "cluster" in results:
                results["ratio_cluster"] = results["cluster"]
            _stage("ratio_local", lambda: _run_child("local", cfg, folder, m2))
        _stage("equality", lambda: equality(cfg, folder))
    results["load_average_end"] = list(os.getloadavg())
    _assemble(results, cfg)
    results["provenance"] = record.finish(
        quick=bool(args.quick), images=cfg.images, ratio_images=cfg.ratio_images or cfg.images,
        trials=cfg.trials,
    )  # fmt: skip
    if kept:
        # the load over the whole measurement: the stopped run's loads after each of its
        # stages and through its children, with this run's samples
        prov = results["provenance"]
        loads = [resumed["load_average_start"][0], prov["loadavg_1min_mean"]] + [
            resumed[f"load_average_after_{st}"][0] for st in kept
            if f"load_average_after_{st}" in resumed
        ] + [resumed[st]["load_average_mean"] for st in kept
             if isinstance(resumed[st], dict) and "load_average_mean" in resumed[st]]  # fmt: skip
        prov["resumed_from"] = {"command": args.command, "stages": kept}
        prov["loadavg_start"] = [round(v, 2) for v in resumed["load_average_start"]]
        prov["loadavg_1min_mean"] = round(sum(loads) / len(loads), 2)
        prov["loadavg_1min_max"] = round(max(prov["loadavg_1min_max"], *loads), 2)
    skipped = [
        st for st in ("ratio_cluster", "ratio_local") if args.skip_pair and st not in results
    ]
    missing = [st for st in _STAGES if st not in results and st not in skipped]
    if skipped:
        results["provenance"]["stages_skipped"] = skipped
    if missing:
        results["provenance"]["stages_missing"] = missing
    print(format_table(results), flush=True)
    write_json_atomic(path, results)
    partial.unlink(missing_ok=True)
    print(f"results: {path}")
    return 0


def format_table(results: dict[str, Any]) -> str:
    """The bench's tables (targets, costs, scaling model) as text."""
    lines = [f"{'target':<28} {'measured':>12} {'target':>10}  status"]
    for k, t in results["targets"].items():
        v = t["measured"]
        lines.append(f"{k:<28} {'-' if v is None else f'{v:.3g}':>12} {t['target']:>10.3g}  "
                     f"{t['status']}")  # fmt: skip
    eq = results.get("equality")
    if eq:
        lines.append(f"equality run: {eq['images']} images of {eq['window_px']} px, {eq['solver']} "
                     f"solver, {eq['trials']} trials; learn local {eq['local_learn_s']:.1f} s, "
                     f"cluster {eq['cluster_learn_s']:.1f} s")  # fmt: skip
    if "cluster" in results:
        c = results["cluster"]
        wk = c.get("worker_peak_rss_gb") or []
        lines.append(f"full size: {c['images']} images, cluster wall {c['wall_s']:.0f} s (acquire "
                     f"{c['acquire_s']:.0f} s, fit {c['fit_s']:.0f} s), driver peak RSS "
                     f"{c['driver_peak_rss_gb']:.2f} GB, workers' peak RSS "
                     f"{', '.join(f'{v:.2f}' for v in wk) or '-'} GB")  # fmt: skip
    if "ratio_local" in results:
        r, q = results["ratio_cluster"], results["ratio_local"]
        lines.append(f"wall pair: {r['images']} images learned, cluster {r['wall_s']:.0f} s "
                     f"(acquire {r['acquire_s']:.0f} s, fit {r['fit_s']:.0f} s), local path "
                     f"{q['wall_s']:.0f} s (acquire {q['acquire_s']:.0f} s, fit {q['fit_s']:.0f} s, "
                     f"peak RSS {q['driver_peak_rss_gb']:.2f} GB)")  # fmt: skip
    if "local_pool" in results and results.get("acquire_ratio_vs_local_pool") is not None:
        p = results["local_pool"]
        lines.append(f"full-size acquisition: local pool {p['acquire_s']:.0f} s, cluster "
                     f"{results['cluster']['acquire_s']:.0f} s, ratio "
                     f"{results['acquire_ratio_vs_local_pool']:.2f}")  # fmt: skip
    s, co = results["start"], results["costs"]
    lines.append(f"local cluster start {s['start_s']:.2f} s (again {s.get('warm_start_s', math.nan):.2f} s), "
                 f"rig worlds {s['world_setup_s']:.2f} s, stop {s['stop_s']:.2f} s; render {co['render_cpu_s_per_image'] * 1e3:.1f} ms cpu/image; "
                 f"chunk of {co['chunk_images']}: normalise {co['normalize_cpu_s_per_chunk']:.3f} s, "
                 f"product {co['product_cpu_s_per_chunk']:.3f} s cpu")  # fmt: skip
    lines.append("")
    lines.append(format_scaling(results["scaling"]))
    return "\n".join(lines)


def format_scaling(rows: list[dict[str, Any]]) -> str:
    """The scaling model as a Markdown table."""
    out = ["| images | workers | render [min] | PCA [min] | total [min] | driver [GB] | "
           "images + rows on disk [GB] |", "|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in rows:
        out.append(f"| {r['images']:,} | {r['workers']} | {r['render_min']:.1f} | "
                   f"{r['pca_min']:.1f} | {r['total_min']:.1f} | {r['driver_gb']:.2f} | "
                   f"{r['storage_gb']:.0f} |")  # fmt: skip
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m app.cluster.bench", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
