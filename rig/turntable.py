"""Turntable geometry read from a world: the circle the desired pose rides on.

Found by turning the table and reading where the desired pose goes (so it
holds for any scene that mounts its object on the table); the table is put
back where it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["TurntableCircle", "turntable_circle", "visuals_turned"]


@dataclass(frozen=True)
class TurntableCircle:
    """The circle of the desired pose about the turntable axis.

    Attributes
    ----------
    centre_m : ndarray of shape (3,)
        Centre on the table's plane (z = 0) [m, world frame].
    radius_m : float
        Distance of the desired pose from the axis [m].
    """

    centre_m: NDArray[np.float64]
    radius_m: float


def turntable_circle(world: Any) -> TurntableCircle | None:
    """The desired pose's circle, or None if turning the table does not turn the object.

    With p0, p1 the desired pose (world xy) at the table's angle and 90 deg
    further, p1 = c + R(90 deg)(p0 - c) gives the centre c; the radius is |p0 - c|.
    """
    a0 = float(world.turntable_angle)
    rest = np.asarray(world.rest_pose(), float)
    try:
        world.set_turntable_angle(a0 + math.pi / 2)
        q1 = np.asarray(world.target_q(), float)
        world.set_turntable_angle(a0)
        q0 = np.asarray(world.target_q(), float)
    finally:
        world.set_turntable_angle(a0)
    if abs(q1[3] - q0[3]) < 1e-9:
        return None
    p0, p1 = rest[:2] + q0[:2], rest[:2] + q1[:2]
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    c = np.linalg.solve(np.eye(2) - R, p1 - R @ p0)
    return TurntableCircle(np.array([c[0], c[1], 0.0]), float(np.linalg.norm(p0 - c)))


def visuals_turned(world: Any, delta_rad: float) -> Any:
    """``world.object_visuals()`` with the table turned by ``delta_rad`` (then turned back):
    the bodies whose pose changed ride on the table."""
    a0 = float(world.turntable_angle)
    try:
        world.set_turntable_angle(a0 + delta_rad)
        return world.object_visuals()
    finally:
        world.set_turntable_angle(a0)
