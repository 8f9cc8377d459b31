"""Loop rate of tracking with the viewer: no browser vs one browser connected.

    python -m app.gui.bench [--grid 7] [--window 64] [--speed 1cm/s] [--duration 6] [--reps 2]

Learns a small socket model once, then runs the same tracking job (real-time
pacing off, so the loop runs as fast as it can) alternately with no client
and with one headless Chromium connected, and prints frames per wall-clock
second of the whole loop (render + locate + control + the GUI's per-frame
hand-off). The issue's target: one browser must not slow the loop by more
than 10 %. The engine alone (``app.experiments.track`` without the GUI, as the
CLI runs it) is shown for reference.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Any

from .browser import CHROMIUM_ARGS, find_chromium, free_port


def _track_once(app: Any) -> tuple[float, int, float]:
    assert app.on_start_tracking(), "tracking did not start"
    assert app.wait_idle(600)
    if app.state.errors:
        raise RuntimeError(app.state.errors[-1])
    return app.loop_rate.mean_hz, app.loop_rate.n, app.loop_rate.cpu_ms_per_frame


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
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--view-hz", type=float, default=15.0, help="most viewer updates per second")
    args = ap.parse_args(argv)
    speed = parse_speed_m_s(args.speed)
    exe = find_chromium()
    if exe is None:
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
    )
    app = App(options, port=free_port())
    try:
        assert app.wait_idle(120)
        assert app.on_collect() and app.wait_idle(600)
        assert app.on_train() and app.wait_idle(600)
        if app.state.errors:
            raise RuntimeError(app.state.errors[-1])
        app.speed_slider.value = speed * 100.0
        app.realtime_check.value = False
        from app.experiments.track import track

        loaded = app.state.loaded
        engine: list[float] = []
        cpu_none: list[float] = []
        cpu_one: list[float] = []
        drawn: list[tuple[int, float]] = []
        none: list[float] = []
        one: list[float] = []
        frames = 0
        from playwright.sync_api import sync_playwright

        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
            for _ in range(args.reps):
                hz, n, cpu = _track_once(app)
                none.append(hz)
                cpu_none.append(cpu)
                frames = n
                page = browser.new_page(viewport={"width": 1100, "height": 700})
                page.goto(f"http://127.0.0.1:{app.port}/")
                deadline = time.monotonic() + 60
                while not app.server.get_clients() and time.monotonic() < deadline:
                    time.sleep(0.05)
                page.get_by_text("Connected", exact=True).first.wait_for(timeout=60_000)
                time.sleep(1.0)
                d0, s0 = app.view_stats
                hz, n, cpu = _track_once(app)
                one.append(hz)
                cpu_one.append(cpu)
                drawn.append((int(app.view_stats[0] - d0), float(app.view_stats[1] - s0)))
                page.close()
                deadline = time.monotonic() + 10
                while app.server.get_clients() and time.monotonic() < deadline:
                    time.sleep(0.05)
                # Reference: the engine alone with the same config, as the CLI runs it.
                # Same metric as the GUI's: frames between the first and the last step.
                ticks: list[float] = []
                track(
                    loaded,
                    app.last_track_config,
                    on_step=lambda _s, t=ticks: t.append(time.perf_counter()),
                )
                engine.append((len(ticks) - 1) / (ticks[-1] - ticks[0]))
            browser.close()
    finally:
        app.stop()
    m_none, m_one = statistics.median(none), statistics.median(one)
    print(
        f"tracking loop rate, socket {args.grid}^3 grid, {args.window} px window, {args.dims}-D, "
        f"{args.speed}, {frames} frames per run, {args.reps} runs each (median; runs alternate)"
    )
    print(f"| {'condition':<34} | {'loop rate [Hz]':>14} | {'runs':<24} |")
    print(f"|{'-' * 36}|{'-' * 16}|{'-' * 26}|")
    for name, vals in (
        ("engine alone (CLI, its own world)", engine),
        ("GUI, no browser connected", none),
        ("GUI, one browser connected", one),
    ):
        runs = ", ".join(f"{v:.1f}" for v in vals)
        print(f"| {name:<34} | {statistics.median(vals):>14.1f} | {runs:<24} |")
    n_drawn = sum(d for d, _ in drawn)
    s_drawn = sum(t for _, t in drawn)
    print(
        f"viewer with a browser: {n_drawn} frames drawn in {len(drawn)} runs, "
        f"{1e3 * s_drawn / max(1, n_drawn):.1f} ms each on the view thread (view_hz {args.view_hz:g})"
    )
    print(
        f"loop-thread CPU per frame [ms]: no browser {statistics.median(cpu_none):.2f} "
        f"({', '.join(f'{v:.2f}' for v in cpu_none)}), one browser {statistics.median(cpu_one):.2f} "
        f"({', '.join(f'{v:.2f}' for v in cpu_one)})"
    )
    slow = 100.0 * (1.0 - m_one / m_none)
    print(f"slow-down with one browser vs none: {slow:+.1f} % (target <= 10 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
