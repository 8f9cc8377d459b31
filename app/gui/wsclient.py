"""A viewer client that receives everything and renders nothing (for the benchmark).

    python -m app.gui.wsclient ws://127.0.0.1:8080 [--seconds 60]

It opens the viser websocket with the server's protocol version (so the
server counts it as a connected client and sends it every scene and GUI
message, as to a browser), reads and discards the messages, and on exit
prints one line: messages and bytes received. Run in its own process, it
measures the server's cost of serving a viewer without a browser's
rendering competing for the CPU.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType

__all__ = ["camera_message", "main", "spawn", "subprotocol"]


def subprotocol() -> str:
    """The websocket subprotocol viser expects of a client of the same version."""
    import viser

    return f"viser-v{viser.__version__}"


def camera_message() -> bytes:
    """A viewer-camera report (what a page sends first), serialised as viser reads it."""
    import msgspec
    from viser._messages import ViewerCameraMessage

    msg = ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.7, -1.2, 0.9),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=700,
        image_width=1100,
        look_at=(0.62, 0.1, 0.12),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(msg.as_serializable_dict())


def spawn(url: str, timeout_s: float = 60.0) -> subprocess.Popen[str]:
    """Start a client in its own process on ``url`` and wait until it has connected.

    Raises
    ------
    RuntimeError
        If it could not connect (its stderr says why).
    """
    root = str(Path(__file__).resolve().parents[2])  # the project, importable from anywhere
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.gui.wsclient", url, "--seconds", str(24 * 3600)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    if line != "connected":
        proc.kill()
        _, err = proc.communicate(timeout=timeout_s)
        raise RuntimeError(f"the websocket client did not connect to {url}: {err.strip()[-300:]}")
    return proc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.gui.wsclient", description=__doc__)
    ap.add_argument("url", help="websocket address, e.g. ws://127.0.0.1:8080")
    ap.add_argument("--seconds", type=float, default=3600.0, help="longest time connected")
    args = ap.parse_args(argv)
    if not args.url.startswith(("ws://", "wss://")):
        print(f"not a websocket address: {args.url!r} (ws://host:port)", file=sys.stderr)
        return 2
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    stop = [False]

    def _stop(_sig: int, _frame: FrameType | None) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, _stop)
    n = nbytes = 0
    t_end = time.monotonic() + args.seconds
    try:
        with connect(args.url, subprotocols=[subprotocol()], max_size=None) as ws:  # type: ignore[list-item]
            # viser counts a client as connected once it reports its camera, as a page does.
            ws.send(camera_message())
            print("connected", flush=True)
            while not stop[0] and time.monotonic() < t_end:
                try:
                    msg = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    break
                n += 1
                nbytes += len(msg)
    except OSError as exc:
        print(f"cannot connect to {args.url}: {exc}", file=sys.stderr)
        return 2
    print(f"received {n} messages, {nbytes / 1e6:.2f} MB", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
