"""The hand camera of a robot server, over the TCP robot protocol: :class:`TcpCamera`.

A server of :mod:`app.devices.tcp_robot`'s protocol that also has the camera
(its hello says ``"camera": true``) answers ``{"op": "frame"}`` with the
current frame as a base64 PNG.  The frame is read as the learning sets'
images are (:func:`app.experiments.recorded.to_grey`: 16-bit ``>> 8``,
colour by ``BGR2GRAY``) and the fixed window is cut out of it.  A frame taken
after ``move`` has answered shows the robot where it stopped: no stale
frames in a buffer, which a ``cv2.VideoCapture`` of a live camera can hold.
"""

from __future__ import annotations

import base64
import binascii
import time

import cv2
import numpy as np
from numpy.typing import NDArray

from app.experiments.errors import ConfigError

from .protocols import DeviceError, Frame
from .tcp_robot import ProtocolConnection
from .window import WindowCut

__all__ = ["TcpCamera", "decode_frame", "encode_frame"]


def encode_frame(image: NDArray[np.uint8]) -> str:
    """An (H, W) grey or (H, W, 3) BGR image -> the protocol's base64 PNG text."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ValueError("could not encode the frame as PNG")
    return base64.b64encode(buf.tobytes()).decode("ascii")


def decode_frame(text: object, address: str) -> NDArray[np.uint8]:
    """The protocol's base64 PNG text -> (H, W) uint8 grey; DeviceError if it is not one."""
    from app.experiments.recorded import RecordedSetError, to_grey

    if not isinstance(text, str):
        raise DeviceError(f"the camera at {address} answered a frame without a png text")
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise DeviceError(f"the camera at {address} sent a frame that is not base64") from None
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DeviceError(f"the camera at {address} sent a frame that is not an image")
    try:
        return to_grey(img, f"the frame from {address}")
    except RecordedSetError as exc:
        raise DeviceError(str(exc)) from None


class TcpCamera:
    """A :class:`~app.devices.Camera`: the ``frame`` op of a robot server.

    Parameters
    ----------
    address : str
        ``tcp://HOST:PORT`` (the robot's server; a connection of its own).
    window_px : int or (height, width)
        The window's size (a model's ``image_shape``).
    window_at_px : (x, y), optional
        The window's centre in the frames; default the frame's centre.
    timeout_s : float
        Longest wait for one frame.

    Raises
    ------
    ConfigError
        Nothing listening, not the protocol, a server without a camera, or a
        window that does not fit in its frames.
    """

    def __init__(
        self,
        address: str,
        *,
        window_px: int | tuple[int, int],
        window_at_px: tuple[int, int] | None = None,
        timeout_s: float = 30.0,
    ) -> None:
        self.address = address
        self._conn = ProtocolConnection(address, timeout_s=timeout_s)
        if self._conn.hello.get("camera") is not True:
            self._conn.close()
            raise ConfigError(
                f"the robot server at {address} has no camera (its hello does not say "
                '"camera": true): give --camera a device, a video file or a stream URL'
            )
        self._cut = WindowCut(window_px, window_at_px)
        self.window_shape = self._cut.window_shape
        #: frames grabbed so far
        self.frames = 0
        try:  # a window that does not fit fails before the run starts
            self.grab()
        except (ConfigError, DeviceError):
            self._conn.close()
            raise
        self.frames = 0

    def grab(self) -> Frame:
        """The current frame: window (H, W) uint8 grey, the server's time and the full frame."""
        answer = self._conn.call({"op": "frame"})
        grey = decode_frame(answer.get("png"), self.address)
        t = answer.get("time_s")
        self.frames += 1
        when = float(t) if isinstance(t, int | float) else time.monotonic()
        return Frame(self._cut(grey), when, grey)

    def window(self) -> NDArray[np.uint8]:
        """The window of the current frame."""
        return self.grab().window

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> TcpCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
