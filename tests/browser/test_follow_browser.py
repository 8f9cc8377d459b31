"""A window that follows the object, in a real headless Chromium: with a page open, the
viewer shows the window the registration found (what the eigenspace sees) and outlines
it on the camera image, inside the larger window the camera renders."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser_harness import PAGE_TIMEOUT_MS, free_port, wait_connected, wait_until
from gui_harness import collect_and_train

from app.gui.app import App, GuiOptions

pytestmark = [pytest.mark.browser, pytest.mark.slow]

OUTLINE = np.array([255, 60, 40], np.uint8)


def test_the_viewer_shows_and_outlines_the_window_the_registration_found(
    browser: Any, tmp_path: Path
) -> None:
    app = App(
        GuiOptions(scene="pcb", grid=7, window_px=48, dims=6, workers=1,
                   files_dir=str(tmp_path / "f")),
        port=free_port(),
    )  # fmt: skip
    try:
        assert app.wait_idle(60)
        context = browser.new_context(viewport={"width": 1280, "height": 720})
        context.set_default_timeout(PAGE_TIMEOUT_MS)
        page = context.new_page()
        page.goto(f"http://127.0.0.1:{app.port}/")
        wait_connected(page, app.server, n_before=0, timeout_s=120)
        c = app.controls
        c.dofs_text.value = "x, y"
        app._on_dofs_change()
        for d in ("x", "y"):
            c.range_sliders[d].value = 1.0  # mm: the view's shift stays within the margin
        c.sampling_dropdown.value = "sobol"
        app._on_sampling_change()
        c.samples_number.value = 48
        c.follow_number.value = 8
        collect_and_train(app)
        model = app.state.loaded.model
        assert model.image_shape == (48, 48) and model.input_shape == (64, 64)
        assert app.on_position()
        assert app.wait_idle(60)
        assert not app.state.errors, app.state.errors
        # the model's input panel: the registered 48 px window, not the camera's 64 px
        wait_until(
            lambda: c.window_image.image.shape[:2] == (48, 48), "the registered window is shown", 60
        )
        # the camera image: the camera's window outlined (a rectangle) and, inside it, the
        # registered window's quadrilateral, clear of the rectangle's own line
        def quad_drawn() -> bool:
            box = app.view._last_box
            if not box:
                return False
            u0, v0, w, h = (round(v) for v in box)
            hit = np.all(np.asarray(c.camera_image.image) == OUTLINE, axis=2)
            # the panel's image is the sensor's scaled to the box; the rectangle's line is
            # max(1, width // 256) px on the box's edge, the quadrilateral 8 sensor px in
            inner = hit[v0 + 2 : v0 + h - 2, u0 + 2 : u0 + w - 2]
            return int(inner.sum()) > 2 * w

        wait_until(quad_drawn, "the registered window outlined inside the camera's window", 60)
    finally:
        app.stop()
