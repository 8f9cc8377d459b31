"""Devices: the :class:`Camera` and :class:`Robot` seams and their implementations.

- :mod:`.protocols` — ``Camera``, ``Robot``, ``Frame``, ``Unreachable``,
  ``DeviceError`` (numpy only; exported here).
- :mod:`.simulated` — ``SimulatedRig``: the pybullet world as both (imports ``rig``).
- :mod:`.opencv_camera` — ``OpenCVCamera``: a device index, video file or stream URL.
- :mod:`.tcp_robot` — ``TcpRobot``: a robot behind the JSON-over-TCP protocol.
- :mod:`.fake_robot` — ``FakeRobotServer``: that protocol's server on 127.0.0.1.

Only the protocols are imported by ``import app.devices``; the others are
imported where used, so a user without pybullet (or OpenCV) can use the rest.
"""

from __future__ import annotations

from .protocols import Camera, DeviceError, Frame, Robot, Unreachable

__all__ = ["Camera", "DeviceError", "Frame", "Robot", "Unreachable"]
