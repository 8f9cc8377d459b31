"""Displacements of the camera from its desired pose, over named DOFs.

``x, y, z``: translation [m] in the world axes; ``theta``: rotation [rad]
about the world vertical through the tool point (the SCARA's wrist roll: the
camera, beside the gripper, swings about it); ``rx, ry, rz``: small rotations
[rad] about the camera's own axes through its optical centre (x right, y down,
z along the optical axis), at the desired pose.  The composition order is
fixed: first ``(rx, ry, rz)`` at the camera, then ``theta`` about the pivot,
then the translation, so that with ``rx = ry = rz = 0`` a displacement means
what it always meant on the SCARA.

``theta`` and ``rz`` overlap (the optical axis is vertical at the desired
pose): reading a displacement back from a pose needs a convention for where
the rotation about the vertical goes (:func:`decompose`, ``twist``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .frames import matrix_from_rotvec, rot_z, rotvec_from_matrix

__all__ = ["ALL_DOF_NAMES", "Twist", "compose", "decompose", "twist_for"]

ALL_DOF_NAMES = ("x", "y", "z", "theta", "rx", "ry", "rz")
Twist = Literal["theta", "rz"]


def compose(q: ArrayLike, T_world_camera0: ArrayLike, pivot: ArrayLike) -> NDArray[np.float64]:
    """T_world_camera (4, 4) of displacement ``q`` (7,) over :data:`ALL_DOF_NAMES`.

    Parameters
    ----------
    q : (7,) array: x, y, z [m], theta, rx, ry, rz [rad].
    T_world_camera0 : (4, 4) the desired camera pose.
    pivot : (3,) the tool point at the desired pose [m] (``theta``'s axis is the
        vertical through it).
    """
    qa = np.asarray(q, dtype=np.float64).reshape(7)
    T0 = np.asarray(T_world_camera0, dtype=np.float64)
    c = np.asarray(pivot, dtype=np.float64)
    Rt = rot_z(qa[3])
    T = np.eye(4)
    T[:3, :3] = Rt @ T0[:3, :3] @ matrix_from_rotvec(qa[4:7])
    T[:3, 3] = c + Rt @ (T0[:3, 3] - c) + qa[:3]
    return T


def decompose(
    T_world_camera: ArrayLike,
    T_world_camera0: ArrayLike,
    pivot: ArrayLike,
    *,
    twist: Twist = "rz",
) -> NDArray[np.float64]:
    """The displacement (7,) whose :func:`compose` is ``T_world_camera``.

    ``twist="rz"`` puts the whole rotation into (rx, ry, rz) and theta = 0;
    ``twist="theta"`` chooses theta so that rz = 0 (then a pose reached by a
    displacement with rz = 0 reads back exactly).  See :func:`compose`.
    """
    T = np.asarray(T_world_camera, dtype=np.float64)
    T0 = np.asarray(T_world_camera0, dtype=np.float64)
    c = np.asarray(pivot, dtype=np.float64)
    R, R0 = T[:3, :3], T0[:3, :3]

    def rot_part(theta: float) -> NDArray[np.float64]:
        return rotvec_from_matrix(R0.T @ rot_z(-theta) @ R)

    theta = 0.0
    if twist == "theta":
        # rz grows with theta at unit rate to first order: Newton converges in a few steps
        theta = float(np.arctan2(R[1, 0], R[0, 0]) - np.arctan2(R0[1, 0], R0[0, 0]))
        theta = (theta + np.pi) % (2 * np.pi) - np.pi
        for _ in range(50):
            g = float(rot_part(theta)[2])
            theta -= g
            if abs(g) < 1e-15:
                break
    elif twist != "rz":
        raise ValueError(f"twist must be 'theta' or 'rz', got {twist!r}")
    r = rot_part(theta)
    if twist == "theta":
        r[2] = 0.0
    xyz = T[:3, 3] - c - rot_z(theta) @ (T0[:3, 3] - c)
    return np.array([*xyz, theta, *r])


def twist_for(dofs: tuple[str, ...]) -> Twist:
    """Where the rotation about the vertical is read back: ``theta`` if ``dofs`` has it and not rz."""
    return "theta" if "theta" in dofs and "rz" not in dofs else "rz"
