"""The pybullet world as a :class:`~app.devices.Camera` and a :class:`~app.devices.Robot`.

:class:`SimulatedRig` wraps a ``rig.World``: its window and capture become
camera frames and its moves robot moves, with ``rig.Unreachable`` raised as
:class:`app.devices.Unreachable` so that the engine catches one error type
for every robot.  The scene's own state (turntable, simulated clock, the
true desired pose) stays on ``.world``: no real device has it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import rig

from .protocols import Frame, Unreachable

__all__ = ["SimulatedRig"]


class SimulatedRig:
    """A ``rig.World`` seen as a camera and a robot (moves teleport, as in learning).

    Parameters
    ----------
    world : rig.World
        Owned by the caller (closing the rig does not close it).
    teleport : bool
        ``move_to`` resets the joints exactly (True, the learning and
        positioning trials) or drives there at finite speed (False).
    """

    def __init__(self, world: Any, *, teleport: bool = True) -> None:
        self.world = world
        self.teleport = teleport

    def window(self) -> NDArray[np.uint8]:
        return np.asarray(self.world.window())

    def grab(self) -> Frame:
        cap = self.world.capture()
        return Frame(cap.window, float(cap.time), cap.rgb)

    def move_to(self, q: ArrayLike) -> None:
        try:
            self.world.move_to(q, teleport=self.teleport)
        except rig.Unreachable as exc:
            raise Unreachable(str(exc)) from exc

    def set_target(self, q: ArrayLike) -> None:
        try:
            self.world.set_target(q)
        except rig.Unreachable as exc:
            raise Unreachable(str(exc)) from exc

    def hand_q(self, dofs: Sequence[str] | None = None) -> NDArray[np.float64]:
        return np.asarray(self.world.hand_q(dofs), dtype=float)
