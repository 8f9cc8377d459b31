"""A stock ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1; one is killed mid-run."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import eigenspace
from app.experiments import learning as learn_mod

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask(*args: str, env: dict[str, str]) -> subprocess.Popen[bytes]:
    # the stock command line (`dask scheduler`, `dask worker`), as a user starts it
    cmd = ["dask", *args]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)


@pytest.mark.slow
def test_learn_through_tcp_scheduler_survives_a_killed_worker(tmp_path):
    from distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [_dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                   env=env)]  # fmt: skip
    try:
        for name in ("a", "b"):
            # no nanny: killing the process removes the worker (a nanny would restart it)
            procs.append(_dask("worker", address, "--nthreads", "1", "--no-nanny",
                               "--no-dashboard", "--name", name, env=env))  # fmt: skip
        victim = procs[2]
        with Client(address, timeout=30) as watcher:
            watcher.wait_for_workers(2, timeout=60)
            b_addr = next(a for a, w in watcher.scheduler_info()["workers"].items()
                          if w["name"] == "b")  # fmt: skip
            run_dir = tmp_path / "runs"
            learn = subprocess.Popen(
                [sys.executable, "-m", "app.cli", "learn", "--scene", "pcb", "--grid", "15,15",
                 "--window", "128", "--dims", "8", "--threshold-images", "10", "--workers", "1",
                 "--cluster", address, "--run-dir", str(run_dir), "--quiet"],
                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            )  # fmt: skip
            killed_mid_run = False
            deadline = time.monotonic() + 600
            while learn.poll() is None and time.monotonic() < deadline:
                held = watcher.has_what().get(b_addr, ())
                if any("eigenservo-render" in str(k) for k in held):
                    victim.kill()  # SIGKILL: its blocks in memory and its running task are lost
                    killed_mid_run = learn.poll() is None
                    break
                time.sleep(0.05)
            _, err = learn.communicate(timeout=600)
        assert killed_mid_run, "worker b never held a rendered block while the run was going"
        assert victim.wait(10) == -signal.SIGKILL
        assert learn.returncode == 0, err.decode()[-2000:]
    finally:
        for p in reversed(procs):
            _stop(p)
    model_file = next(run_dir.rglob("model.npz"))
    got = eigenspace.load(model_file)
    cfg = dataclasses.replace(learn_mod.config_of(got), cluster=None)
    ref = learn_mod.learn(cfg).model  # a clean run on the local path
    np.testing.assert_allclose(got.eigenvalues, ref.eigenvalues, rtol=1e-10)
    np.testing.assert_allclose(got.eigenvectors, ref.eigenvectors, rtol=0, atol=1e-10)
    np.testing.assert_allclose(got.grid_points, ref.grid_points, rtol=0, atol=1e-10)
    assert got.threshold == pytest.approx(ref.threshold, rel=1e-9)
    results = json.loads(next(run_dir.rglob("results.json")).read_text())
    assert results["images"] == 225
