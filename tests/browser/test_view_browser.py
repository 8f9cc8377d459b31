"""Issue 17 in a real headless Chromium: after training the manifold is in sight.

The page reports its own camera to the server (position, orientation, field
of view, canvas size: viser's camera message); the manifold's box is
projected with that camera, and every projected corner must land, in the
page itself (``document.elementFromPoint``), on the 3-D canvas: inside the
visible canvas and under no panel.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from browser_harness import (
    PAGE_TIMEOUT_MS,
    click_button,
    free_port,
    wait_connected,
    wait_text,
    wait_until,
)

from app.gui.app import App, GuiOptions
from app.gui.framing import corners, project

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture
def trained_app(tmp_path: Any) -> Iterator[App]:
    a = App(
        GuiOptions(
            scene="pcb", grid=7, window_px=48, dims=6, workers=1, files_dir=str(tmp_path / "f")
        ),
        port=free_port(),
    )
    try:
        assert a.wait_idle(60)
        yield a
    finally:
        a.stop()


def _page(browser: Any, app: App, width: int, height: int) -> Any:
    context = browser.new_context(viewport={"width": width, "height": height})
    context.set_default_timeout(PAGE_TIMEOUT_MS)
    page = context.new_page()
    n0 = len(app.server.get_clients())
    page.goto(f"http://127.0.0.1:{app.port}/")
    wait_connected(page, app.server, n_before=n0, timeout_s=120)
    return page


def _corners_on_page(app: App, client: Any, page: Any) -> list[tuple[float, float, str]]:
    """The manifold box's corners projected with the page's reported camera, in page
    pixels, each with the tag of the element the page has there."""
    cam = client.camera
    lo, hi = app.scene_view.eigen.bounds()
    uv = project(
        corners(lo, hi),
        np.asarray(cam.position),
        np.asarray(cam.look_at),
        float(cam.fov),
        int(cam.image_width),
        int(cam.image_height),
    )
    rect = page.evaluate(
        "() => { const r = document.querySelector('canvas').getBoundingClientRect();"
        " return [r.left, r.top, r.width, r.height]; }"
    )
    # The camera message gives the canvas's drawing buffer, CSS pixels times the page's
    # pixel ratio, which viser lowers to as little as 0.75 when the page draws slowly
    # (its adaptive DPR): the same canvas, scaled alike in both directions.
    sx, sy = cam.image_width / rect[2], cam.image_height / rect[3]
    assert abs(sx - sy) < 0.02 * sx and 0.5 < sx < 4.0, (
        "the camera's reported canvas is not the page's canvas",
        rect,
        (cam.image_width, cam.image_height),
    )
    pts = [(rect[0] + u / sx, rect[1] + v / sy) for u, v in uv]
    # Notifications (here: the software-WebGL notice of this headless browser) float
    # over everything for a while and are not panels: look through them.
    tags = page.evaluate(
        "(pts) => pts.map(([x, y]) => { const es = document.elementsFromPoint(x, y).filter("
        "e => !e.closest('.mantine-Notifications-root, .mantine-Notification-root'));"
        " return es.length ? es[0].tagName : 'OUTSIDE'; })",
        pts,
    )
    return [(x, y, t) for (x, y), t in zip(pts, tags, strict=True)]


def _in_view(app: App, client: Any, page: Any) -> bool:
    try:
        return all(t == "CANVAS" for _x, _y, t in _corners_on_page(app, client, page))
    except Exception:  # the camera not reported yet
        return False


def test_after_training_the_manifold_is_inside_the_visible_canvas(
    trained_app: App, browser: Any
) -> None:
    app = trained_app
    page = _page(browser, app, 1280, 720)
    (client,) = app.server.get_clients().values()
    click_button(page, "Collect learning images")
    wait_text(page, r"Collected 49 learning images", 180)
    click_button(page, "Train")
    wait_text(page, r"Trained a 6-D eigenspace", 180)
    # The view moves once, smoothly, after training: wait until the page's camera
    # shows the whole manifold box clear of the panels.
    wait_until(lambda: _in_view(app, client, page), "the manifold came into view", 180)
    # A second, larger window that joins now is framed for its own canvas.
    page2 = _page(browser, app, 1400, 900)
    (client2,) = [c for c in app.server.get_clients().values() if c is not client]
    wait_until(lambda: _in_view(app, client2, page2), "the manifold is in view at 1400 x 900", 180)
    # "View: manifold" frames the manifold alone (closer): it stays whole and in view.
    app.controls.view_dropdown.value = "manifold"
    app.frame_view(animate=False)
    try:
        wait_until(lambda: _in_view(app, client, page), "the manifold view shows it", 180)
    except AssertionError:
        bad = [c for c in _corners_on_page(app, client, page) if c[2] != "CANVAS"]
        raise AssertionError(f"corners of the manifold box not on the canvas: {bad}") from None
