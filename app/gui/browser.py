"""Headless Chromium for the viewer's benchmark and tests, and a free loopback port.

Chromium comes from Debian's packages (``chromium-headless-shell`` or
``chromium``) and is driven by Playwright through ``executable_path``; it is
never downloaded. WebGL runs in software (SwiftShader); the flags keep
Chromium off the network this machine does not have.
"""

from __future__ import annotations

import shutil
import socket
from pathlib import Path

CHROMIUM_CANDIDATES = (
    "/usr/bin/chromium-headless-shell",
    "/usr/lib/chromium/chromium-headless-shell",
    "/usr/bin/chromium",
)
CHROMIUM_ARGS = [
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def find_chromium() -> str | None:
    """Path of an installed Chromium, or None."""
    for path in CHROMIUM_CANDIDATES:
        if Path(path).is_file():
            return path
    for name in ("chromium-headless-shell", "chromium"):
        found = shutil.which(name)
        if found:
            return found
    return None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])
