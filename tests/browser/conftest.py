"""Fixtures for the browser tests: one headless Chromium per test module, pages on a viser server."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any, NoReturn

import pytest
from browser_harness import CHROMIUM_ARGS, PAGE_TIMEOUT_MS, find_chromium, wait_connected


def _skip_or_fail(reason: str) -> NoReturn:
    """Skip with ``reason``; in CI (``CI=true``) fail instead, so that CI cannot
    pass with its browser tests silently skipped."""
    if os.environ.get("CI", "").lower() in {"1", "true", "yes"}:
        pytest.fail(f"CI=true but {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def chromium_path() -> str:
    path = find_chromium()
    if path is None:
        _skip_or_fail(
            "no headless Chromium installed (apt-get install chromium-headless-shell); "
            "browser tests need /usr/bin/chromium-headless-shell or /usr/bin/chromium"
        )
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        _skip_or_fail("the playwright python package is not installed (pip install playwright)")
    return path


@pytest.fixture(scope="module")
def browser(chromium_path: str) -> Iterator[Any]:
    """One headless Chromium per test module (software WebGL).

    Not one per session: a page left open keeps Chromium's GPU process drawing in
    software, about half a core, through every test that runs after it.
    """
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture
def open_page(browser: Any) -> Iterator[Callable[..., Any]]:
    """Open a page on a viser server and wait until it is connected.

    Call as ``open_page(server)``; returns a Playwright page. Every page is
    closed at teardown.
    """
    contexts: list[Any] = []

    def _open(server: Any, *, timeout_s: float = 120.0) -> Any:
        context = browser.new_context(viewport={"width": 1100, "height": 700})
        context.set_default_timeout(PAGE_TIMEOUT_MS)
        contexts.append(context)
        page = context.new_page()
        n_before = len(server.get_clients())
        page.goto(f"http://127.0.0.1:{server.get_port()}/")
        wait_connected(page, server, n_before=n_before, timeout_s=timeout_s)
        return page

    yield _open
    for context in contexts:
        try:
            context.close()
        except Exception:  # a page the test already closed
            pass
