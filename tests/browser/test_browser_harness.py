"""The harness itself: a bare viser server, a real headless Chromium, a click round trip."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
from browser_harness import click_button, free_port, page_text, screenshot_variance

pytestmark = pytest.mark.browser


@pytest.fixture
def bare_server() -> Any:
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield server
    server.stop()


def test_click_round_trip_and_screenshot(bare_server: Any, open_page: Any, tmp_path: Path) -> None:
    clicked = threading.Event()
    button = bare_server.gui.add_button("Press me")
    note = bare_server.gui.add_markdown("waiting")

    @button.on_click
    def _(_event: Any) -> None:
        note.content = "pressed: 42 mm"
        clicked.set()

    bare_server.scene.add_box("/box", color=(200, 40, 40), dimensions=(0.5, 0.5, 0.5))
    page = open_page(bare_server)
    assert "pressed" not in page_text(page)
    click_button(page, "Press me")
    assert clicked.wait(10.0), "the server never saw the click"
    page.get_by_text("pressed: 42 mm").wait_for(timeout=10_000)
    assert "pressed: 42 mm" in page_text(page)
    assert "Software WebGL" not in page_text(page)
    assert screenshot_variance(page, tmp_path / "shot.png") > 10.0
