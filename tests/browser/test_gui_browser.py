"""End to end in a real headless Chromium: the page drives the real engine.

Open the page, wait for it to connect, click "Collect learning images",
"Train", then "Position", and read the estimate and the error in mm from the
page; the screenshot must not be blank. The server survives a client that
leaves in the middle of a job, and a second client joining during tracking.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser_harness import (
    button,
    click_button,
    free_port,
    screenshot_variance,
    seen_texts,
    wait_text,
    wait_until,
    watch_texts,
)
from gui_harness import socket_script
from playwright.sync_api import expect

from app.gui.app import App, GuiOptions

pytestmark = pytest.mark.browser

FAST = GuiOptions(scene="pcb", grid=7, window_px=48, dims=6, workers=1, trials=4)


@pytest.fixture
def make_app() -> Iterator[Any]:
    apps: list[App] = []

    def _make(options: GuiOptions = FAST) -> App:
        a = App(options, port=free_port())
        apps.append(a)
        assert a.wait_idle(60), "the default scene never loaded"
        return a

    yield _make
    for a in apps:
        a.stop()


def test_collect_train_position_in_the_browser(
    make_app: Any, open_page: Any, tmp_path: Path
) -> None:
    app = make_app()
    page = open_page(app.server)
    wait_text(page, r"Scene pcb loaded")
    expect(button(page, "Position")).to_be_disabled()
    click_button(page, "Collect learning images")
    wait_text(page, r"Collected 49 learning images")
    click_button(page, "Train")
    wait_text(page, r"Trained a 6-D eigenspace")
    click_button(page, "Position")
    text = wait_text(page, r"Error after \d+ move\(s\): \d+\.\d+ mm")
    assert re.search(r"Estimate: x = [+-]\d+\.\d{3} mm, y = [+-]\d+\.\d{3} mm", text), text
    assert not app.state.errors, app.state.errors
    # The page is drawn: a real screenshot, and the 3-D viewport itself is not blank.
    assert screenshot_variance(page, tmp_path / "page.png") > 100.0
    import cv2

    shot = cv2.imread(str(tmp_path / "page.png"), cv2.IMREAD_GRAYSCALE)
    h, w = shot.shape
    viewport = shot[h // 4 : 3 * h // 4, int(w * 0.35) : int(w * 0.7)].astype(np.float64)
    assert viewport.var() > 20.0, "the 3-D viewport looks blank"


def test_the_robot_picker_loads_the_six_axis_arm(make_app: Any, open_page: Any) -> None:
    app = make_app()
    page = open_page(app.server)
    wait_text(page, r"Scene pcb loaded on the scara")
    page.get_by_label("Robot", exact=True).click()
    page.get_by_role("option", name="arm6", exact=True).click()
    wait_text(page, r"Scene pcb loaded on the arm6")
    assert app.world.config.robot == "arm6"
    assert len(app.scene_view.robot.get_actuated_joint_names()) == 6
    assert not app.state.errors, app.state.errors


def test_server_survives_a_client_leaving_mid_job(make_app: Any, open_page: Any) -> None:
    # 16 x 16 images: the collection outlasts the click's round trip under load.
    app = make_app(GuiOptions(scene="pcb", grid=16, window_px=32, dims=6, workers=1))
    page = open_page(app.server)
    wait_text(page, r"Scene pcb loaded")  # the page has its controls and their state
    expect(button(page, "Collect learning images")).to_be_enabled(timeout=60_000)
    click_button(page, "Collect learning images")
    wait_until(
        lambda: app.state.phase == "collecting" or app.state.images is not None,
        "the click started the collection",
    )
    assert app.state.phase == "collecting", "the collection ended before the page could leave"
    page.context.close()  # the only client leaves while the job runs
    assert app.wait_idle(180)
    assert app.state.images is not None and len(app.state.images) == 256
    assert not app.state.errors, app.state.errors
    # A new client sees the finished state and can go on.
    page2 = open_page(app.server)
    wait_text(page2, r"Collected 256 learning images")
    expect(button(page2, "Train")).to_be_enabled(timeout=60_000)


@pytest.mark.slow
def test_second_client_joins_during_tracking(make_app: Any, open_page: Any) -> None:
    # The test stops tracking itself: the run must not end on its own first. With realtime
    # pacing 60 s of simulated time is 60 s of wall clock, less than opening a second page
    # and waiting for its first frames can take under software WebGL; the run then ended by
    # its duration and "Stop tracking" found nothing to stop.
    app = make_app(
        GuiOptions(scene="socket", grid=7, window_px=64, dims=8, workers=1, track_duration_s=900.0)
    )
    page = open_page(app.server)
    click_button(page, "Collect learning images")
    wait_text(page, r"Collected 343 learning images")
    click_button(page, "Train")
    wait_text(page, r"Trained a 8-D eigenspace")
    # A still turntable: this test is about the server, not the tracking accuracy (and a
    # tiny 7^3 model loses a moving socket quickly).
    app.controls.speed_slider.value = 0.0
    click_button(page, "Start tracking")
    wait_text(page, r"Tracking: estimate")
    page2 = open_page(app.server)  # returns once the server sees the second client
    n0 = len(app.history)
    assert app.state.phase == "tracking", "the second client should join during tracking"
    assert len(app.server.get_clients()) == 2
    wait_until(
        lambda: len(app.history) > n0 + 5, "the control loop went on after a client joined", 120
    )
    text2 = wait_text(page2, r"Tracking: estimate .* loop \d+\.\d Hz")
    assert "Stop tracking" in text2
    click_button(page2, "Stop tracking")
    wait_text(page, r"Tracking stopped after \d+ frames")
    assert app.wait_idle(30)
    # the loop's rate was measured and reported (its speed is the bench's business,
    # not a test's: under load it is anything)
    assert app.state.loop_hz is not None and app.state.loop_hz > 0.0
    assert not app.state.errors, app.state.errors
    expect(button(page, "Start tracking")).to_be_enabled(timeout=60_000)


# A still turntable: the tiny model keeps hold of it, so the track lasts its 8 s, which the
# viewer paces to the wall clock ("Real time"). A moving one is lost within 3 s; unpaced, the
# whole track took 0.3 s and a browser under load drew one of its frames.
WATCH_SCRIPT = socket_script("browser-watch", track_s=8.0, speed="0cm/s")


@pytest.mark.slow
def test_browser_watches_a_scripted_run_in_3d(
    make_app: Any, open_page: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import cv2

    monkeypatch.chdir(tmp_path)  # the run folder goes under ./runs
    script = tmp_path / "watch.toml"
    script.write_text(WATCH_SCRIPT)
    app = make_app(GuiOptions(scene="pcb", workers=1))
    page = open_page(app.server)
    wait_text(page, r"Scene pcb loaded")
    page.screenshot(path=str(tmp_path / "before.png"))
    watch_texts(page, r"Script step 2 \(track\): t = \d+\.\d\d s")
    assert app.play_script(str(script))
    # The page shows the tracking frames of the script as they come (from the viewer's
    # mirror of the engine's steps), then the end.
    wait_text(page, r"Script .*watch\.toml finished", timeout_s=240)
    shown = seen_texts(page)
    assert len(shown) >= 2, f"the page showed {len(shown)} tracking steps of the script: {shown}"
    assert app.wait_idle(60) and not app.state.errors, app.state.errors
    assert app.script_mirror.n_shown >= 3
    page.screenshot(path=str(tmp_path / "after.png"))
    a = cv2.imread(str(tmp_path / "before.png"), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    b = cv2.imread(str(tmp_path / "after.png"), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    h, w = a.shape
    view = (slice(h // 4, 3 * h // 4), slice(int(w * 0.35), int(w * 0.7)))  # the 3-D viewport
    changed = float(np.mean(np.abs(a[view] - b[view]) > 8))
    assert changed > 0.01, f"the 3-D view did not change ({changed:.4f} of its pixels)"
