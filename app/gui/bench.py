"""Loop rate of tracking with the viewer: no viewer, a non-rendering client, a browser.

    python -m app.gui.bench [--grid 7] [--window 64] [--speed 1cm/s] [--duration 6] [--reps 3]

Learns a small socket model once, then runs the same tracking job (real-time
pacing off, so the loop runs as fast as it can) under each condition below,
the conditions interleaved within every repetition (order rotated), and
prints the median loop rate (frames per wall-clock second of the whole loop:
render + locate + control + the GUI's per-frame hand-off) with the
slow-down against the matching no-viewer condition.

==========================  =====================================================
condition                   what runs
==========================  =====================================================
engine                      ``app.experiments.tracking`` without the GUI (as the CLI)
gui                         the GUI's tracking job, nobody connected
gui + ws client             plus :mod:`app.gui.wsclient` in its own process: it
                            receives every message and renders nothing (the
                            server's own cost of serving a viewer)
gui + browser               plus a headless Chromium page (WebGL in software,
                            SwiftShader, on the same cores)
pinned gui                  the server process on core A only, nobody connected
pinned gui + browser        server on core A, Chromium on core B (``taskset``):
                            the browser's rendering no longer takes the loop's
                            core, as when the user's browser runs on another
                            machine
==========================  =====================================================

The issue's target: one browser must not slow the loop by more than 10 %.
Also printed per condition: the loop thread's CPU per frame, the whole server
process's CPU per frame (all its threads: loop, view, viser's event loop),
the view thread's CPU per drawn frame, the browser's CPU (all Chromium
processes) in cores, and the CPU per wall-clock second of the server's threads
other than the loop (view thread, viser's event loop): the share of the GIL
the viewer takes from the loop, which, unlike the loop rate, hardly depends on
what else runs on the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .browser import CHROMIUM_ARGS, find_chromium, free_port

__all__ = ["CONDITIONS", "Run", "main"]

#: The conditions in table order, and the no-viewer condition each is compared with.
CONDITIONS: dict[str, str | None] = {
    "engine": None,
    "gui": "gui",
    "gui + ws client": "gui",
    "gui + browser": "gui",
    "pinned gui": "pinned gui",
    "pinned gui + browser": "pinned gui",
}


@dataclass(frozen=True)
class Run:
    """One tracking run under one condition.

    Attributes
    ----------
    hz : float
        Loop frames per wall-clock second (first to last frame).
    frames : int
        Loop frames.
    loop_cpu_ms : float
        CPU of the loop thread per frame [ms].
    proc_cpu_ms : float
        CPU of the whole server process per frame [ms] (all threads).
    view_cpu_ms : float
        CPU of the view thread per drawn frame [ms] (NaN if none drawn).
    drawn : int
        Frames the viewer drew during the run.
    browser_cores : float
        CPU of all Chromium processes during the run [cores] (0 without a browser).
    """

    @property
    def other_ms_per_s(self) -> float:
        """CPU of the server's threads other than the loop (view thread, viser's event
        loop, ...) per wall-clock second [ms/s]: what the viewer asks of the GIL."""
        return (self.proc_cpu_ms - self.loop_cpu_ms) * self.hz

    hz: float
    frames: int
    loop_cpu_ms: float
    proc_cpu_ms: float
    view_cpu_ms: float
    drawn: int
    browser_cores: float = 0.0


def _chromium_cpu_s() -> float:
    """CPU seconds used so far by all Chromium processes on this machine (from /proc)."""
    tck = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if b"chrom" not in f.read().split(b"\0")[0]:
                    continue
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return total / tck


def _all_threads_affinity(cpus: set[int]) -> None:
    """Set the CPU affinity of every thread of this process (new threads inherit it)."""
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(ProcessLookupError):
            os.sched_setaffinity(int(tid), cpus)


@contextlib.contextmanager
def _pinned(cpus: set[int] | None) -> Iterator[None]:
    if cpus is None:
        yield
        return
    before = os.sched_getaffinity(0)
    _all_threads_affinity(cpus)
    try:
        yield
    finally:
        _all_threads_affinity(before)


def _gui_run(app: Any) -> Run:
    d0, _, v0 = app.view_stats
    p0 = time.process_time()
    assert app.on_start_tracking(), "tracking did not start"
    assert app.wait_idle(600)
    cpu = time.process_time() - p0
    if app.state.errors:
        raise RuntimeError(app.state.errors[-1])
    r = app.loop_rate
    drawn = int(app.view_stats[0] - d0)
    view = 1e3 * (app.view_stats[2] - v0) / drawn if drawn else float("nan")
    return Run(r.mean_hz, r.n, r.cpu_ms_per_frame, 1e3 * cpu / max(1, r.n), view, drawn)


def _engine_run(app: Any) -> Run:
    from app.experiments.tracking import track

    ticks: list[float] = []
    cpus: list[float] = []

    def on_step(_s: Any) -> None:
        ticks.append(time.perf_counter())
        cpus.append(time.thread_time())

    p0 = time.process_time()
    track(app.state.loaded, app.last_track_config, on_step=on_step)
    cpu = time.process_time() - p0
    n = len(ticks)
    return Run(
        (n - 1) / (ticks[-1] - ticks[0]),
        n,
        1e3 * (cpus[-1] - cpus[0]) / (n - 1),
        1e3 * cpu / n,
        float("nan"),
        0,
    )


def _wait_clients(app: Any, n: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(app.server.get_clients()) != n:
        if time.monotonic() > deadline:
            raise RuntimeError(
                f"expected {n} connected viewer(s), have {len(app.server.get_clients())}"
            )
        time.sleep(0.05)


def _with_page(app: Any, browser: Any) -> Run:
    page = browser.new_page(viewport={"width": 1100, "height": 700})
    try:
        page.goto(f"http://127.0.0.1:{app.port}/")
        _wait_clients(app, 1)
        page.get_by_text("Connected", exact=True).first.wait_for(timeout=60_000)
        time.sleep(1.0)  # let the page finish loading the scene
        c0, t0 = _chromium_cpu_s(), time.monotonic()
        run = _gui_run(app)
        cores = (_chromium_cpu_s() - c0) / (time.monotonic() - t0)
        return Run(**{**run.__dict__, "browser_cores": cores})
    finally:
        page.close()
        _wait_clients(app, 0, 20.0)


def _with_ws_client(app: Any) -> Run:
    from .wsclient import spawn

    proc = spawn(f"ws://127.0.0.1:{app.port}")
    try:
        _wait_clients(app, 1)
        time.sleep(1.0)  # the backlog (scene, GUI) is sent first
        return _gui_run(app)
    finally:
        proc.terminate()
        proc.communicate(timeout=20)
        _wait_clients(app, 0, 20.0)


def _pinned_chromium(exe: str, core: int, folder: Path) -> str:
    """A launcher script that runs Chromium (and all its processes) on ``core`` only."""
    script = folder / "chromium-pinned"
    script.write_text(f'#!/bin/sh\nexec taskset -c {core} "{exe}" "$@"\n')
    script.chmod(0o755)
    return str(script)


def _brow(rs: list[Run]) -> str:
    cores = [r.browser_cores for r in rs]
    return f"{statistics.median(cores):.2f} cores" if any(cores) else ""


def _fmt(v: float, spec: str = ".1f") -> str:
    return "–" if v != v else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    from app.experiments.units import parse_speed_m_s

    from .app import App, GuiOptions

    ap = argparse.ArgumentParser(
        prog="python -m app.gui.bench", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--grid", type=int, default=7)
    ap.add_argument("--window", type=int, default=64)
    ap.add_argument("--dims", type=int, default=8)
    ap.add_argument("--speed", default="1cm/s")
    ap.add_argument("--duration", type=float, default=6.0, help="simulated seconds per run")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--view-hz", type=float, default=15.0, help="most viewer updates per second")
    ap.add_argument("--image-hz", type=float, default=7.5, help="most image updates per second")
    ap.add_argument(
        "--cores",
        default="0:1",
        help="SERVER:BROWSER cores of the pinned conditions (default 0:1)",
    )
    ap.add_argument(
        "--only",
        default=None,
        help="comma-separated subset of the conditions (default: all)",
    )
    args = ap.parse_args(argv)
    try:
        speed = parse_speed_m_s(args.speed)
        core_server, core_browser = (int(c) for c in args.cores.split(":"))
    except ValueError as exc:
        print(f"bad option: {exc}", file=sys.stderr)
        return 2
    conditions = list(CONDITIONS)
    if args.only is not None:
        conditions = [c.strip() for c in args.only.split(",")]
        bad = [c for c in conditions if c not in CONDITIONS]
        if bad:
            print(f"unknown condition(s) {bad}; choose from {list(CONDITIONS)}", file=sys.stderr)
            return 2
    available = os.sched_getaffinity(0)
    if not {core_server, core_browser} <= available or core_server == core_browser:
        dropped = [c for c in conditions if c.startswith("pinned")]
        conditions = [c for c in conditions if not c.startswith("pinned")]
        if dropped:
            print(f"pinned conditions skipped: cores {args.cores} not two of {sorted(available)}")
    exe = find_chromium()
    if exe is None and any("browser" in c for c in conditions):
        print(
            "no headless Chromium installed (apt-get install chromium-headless-shell)",
            file=sys.stderr,
        )
        return 2
    options = GuiOptions(
        scene="socket",
        grid=args.grid,
        window_px=args.window,
        dims=args.dims,
        track_duration_s=args.duration,
        view_hz=args.view_hz,
        image_hz=args.image_hz,
    )
    runs: dict[str, list[Run]] = {c: [] for c in conditions}
    app = App(options, port=free_port())
    try:
        assert app.wait_idle(120)
        assert app.on_collect() and app.wait_idle(600)
        assert app.on_train() and app.wait_idle(600)
        if app.state.errors:
            raise RuntimeError(app.state.errors[-1])
        app.controls.speed_slider.value = speed * 100.0
        app.controls.realtime_check.value = False
        _gui_run(app)  # warm-up (sets app.last_track_config for the engine condition)
        from contextlib import nullcontext

        from playwright.sync_api import sync_playwright

        # Playwright only when a browser condition asks for it (its sync API refuses to
        # start inside another running Playwright, e.g. a test session's browser).
        wants_browser = any(c.endswith("+ browser") for c in conditions)
        with (
            sync_playwright() if wants_browser else nullcontext() as pw,
            tempfile.TemporaryDirectory() as tmp,
        ):
            browsers: dict[str, Any] = {}
            if "gui + browser" in conditions:
                assert pw is not None
                browsers["free"] = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
            if "pinned gui + browser" in conditions:
                assert exe is not None and pw is not None
                browsers["pinned"] = pw.chromium.launch(
                    executable_path=_pinned_chromium(exe, core_browser, Path(tmp)),
                    args=CHROMIUM_ARGS,
                )
            actions = {
                "engine": lambda: _engine_run(app),
                "gui": lambda: _gui_run(app),
                "gui + ws client": lambda: _with_ws_client(app),
                "gui + browser": lambda: _with_page(app, browsers["free"]),
                "pinned gui": lambda: _gui_run(app),
                "pinned gui + browser": lambda: _with_page(app, browsers["pinned"]),
            }
            for rep in range(args.reps):
                k = rep % len(conditions)
                for cond in conditions[k:] + conditions[:k]:
                    pin = {core_server} if cond.startswith("pinned") else None
                    with _pinned(pin):
                        runs[cond].append(actions[cond]())
            for b in browsers.values():
                b.close()
    finally:
        app.stop()
    frames = runs[conditions[0]][0].frames if conditions else 0
    print(
        f"tracking loop rate, socket {args.grid}^3 grid, {args.window} px window, {args.dims}-D, "
        f"{args.speed}, {frames} frames per run, view_hz {args.view_hz:g}, image_hz "
        f"{args.image_hz:g}, {args.reps} runs each "
        f"(median; conditions interleaved, order rotated); pinned: server on core "
        f"{core_server}, browser on core {core_browser}"
    )
    head = (
        f"| {'condition':<22} | {'loop [Hz]':>9} | {'vs no viewer':>12} | {'runs [Hz]':<22} "
        f"| {'loop CPU/frame':>14} | {'process CPU/frame':>17} | {'view CPU/drawn':>14} "
        f"| {'browser CPU':>11} | {'other threads':>13} |"
    )
    print(head)
    print("|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|")
    med = {c: statistics.median(r.hz for r in rs) for c, rs in runs.items() if rs}
    for cond in conditions:
        rs = runs[cond]
        ref = CONDITIONS[cond]
        vs = (
            f"{100.0 * (med[cond] / med[ref] - 1.0):+.1f} %"
            if ref is not None and ref != cond and ref in med
            else ""
        )
        views = [r.view_cpu_ms for r in rs if r.view_cpu_ms == r.view_cpu_ms]
        print(
            f"| {cond:<22} | {med[cond]:>9.1f} | {vs:>12} | "
            f"{', '.join(f'{r.hz:.1f}' for r in rs):<22} "
            f"| {statistics.median(r.loop_cpu_ms for r in rs):>11.2f} ms "
            f"| {statistics.median(r.proc_cpu_ms for r in rs):>14.2f} ms "
            f"| {_fmt(statistics.median(views) if views else float('nan'), '.2f'):>11} ms "
            f"| {_brow(rs):>11} "
            f"| {statistics.median(r.other_ms_per_s for r in rs):>8.1f} ms/s |"
        )
    other = {c: statistics.median(r.other_ms_per_s for r in rs) for c, rs in runs.items() if rs}
    for cond in conditions:
        ref = CONDITIONS[cond]
        if ref is not None and ref != cond and ref in other:
            extra = other[cond] - other[ref]
            print(
                f"server-side viewer cost, {cond}: {extra:+.1f} ms of CPU per second on threads "
                f"other than the loop (if all of it waits on the GIL: {extra / 10:.1f} % of the loop's time)"
            )
    print("target: one browser slows the loop by at most 10 % (the 'vs no viewer' column)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
