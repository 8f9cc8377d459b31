"""``eigenservo serve``: arguments, one-line errors with exit status 2, a real start."""

from __future__ import annotations

import argparse

import pytest

from app.cli import main
from app.gui import server


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    server.add_arguments(p)
    return p.parse_args(argv)


def test_defaults_bind_loopback_8080_pcb() -> None:
    args = _parse([])
    assert (args.host, args.port, args.scene, args.run) == ("127.0.0.1", 8080, "pcb", None)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["serve", "--scene", "teapot"], "unknown scene 'teapot'"),
        (["serve", "--port", "70000"], "is not a TCP port"),
        (["serve", "--host", "example.com"], "is not an IP address"),
        (["serve", "--run", "no-such-script.toml"], "no such file"),
        (["serve", "--grid", "0"], "--grid must be a positive integer"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_serve_starts_a_page_and_stops_on_ctrl_c() -> None:
    import os
    import signal
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app",
            "serve",
            "--port",
            str(port),
            "--grid",
            "5",
            "--window",
            "32",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
        # A shell's background job (`cmd &`, how CI scripts often run) ignores SIGINT,
        # and the child would inherit that: Python then installs no Ctrl-C handler.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 60
        body = b""
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                    body = r.read()
                    break
            except OSError:
                time.sleep(0.2)
        assert b"<html" in body.lower(), "the viewer page was never served"
        # Wait for the ready line (printed once the scene is being loaded), then Ctrl-C.
        assert proc.stderr is not None
        seen = ""
        while f"http://127.0.0.1:{port}" not in seen and time.monotonic() < deadline:
            seen += proc.stderr.readline().decode()
        assert f"http://127.0.0.1:{port}" in seen, seen
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, seen + err.decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
