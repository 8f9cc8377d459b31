"""A robot server speaking the :mod:`app.devices.tcp_robot` protocol, on 127.0.0.1.

:class:`FakeRobotServer` holds a displacement and answers ``hello``, ``move``,
``target`` and ``where`` as a real robot's server would: a ``move`` or
``target`` beyond the joint limits (a box of half-ranges per DOF) is refused
as ``unreachable`` and nothing moves.  A ``target`` is reached at once (no
dynamics).  ``disconnect_after`` closes the connection after that many
requests, as a controller that crashes mid-run.  It is the server the tests
use, and a template for a real robot's (``python -m app.devices.fake_robot
--port 5555`` runs one).
"""

from __future__ import annotations

import argparse
import json
import socketserver
import threading
from collections.abc import Mapping
from typing import Any

from .tcp_robot import _BY_NAME, NAMES, PROTOCOL_VERSION

__all__ = ["FakeRobotServer"]

#: default joint limits of the fake robot: half-ranges in the protocol units
DEFAULT_LIMITS = {"x_mm": 50.0, "y_mm": 50.0, "z_mm": 30.0, "theta_deg": 45.0}


class FakeRobotServer:
    """A threaded TCP server of the robot protocol (one robot, any number of clients).

    Parameters
    ----------
    limits : mapping of protocol name -> half-range, optional
        The DOFs it moves and their joint limits (mm, deg): ``|q| <= limit``.
        Default :data:`DEFAULT_LIMITS` (x, y, z, theta).
    host, port : str, int
        Where to listen; port 0 picks a free port (see :attr:`address`).
    disconnect_after : int, optional
        Close each connection after this many requests (counting ``hello``).

    Attributes
    ----------
    q : dict of str -> float
        Where the robot is (protocol names, mm / deg).
    requests : list of dict
        Every request received, in order.
    """

    def __init__(
        self,
        limits: Mapping[str, float] | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        disconnect_after: int | None = None,
    ) -> None:
        self.limits = dict(DEFAULT_LIMITS if limits is None else limits)
        bad = [n for n in self.limits if n not in _BY_NAME]
        if bad:
            names = ", ".join(n for n, _ in NAMES.values())
            raise ValueError(f"unknown DOF name(s) {bad} (use {names})")
        self.q = {n: 0.0 for n in self.limits}
        self.requests: list[dict[str, Any]] = []
        self.disconnect_after = disconnect_after
        self._lock = threading.Lock()
        outer = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self) -> None:
                served = 0
                for line in self.rfile:
                    if outer.disconnect_after is not None and served >= outer.disconnect_after:
                        return  # the connection closes with the request unanswered
                    served += 1
                    answer = outer.answer(line)
                    self.wfile.write(json.dumps(answer).encode() + b"\n")
                    self.wfile.flush()

        socketserver.ThreadingTCPServer.allow_reuse_address = True
        self._server = socketserver.ThreadingTCPServer((host, port), Handler)
        self._server.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> str:
        """``tcp://HOST:PORT`` to give to :class:`~app.devices.tcp_robot.TcpRobot`."""
        host, port = self._server.server_address[:2]
        return f"tcp://{host!s}:{port}"

    def answer(self, line: bytes) -> dict[str, Any]:
        """The answer to one request line (the protocol's logic, without the socket)."""
        try:
            req = json.loads(line)
        except json.JSONDecodeError:
            return {"ok": False, "error": "bad_request", "message": "not a JSON line"}
        if not isinstance(req, dict):
            return {"ok": False, "error": "bad_request", "message": "not a JSON object"}
        with self._lock:
            self.requests.append(req)
            op = req.get("op")
            if op == "hello":
                return {"ok": True, "protocol": PROTOCOL_VERSION, "dofs": list(self.limits)}
            if op == "where":
                return {"ok": True, "q": dict(self.q)}
            if op in ("move", "target"):
                q = req.get("q")
                if not isinstance(q, dict):
                    return {"ok": False, "error": "bad_request", "message": "no q object"}
                new = {n: 0.0 for n in self.limits}
                for name, value in q.items():
                    if name not in self.limits:
                        return {"ok": False, "error": "bad_request",
                                "message": f"this robot has no {name}"}  # fmt: skip
                    if isinstance(value, bool) or not isinstance(value, int | float):
                        return {"ok": False, "error": "bad_request",
                                "message": f"{name}={value!r} is not a number"}  # fmt: skip
                    if abs(value) > self.limits[name]:
                        return {
                            "ok": False,
                            "error": "unreachable",
                            "message": f"{name}={value:g} is beyond the joint limit "
                            f"+-{self.limits[name]:g}",
                        }
                    new[name] = float(value)
                self.q = new
                return {"ok": True, "q": dict(self.q)} if op == "move" else {"ok": True}
            return {"ok": False, "error": "bad_request", "message": f"unknown op {op!r}"}

    def start(self) -> FakeRobotServer:
        """Serve on a background thread; returns self."""
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and close the listening socket."""
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join()
            self._thread = None
        self._server.server_close()

    def __enter__(self) -> FakeRobotServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="a fake robot of the eigenservo TCP protocol")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=5555)
    args = parser.parse_args(argv)
    server = FakeRobotServer(host=args.host, port=args.port)
    print(f"fake robot listening on {server.address} (Ctrl-C stops)", flush=True)
    try:
        server._server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server._server.server_close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
