"""Issue 20 in a real headless Chromium: the token in the page URL reaches the websocket.

viser's client drops the query string when it builds its websocket address;
the page request that carries the token sets a cookie, which the browser
sends with the handshake (:mod:`app.gui.access`).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from browser_harness import free_port, wait_connected

from app.gui.access import AccessPolicy, start_viser

pytestmark = pytest.mark.browser


@pytest.fixture
def token_server() -> Iterator[tuple[Any, AccessPolicy]]:
    policy = AccessPolicy.for_host("0.0.0.0")  # the policy beyond loopback, bound to loopback
    server = start_viser("127.0.0.1", free_port(), policy)
    server.gui.add_markdown("behind the token")
    yield server, policy
    server.stop()


def test_the_printed_url_connects_and_a_bare_url_is_refused(
    token_server: tuple[Any, AccessPolicy], browser: Any
) -> None:
    server, policy = token_server
    port = server.get_port()
    context = browser.new_context(viewport={"width": 1100, "height": 700})
    try:
        page = context.new_page()
        response = page.goto(f"http://127.0.0.1:{port}/")
        assert response is not None and response.status == 403
        assert "token" in page.inner_text("body")
        assert not server.get_clients()
        page.goto(policy.url("127.0.0.1", port))
        wait_connected(page, server, n_before=0)
        page.get_by_text("behind the token").wait_for(timeout=30_000)
        # A reload without the token in the URL still connects: the cookie carries it.
        page.goto(f"http://127.0.0.1:{port}/")
        page.get_by_text("behind the token").wait_for(timeout=30_000)
    finally:
        context.close()
