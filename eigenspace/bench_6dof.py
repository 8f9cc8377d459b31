"""Benchmark cases beyond 3 DOF (``python -m eigenspace.bench --case scattered|conditioning``).

Synthetic ground truth: a textured plane seen by a pinhole camera from 120 mm
(:func:`eigenspace.synthetic.plane_windows`), 8-bit with sigma = 2 grey
levels of noise.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from . import synthetic as syn
from .learning import fit
from .timing import median_time

#: The 6-DOF box of issue 18 (x, y, z mm; rx, ry, rz deg).
BOX_6DOF = (5.0, 5.0, 5.0, 3.0, 3.0, 5.0)
#: Issue 18's speed targets for the scattered case: (figure, at most, unit).  The fit
#: covers PCA and both networks (the acquisition is the rig's, measured by ``bench rig``).
SCATTERED_TARGETS = (("fit_s", 300.0, "s"), ("locate_ms", 2.0, "ms"))


def _render_u8(
    tex: np.ndarray, q: np.ndarray, window: int, cam: syn.PlaneCamera, seed: int, chunk: int = 256
) -> np.ndarray:
    """8-bit noisy plane windows (sigma 2), rendered in chunks (no float64 set in memory)."""
    out = np.empty((len(q), window, window), dtype=np.uint8)
    for s in range(0, len(q), chunk):
        out[s : s + chunk] = syn.to_sensor(
            syn.plane_windows(tex, q[s : s + chunk], window, camera=cam, supersample=1, order=1),
            noise_sigma=2.0,
            seed=seed + s,
        )
    return out


def bench_scattered(samples: int, window: int, trials: int, seed: int) -> dict[str, Any]:
    """Scattered 6-DOF learning: fit time of ``samples`` Sobol poses, locate time, accuracy.

    A textured plane seen from 120 mm (0.1 mm per pixel at q = 0) over the
    box :data:`BOX_6DOF`, K = 40, Gaussian prefilter 2 px; test poses inside
    80% of the box.  Rendered without supersampling and with bilinear texture
    interpolation (learning and test images alike) so that 8192 windows of
    256 px render in minutes.
    """
    from .scattered import InverseNetwork, RbfManifold, sobol_poses

    cam = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.1)
    tex = syn.texture(1024, seed=seed + 30, blur_px=3.0)
    half = np.array(BOX_6DOF)
    q = sobol_poses(samples, BOX_6DOF, seed=seed)
    t0 = time.perf_counter()
    learn = _render_u8(tex, q, window, cam, seed + 31)
    render_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    model = fit(learn, poses=q, dims=40, prefilter={"kind": "gaussian", "sigma_px": 2.0})
    fit_s, fit_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    del learn
    poses = np.asarray(model.poses)
    t0, c0 = time.perf_counter(), time.process_time()
    RbfManifold.fit(poses, model.grid_points)
    forward_s, forward_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    InverseNetwork.fit(model.grid_points, poses)
    inverse_s, inverse_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    rng = np.random.default_rng(seed + 32)
    qt = rng.uniform(-0.8, 0.8, (trials, 6)) * half
    test = _render_u8(tex, qt, window, cam, seed + 33)
    out: dict[str, Any] = {
        "case": "scattered",
        "dofs": ["x", "y", "z", "rx", "ry", "rz"],
        "units": ["mm", "mm", "mm", "deg", "deg", "deg"],
        "box": list(BOX_6DOF),
        "samples": samples,
        "window_px": window,
        "dims": 40,
        "trials": trials,
        "render_s": render_s,
        "fit_s": fit_s,
        "fit_cpu_s": fit_cpu_s,
        "forward_network_s": forward_s,
        "forward_network_cpu_s": forward_cpu_s,
        "inverse_network_s": inverse_s,
        "inverse_network_cpu_s": inverse_cpu_s,
    }
    n = len(test)
    for search in ("index", "inverse"):
        c0 = time.process_time()
        locs = [model.locate(im, search=search) for im in test]  # type: ignore[arg-type]
        locate_cpu_ms = (time.process_time() - c0) / n * 1e3
        c0 = time.process_time()
        locs32 = [model.locate(im, search=search, precision="float32") for im in test]  # type: ignore[arg-type]
        locate32_cpu_ms = (time.process_time() - c0) / n * 1e3
        q64 = np.array([loc.q for loc in locs])
        err = np.abs(q64 - qt)
        out[search] = {
            "locate_ms": median_time(
                lambda i, s=search: model.locate(test[i % n], search=s),  # type: ignore[misc]
                max(20, 3 * n),
            ),
            "locate_cpu_ms": locate_cpu_ms,
            # the float32 arithmetic of bench dof-timing's locate, on the same images
            "locate_float32_ms": median_time(
                lambda i, s=search: model.locate(test[i % n], search=s, precision="float32"),  # type: ignore[misc]
                max(20, 3 * n),
            ),
            "locate_float32_cpu_ms": locate32_cpu_ms,
            "float32_max_q_difference": np.abs(
                np.array([loc.q for loc in locs32]) - q64
            ).max(axis=0).tolist(),
            "mean_abs_error": err.mean(axis=0).tolist(),
            "median_abs_error": np.median(err, axis=0).tolist(),
            "in_range_fraction": float(np.mean([loc.in_range for loc in locs])),
            "predicted_std": np.mean(
                [loc.std for loc in locs if loc.std is not None], axis=0
            ).tolist(),
        }
    return out


def bench_conditioning(seed: int) -> dict[str, Any]:
    """What a window can tell apart in 6 DOF: the image Jacobian at q = 0 against window size.

    For a textured plane at 120 mm (0.1 mm per pixel at the window's centre),
    J = d(image)/dq by central differences of the exact renderer (grey levels
    per mm or deg), for windows of 64 to 384 px.  Reported: the condition
    number of J with each column in its unit (1 mm ~ 1 deg) and the
    Cramer-Rao standard deviation per DOF for white sensor noise sigma = 2
    (sigma^2 (J^T J)^-1).
    """
    cam = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.1)
    tex = syn.texture(1024, seed=seed + 30, blur_px=3.0)
    rows = []
    for window in (64, 128, 256, 384):
        h = np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.01])
        cols = []
        for a in range(6):
            dq = np.zeros((2, 6))
            dq[0, a], dq[1, a] = h[a], -h[a]
            im = syn.plane_windows(tex, dq, window, camera=cam, supersample=2)
            cols.append(((im[0] - im[1]) / (2 * h[a])).reshape(-1))
        jc = np.array(cols).T
        sv = np.linalg.svd(jc, compute_uv=False)
        crb = np.sqrt(4.0 * np.diag(np.linalg.inv(jc.T @ jc)))  # sigma = 2 grey levels
        rows.append(
            {"window_px": window, "condition": float(sv[0] / sv[-1]), "crb_std": crb.tolist()}
        )
    return {
        "case": "conditioning",
        "dofs": ["x", "y", "z", "rx", "ry", "rz"],
        "units": ["mm", "mm", "mm", "deg", "deg", "deg"],
        "mm_per_px": cam.mm_per_px,
        "height_mm": cam.height_mm,
        "rows": rows,
    }
