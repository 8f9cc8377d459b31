"""Browser harness helpers: a real viser server on a free loopback port and a headless Chromium.

Chromium comes from Debian's packages (``chromium-headless-shell`` or
``chromium``) and is driven by Playwright through ``executable_path``; it is
never downloaded. WebGL runs in software (SwiftShader). Tests that need it are
skipped with a clear reason when no Chromium is installed.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.gui.browser import CHROMIUM_ARGS, CHROMIUM_CANDIDATES, find_chromium, free_port

#: Playwright's timeout for one page operation [ms]: a page drawing WebGL in software on
#: a busy 2-core machine can hold its main thread for a minute (first draws of a scene).
PAGE_TIMEOUT_MS = 180_000

__all__ = [
    "CHROMIUM_ARGS",
    "CHROMIUM_CANDIDATES",
    "PAGE_TIMEOUT_MS",
    "button",
    "click_button",
    "find_chromium",
    "free_port",
    "seen_texts",
    "wait_connected",
    "wait_rendered",
    "wait_text",
    "wait_until",
    "watch_texts",
]


def wait_connected(page: Any, server: Any, *, n_before: int, timeout_s: float = 120.0) -> None:
    """Wait until the page's websocket is up (server side) and the client says so."""
    deadline = time.monotonic() + timeout_s
    while len(server.get_clients()) <= n_before:
        if time.monotonic() > deadline:
            raise TimeoutError("the browser never connected to the viser server")
        time.sleep(0.05)
    page.get_by_text("Connected", exact=True).first.wait_for(
        timeout=max(1.0, deadline - time.monotonic()) * 1000
    )


def wait_rendered(page: Any) -> None:
    """Wait until the page has drawn two more animation frames (its main thread is free).

    Right after loading, software WebGL (SwiftShader) can hold the page's main
    thread for several seconds (5-11 s measured on a busy 2-core machine: the
    first frames of the 3-D scene); input sent then waits in the queue.
    """
    page.evaluate(
        "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(1))))"
    )


def button(page: Any, label: str) -> Any:
    """The locator of the GUI button whose label is exactly ``label``."""
    return page.get_by_role("button", name=label, exact=True)


def click_button(page: Any, label: str, *, timeout_s: float = PAGE_TIMEOUT_MS / 1000) -> None:
    """Click the GUI button whose label is exactly ``label`` (waits until it is enabled
    and the page is drawing frames again).

    Returns once the page has taken the click (its handler has sent the message),
    not after the page is idle again: Playwright's default also waits, after the
    click, for navigations the click may have scheduled, which needs the page's
    main thread; the click makes the server send new 3-D content, and software
    WebGL then holds that thread for 5-60 s on a busy machine (first draws of
    new materials). A job started by the click can end in that time; callers
    wait for the state the click leads to (:func:`wait_until`, ``wait_text``).
    """
    target = button(page, label)
    target.wait_for(timeout=timeout_s * 1000)
    wait_rendered(page)
    target.click(timeout=timeout_s * 1000, no_wait_after=True)


def watch_texts(page: Any, pattern: str) -> None:
    """Record, in the page, every text matching ``pattern`` (a JavaScript regex) that the
    page ever shows (read back with :func:`seen_texts`).

    A passing state (a status line while a short job runs) can come and go between two
    polls of the page from here, under load easily; the page's own DOM observer sees
    every change it renders.
    """
    page.evaluate(
        """(pattern) => {
            const rx = new RegExp(pattern);
            window.__seen = window.__seen || [];
            const look = () => {
                const m = document.body.textContent.match(rx);  // no layout, unlike innerText
                if (m && !window.__seen.includes(m[0])) window.__seen.push(m[0]);
            };
            new MutationObserver(look).observe(
                document.body, {subtree: true, childList: true, characterData: true});
            look();
        }""",
        pattern,
    )


def seen_texts(page: Any) -> list[str]:
    """The texts :func:`watch_texts` recorded, in the order the page showed them."""
    return list(page.evaluate("() => window.__seen || []"))


def wait_until(predicate: Any, what: str, timeout_s: float = 60.0) -> None:
    """Wait until ``predicate()`` (server-side state) holds; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened within {timeout_s:.0f} s: {what}")
        time.sleep(0.02)


def page_text(page: Any) -> str:
    """All visible text of the page, with the client's software-WebGL notice removed."""
    text: str = page.inner_text("body")
    lines = [
        line
        for line in text.splitlines()
        if "Software WebGL" not in line and "WebGL is running in software mode" not in line
    ]
    return "\n".join(lines)


def screenshot_variance(page: Any, path: Path) -> float:
    """Save a screenshot and return the variance of its grey levels (0 for a blank page)."""
    import cv2

    page.screenshot(path=str(path))
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise AssertionError(f"could not read the screenshot {path}")
    return float(np.var(image.astype(np.float64)))


def wait_text(page: Any, pattern: str, timeout_s: float = 180.0) -> str:
    """Wait until the page text matches ``pattern`` (regex); return the text."""
    deadline = time.monotonic() + timeout_s
    rx = re.compile(pattern)
    while True:
        text = page_text(page)
        if rx.search(text):
            return text
        if time.monotonic() > deadline:
            raise AssertionError(f"{pattern!r} never appeared; the page says:\n{text}")
        time.sleep(0.1)
