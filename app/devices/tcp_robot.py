"""A robot behind a small JSON-over-TCP protocol: :class:`TcpRobot` (the client side).

The protocol (version 1; the README's "Connecting a real robot" has it too)
---------------------------------------------------------------------------
One TCP connection; the client sends one JSON object per line (UTF-8, ending
in ``\\n``) and the server answers each with one line before the next is sent.
Displacements are named like the columns of ``poses.csv``: ``x_mm, y_mm,
z_mm, theta_deg, rx_deg, ry_deg, rz_deg``, the camera's displacement from
the desired pose (millimetres, degrees; x, y, z along the robot base axes,
theta about base +z).  A DOF left out of a request is 0.

============================================  ===================================================
request                                       answer
============================================  ===================================================
``{"op": "hello"}``                           ``{"ok": true, "protocol": 1, "dofs": ["x_mm", ...]}``
``{"op": "move", "q": {"x_mm": 1.5, ...}}``   once there: ``{"ok": true, "q": {...}}`` (where it is)
``{"op": "target", "q": {...}}``              at once: ``{"ok": true}`` (the robot's controller drives)
``{"op": "where"}``                           ``{"ok": true, "q": {...}}``
``{"op": "frame"}``                           ``{"ok": true, "png": "<base64>", "time_s": 1.25}``
============================================  ===================================================

A refusal is ``{"ok": false, "error": "unreachable", "message": "..."}`` (a
joint limit or the workspace: nothing moved; raised as
:class:`~app.devices.Unreachable`) or ``{"ok": false, "error": "bad_request",
"message": "..."}``.  ``dofs`` in the hello answer lists what the robot moves;
a request with a nonzero value on another DOF is refused here, before it is
sent.  ``frame`` is optional: a server that also has the hand camera says
``"camera": true`` in its hello answer and gives the camera's current frame
as a PNG (8- or 16-bit, grey or colour; read as the learning sets' images
are), ``time_s`` when it was taken (:class:`app.devices.tcp_camera.TcpCamera`,
``--camera tcp://HOST:PORT``).  :mod:`app.devices.fake_robot` is a complete
server on 127.0.0.1.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Mapping, Sequence
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.experiments.config import DOF_COLUMNS, DOF_NAMES
from app.experiments.errors import ConfigError

from .protocols import DeviceError, Unreachable

__all__ = [
    "PROTOCOL_VERSION",
    "ProtocolConnection",
    "TcpRobot",
    "from_si",
    "parse_address",
    "to_si",
]

PROTOCOL_VERSION = 1
#: DOF -> (protocol name, factor from SI (m, rad) to its unit): the poses.csv columns
NAMES = DOF_COLUMNS
_BY_NAME = {name: d for d, (name, _) in NAMES.items()}


def parse_address(address: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` -> (host, port); a ``ConfigError`` naming the expected form otherwise."""
    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "tcp" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise ConfigError(f"robot address {address!r}: use tcp://HOST:PORT")
    return parts.hostname, port


def from_si(q: ArrayLike) -> dict[str, float]:
    """(n,) displacement over ``DOF_NAMES[:n]`` (m, rad) -> protocol names and values (mm, deg)."""
    v = np.asarray(q, dtype=float).ravel()
    if v.size > len(DOF_NAMES) or not np.all(np.isfinite(v)):
        raise ValueError(f"a displacement has at most {len(DOF_NAMES)} finite values, got {v}")
    return {NAMES[d][0]: float(x * NAMES[d][1]) for d, x in zip(DOF_NAMES, v, strict=False)}


def to_si(q: Mapping[str, Any], width: int) -> NDArray[np.float64]:
    """Protocol names and values -> (width,) over ``DOF_NAMES[:width]`` (m, rad); others 0."""
    out = np.zeros(width)
    for name, value in q.items():
        d = _BY_NAME.get(name)
        if d is None:
            raise DeviceError(f"the robot answered an unknown DOF {name!r}")
        i = DOF_NAMES.index(d)
        if i < width:
            out[i] = float(value) / NAMES[d][1]
    return out


