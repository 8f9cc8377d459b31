"""The engine's two seams to the world: a :class:`Camera` and a :class:`Robot`.

Learning, positioning and tracking (``app.experiments``) see the hand-eye
system only through these two protocols, so a real camera and a real robot
plug in where the pybullet world does (``app.devices.simulated.SimulatedRig``).
This module imports numpy only: a user without pybullet can implement and
test an adapter against it.

Units and frames: ``q`` is the camera's displacement from the desired pose,
an array over ``(x, y, z, theta)`` (four values, the SCARA's) or ``(x, y, z,
theta, rx, ry, rz)`` (seven, the six-axis arm's), metres and radians, x/y/z
along the robot base axes, theta about base +z (README, "Conventions").  The
desired pose is whatever the user taught the robot as q = 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Camera", "DeviceError", "Frame", "Robot", "Unreachable"]


class Unreachable(ValueError):
    """A displacement outside the robot's workspace or joint limits (the message says which).

    A ``ValueError``: the command line reports it as one line with exit status 2.
    """


class DeviceError(RuntimeError):
    """A camera or robot that stopped answering (a closed connection, the end of a video).

    A run that meets one stops and keeps what it recorded; the message names
    the device and what happened.
    """


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    Attributes
    ----------
    window : ndarray of shape (H, W) uint8
        The fixed window cut out of the frame (the visual input, grey).
    time_s : float
        When the frame was taken [s]: the video's own clock for a file,
        ``time.monotonic()`` for a live device, simulated time for the rig.
    full : ndarray of shape (Hf, Wf) or (Hf, Wf, 3) uint8, optional
        The whole frame (grey, or RGB), for display; None if the camera has none.
    """

    window: NDArray[np.uint8]
    time_s: float
    full: NDArray[np.uint8] | None = None


@runtime_checkable
class Camera(Protocol):
    """A camera on the hand that gives the fixed window.

    An implementation raises :class:`DeviceError` when it cannot give a frame
    (a disconnected device; the end of a video file).
    """

    def window(self) -> NDArray[np.uint8]:
        """The window now: (H, W) uint8 grey."""
        ...

    def grab(self) -> Frame:
        """The window, the full frame (if any) and the time it was taken."""
        ...


@runtime_checkable
class Robot(Protocol):
    """A robot that moves the camera by displacements from the desired pose.

    ``q`` in every method: see the module docstring.  ``move_to`` and
    ``set_target`` raise :class:`Unreachable` for a displacement beyond the
    workspace or the joint limits (and do not move), :class:`DeviceError`
    when the robot stops answering.
    """

    def move_to(self, q: ArrayLike) -> None:
        """Move to displacement ``q`` and return once there."""
        ...

    def set_target(self, q: ArrayLike) -> None:
        """Set the reference the robot's own controller drives to; return at once."""
        ...

    def hand_q(self, dofs: Sequence[str] | None = None) -> NDArray[np.float64]:
        """Where the camera is now, as a displacement (the robot's joint readings).

        ``dofs``: the learned DOFs, for a robot on which two names read the
        same motion (the arm's theta and rz); others ignore it.
        """
        ...
