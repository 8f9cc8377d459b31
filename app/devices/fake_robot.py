"""A robot server speaking the :mod:`app.devices.tcp_robot` protocol, on 127.0.0.1.

:class:`FakeRobotServer` holds a displacement and answers ``hello``, ``move``,
``target`` and ``where`` as a real robot's server would: a ``move`` or
``target`` beyond the joint limits (a box of half-ranges per DOF) is refused
as ``unreachable`` and nothing moves.  A ``target`` is reached at once (no
dynamics).  ``disconnect_after`` closes the connection after that many
requests, as a controller that crashes mid-run.  Given a ``camera`` (a
function of where the robot is, e.g. :class:`RigView`: the simulator's
window rendered there) it also answers ``frame``, so that learning and
positioning over TCP are a real round trip: a move, then the image the hand
sees there.  It is the server the tests use, and a template for a real
robot's (``python -m app.devices.fake_robot --port 5555 [--scene pcb]`` runs one).
"""

from __future__ import annotations

import argparse
import json
import queue
import socketserver
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .tcp_robot import _BY_NAME, NAMES, PROTOCOL_VERSION, to_si

__all__ = ["FakeRobotServer", "RigView"]

#: what the fake robot's camera sees: where the robot is (protocol names, mm / deg) -> a frame
CameraFn = Callable[[Mapping[str, float]], NDArray[np.uint8]]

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
    camera : callable, optional
        ``camera(q) -> (H, W) uint8`` (or BGR) frame at the robot's ``q``;
        with it the hello answer says ``"camera": true`` and ``frame`` is served.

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
        camera: CameraFn | None = None,
    ) -> None:
        self.limits = dict(DEFAULT_LIMITS if limits is None else limits)
        bad = [n for n in self.limits if n not in _BY_NAME]
        if bad:
            names = ", ".join(n for n, _ in NAMES.values())
            raise ValueError(f"unknown DOF name(s) {bad} (use {names})")
        self.q = {n: 0.0 for n in self.limits}
        self.requests: list[dict[str, Any]] = []
        self.disconnect_after = disconnect_after
        self.camera = camera
        self._t0 = time.monotonic()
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
                hello = {"ok": True, "protocol": PROTOCOL_VERSION, "dofs": list(self.limits)}
                return {**hello, "camera": True} if self.camera is not None else hello
            if op == "frame":
                if self.camera is None:
                    return {"ok": False, "error": "bad_request", "message": "no camera here"}
                from .tcp_camera import encode_frame

                try:
                    png = encode_frame(self.camera(dict(self.q)))
                except Exception as exc:  # the camera's failure is the client's DeviceError
                    return {"ok": False, "error": "camera", "message": str(exc)}
                return {"ok": True, "png": png, "time_s": time.monotonic() - self._t0}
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


class RigView:
    """The simulator's window where the fake robot is: a ``camera`` for :class:`FakeRobotServer`.

    A ``rig.World`` of ``rig_config`` on a thread of its own (a pybullet
    client is used by one thread; the server answers on several), moved
    exactly (teleported) to the robot's ``q`` before each window.

    Parameters
    ----------
    rig_config : rig.RigConfig
        E.g. ``app.experiments.learning.rig_config(learn_config)``: the
        scene, window and seed the images are rendered with.
    width : int
        4 (x, y, z, theta) or 7 (and rx, ry, rz: the arm).
    """

    def __init__(self, rig_config: Any, *, width: int = 4) -> None:
        self.width = width
        self._requests: queue.Queue[Any] = queue.Queue()
        self._started: queue.Queue[BaseException | None] = queue.Queue()
        self._thread = threading.Thread(target=self._serve, args=(rig_config,), daemon=True)
        self._thread.start()
        err = self._started.get()
        if err is not None:
            raise err

    def _serve(self, rig_config: Any) -> None:
        import rig

        try:
            world = rig.World(rig_config)
        except BaseException as exc:  # reported to the constructor's thread
            self._started.put(exc)
            return
        self._started.put(None)
        with world:
            while (item := self._requests.get()) is not None:
                q, answer = item
                try:
                    world.move_to(q, teleport=True)
                    answer.put(np.asarray(world.window()))
                except Exception as exc:  # e.g. rig.Unreachable: the caller's error
                    answer.put(exc)

    def __call__(self, q: Mapping[str, float]) -> NDArray[np.uint8]:
        answer: queue.Queue[Any] = queue.Queue()
        self._requests.put((to_si(q, self.width), answer))
        out = answer.get()
        if isinstance(out, Exception):
            raise out
        return out  # type: ignore[no-any-return]

    def close(self) -> None:
        """Stop the render thread and close its world."""
        if self._thread.is_alive():
            self._requests.put(None)
            self._thread.join()

    def __enter__(self) -> RigView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="a fake robot of the eigenservo TCP protocol")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=5555)
    parser.add_argument(
        "--scene", help="also serve the camera: the simulator's window of this scene "
        "(rendered where the robot is)",
    )  # fmt: skip
    parser.add_argument("--window", type=int, default=None, help="with --scene: window side [px]")
    args = parser.parse_args(argv)
    view = None
    if args.scene:
        from app.experiments.learning import learn_config_for_scene, rig_config

        kw = {} if args.window is None else {"window_px": args.window}
        view = RigView(rig_config(learn_config_for_scene(args.scene, **kw)))
    server = FakeRobotServer(host=args.host, port=args.port, camera=view)
    camera = f", camera: {args.scene}" if view is not None else ""
    print(f"fake robot listening on {server.address}{camera} (Ctrl-C stops)", flush=True)
    try:
        server._server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server._server.server_close()
        if view is not None:
            view.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
