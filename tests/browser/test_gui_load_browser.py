"""Five browser clients at once while tracking; clients leaving mid-job; rapid clicks (issue 7).

Real headless Chromium pages against the real server and engine.  Slow: it
learns the turntable scene first.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from browser_harness import PAGE_TIMEOUT_MS, button, click_button, free_port, wait_text, wait_until
from playwright.sync_api import expect

from app.gui.app import App, GuiOptions

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture
def socket_app() -> Iterator[App]:
    a = App(
        GuiOptions(scene="socket", grid=3, window_px=48, dims=6, workers=1, track_duration_s=900.0),
        port=free_port(),
    )
    try:
        assert a.wait_idle(60)
        yield a
    finally:
        a.stop()


def _open_many(browser: Any, server: Any, n: int, timeout_s: float = 120.0) -> list[Any]:
    """Open n pages at once and wait until the server sees all of them (software WebGL is
    slow with several pages: the "Connected" badge is not waited for)."""
    n0 = len(server.get_clients())
    pages = []
    for _ in range(n):
        ctx = browser.new_context(viewport={"width": 1000, "height": 650})
        ctx.set_default_timeout(PAGE_TIMEOUT_MS)
        page = ctx.new_page()
        page.goto(f"http://127.0.0.1:{server.get_port()}/")
        pages.append(page)
    deadline = time.monotonic() + timeout_s
    while len(server.get_clients()) < n0 + n:
        if time.monotonic() > deadline:
            raise AssertionError(f"only {len(server.get_clients()) - n0} of {n} pages connected")
        time.sleep(0.1)
    return pages


def test_five_clients_while_tracking_some_leave_rapid_clicks(socket_app: App, browser: Any) -> None:
    app = socket_app
    pages = _open_many(browser, app.server, 5)
    assert len(app.server.get_clients()) == 5
    click_button(pages[0], "Collect learning images")
    for p in pages:
        wait_text(p, r"Collected 27 learning images", 180)
    click_button(pages[1], "Train")
    for p in pages:
        wait_text(p, r"Trained a 6-D eigenspace")
    app.controls.speed_slider.value = 0.0  # about the server, not the tracking accuracy
    click_button(pages[2], "Start tracking")
    for p in pages:
        wait_text(p, r"Tracking: estimate")
    n0 = len(app.history)
    # Buttons that must be refused now are disabled on every page, and stay so under
    # rapid repeated (forced) clicks from two clients; the server refuses them too.
    refused = ("Collect learning images", "Train", "Start tracking")
    for p in pages[3:5]:
        for label in refused:
            expect(button(p, label)).to_be_disabled(timeout=60_000)
    for _ in range(10):
        for p in pages[3:5]:
            for label in refused:
                button(p, label).click(timeout=10_000, force=True, no_wait_after=True)
    assert not app.on_collect() and not app.on_train() and not app.on_start_tracking()
    for p in pages[3:5]:
        for label in refused:
            expect(button(p, label)).to_be_disabled()
    assert app.state.phase == "tracking"
    # two clients leave mid-job
    pages[3].context.close()
    pages[4].context.close()
    wait_until(lambda: len(app.history) > n0 + 5, "the control loop went on")
    wait_until(lambda: len(app.server.get_clients()) == 3, "the two pages left", 30)
    for p in pages[:3]:
        wait_text(p, r"Tracking: estimate .* loop \d+\.\d Hz")
    click_button(pages[0], "Stop tracking")
    for p in pages[:3]:
        wait_text(p, r"Tracking stopped after \d+ frames")
    assert app.wait_idle(30)
    assert not app.state.errors, app.state.errors
    # the others leave; a new client joins and sees a consistent, usable page
    for p in pages[:3]:
        p.context.close()
    # wait until the server has let them go, so the late joiner is counted alone
    wait_until(lambda: not app.server.get_clients(), "the closed pages left", 30)
    (late,) = _open_many(browser, app.server, 1)
    wait_text(late, r"Tracking stopped after \d+ frames", 120)
    expect(button(late, "Start tracking")).to_be_enabled(timeout=60_000)
    expect(button(late, "Stop tracking")).to_be_disabled(timeout=60_000)
    late.context.close()