class ProtocolConnection:
    """One connection to a server of the protocol, past its ``hello`` (shared by the robot
    and the camera adapters).

    Raises
    ------
    ConfigError
        A malformed address, nothing listening there, or a server that does
        not speak protocol 1 (one line for the command line, exit status 2).
    """

    def __init__(self, address: str, *, timeout_s: float = 30.0) -> None:
        self.address = address
        host, port = parse_address(address)
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise ConfigError(f"cannot connect to the robot at {address}: {exc}") from None
        self._file = self._sock.makefile("rwb")
        try:
            hello = self.call({"op": "hello"})
        except DeviceError as exc:
            self.close()
            raise ConfigError(f"the robot at {address} did not answer hello: {exc}") from None
        if hello.get("protocol") != PROTOCOL_VERSION or not isinstance(hello.get("dofs"), list):
            self.close()
            raise ConfigError(
                f"the server at {address} does not speak the eigenservo robot protocol "
                f"{PROTOCOL_VERSION} (hello answered {hello})"
            )
        unknown = [n for n in hello["dofs"] if n not in _BY_NAME]
        if unknown:
            self.close()
            raise ConfigError(f"the robot at {address} names unknown DOFs {unknown}")
        #: the hello answer
        self.hello: dict[str, Any] = hello

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        """Send one request, return its answer (``ok`` true).

        Raises :class:`~app.devices.Unreachable` on an ``unreachable`` refusal,
        :class:`~app.devices.DeviceError` on any other refusal or a closed connection.
        """
        try:
            self._file.write(json.dumps(request).encode() + b"\n")
            self._file.flush()
            line = self._file.readline()
        except (OSError, ValueError) as exc:  # ValueError: the file was closed
            raise DeviceError(f"the robot at {self.address} stopped answering: {exc}") from None
        if not line:
            raise DeviceError(f"the robot at {self.address} closed the connection")
        try:
            answer = json.loads(line)
        except json.JSONDecodeError:
            raise DeviceError(
                f"the robot at {self.address} answered a line that is not JSON: {line[:80]!r}"
            ) from None
        if not isinstance(answer, dict):
            raise DeviceError(f"the robot at {self.address} answered {answer!r}, not an object")
        if not answer.get("ok"):
            message = str(answer.get("message") or answer)
            if answer.get("error") == "unreachable":
                raise Unreachable(message)
            raise DeviceError(f"the robot at {self.address} refused {request['op']}: {message}")
        return answer

    def close(self) -> None:
        """Close the connection (the server keeps running)."""
        for closer in (self._file.close, self._sock.close):
            try:
                closer()
            except OSError:
                pass


class TcpRobot:
    """A :class:`~app.devices.Robot` that speaks the module's protocol to a server.

    Parameters
    ----------
    address : str
        ``tcp://HOST:PORT``.
    timeout_s : float
        Longest wait for one answer (a ``move`` answers once the robot has
        arrived: allow for the slowest move).

    Raises
    ------
    ConfigError
        A malformed address, nothing listening there, or a server that does
        not speak protocol 1 (one line for the command line, exit status 2).
    """

    def __init__(self, address: str, *, timeout_s: float = 30.0) -> None:
        self.address = address
        self._conn = ProtocolConnection(address, timeout_s=timeout_s)
        #: the DOFs the robot moves, e.g. ("x", "y", "theta")
        self.dofs: tuple[str, ...] = tuple(_BY_NAME[n] for n in self._conn.hello["dofs"])
        # the SCARA's width (x, y, z, theta) unless the robot turns about its own axes
        self.width = 4 if all(DOF_NAMES.index(d) < 4 for d in self.dofs) else len(DOF_NAMES)

    def _call(self, request: dict[str, Any]) -> dict[str, Any]:
        return self._conn.call(request)

    def _request_q(self, q: ArrayLike) -> dict[str, float]:
        named = from_si(q)
        extra = [n for n, v in named.items() if _BY_NAME[n] not in self.dofs and v != 0.0]
        if extra:
            raise Unreachable(
                f"the robot at {self.address} moves {', '.join(NAMES[d][0] for d in self.dofs)}, "
                f"not {', '.join(extra)}"
            )
        return {n: v for n, v in named.items() if _BY_NAME[n] in self.dofs}

    def move_to(self, q: ArrayLike) -> None:
        """Move to ``q`` (m, rad, over ``DOF_NAMES``) and return once the robot is there."""
        self._call({"op": "move", "q": self._request_q(q)})

    def set_target(self, q: ArrayLike) -> None:
        """Send the reference ``q``; the robot's own controller drives there."""
        self._call({"op": "target", "q": self._request_q(q)})

    def hand_q(self, dofs: Sequence[str] | None = None) -> NDArray[np.float64]:
        """Where the robot says the camera is, (4,) or (7,) over ``DOF_NAMES`` (m, rad)."""
        answer = self._call({"op": "where"})
        return to_si(answer.get("q") or {}, self.width)

    def close(self) -> None:
        """Close the connection (the server keeps running)."""
        self._conn.close()

    def __enter__(self) -> TcpRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
