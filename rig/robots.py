"""The rig's two robots behind one interface: which joints, which DOFs, where a q puts them.

``scara`` (``rig.robot``): x, y, z, theta.  ``arm6`` (``rig.arm6``): all of
``rig.displacement.ALL_DOF_NAMES``.  Both carry the same hand (camera and
light), so the desired camera pose, the window and its footprint are the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from . import arm6, robot
from .config import ROBOTS, RobotName
from .data import asset_path
from .displacement import ALL_DOF_NAMES, Twist, compose, decompose
from .frames import rot_z, rotvec_from_matrix, wrap_angle_rad

__all__ = [
    "ROBOTS",
    "ROBOT_DOFS",
    "T_TOOL_CAMERA",
    "Kinematics",
    "RobotName",
    "kinematics",
    "urdf_path",
]

ROBOT_DOFS: dict[str, tuple[str, ...]] = {"scara": ("x", "y", "z", "theta"), "arm6": ALL_DOF_NAMES}

# Camera optical frame in the tool frame (x right, y down, z forward = tool -z).
T_TOOL_CAMERA = np.eye(4)
T_TOOL_CAMERA[:3, :3] = np.diag([1.0, -1.0, -1.0])
T_TOOL_CAMERA[:3, 3] = robot.CAMERA_OFFSET + np.array([0.0, 0.0, robot.TOOL_DROP])


def urdf_path(name: str = "scara") -> Path:
    """The shipped URDF of robot ``name`` as a real file (``rig.AssetMissing`` if not installed)."""
    if name == "scara":
        return robot.urdf_path()
    if name == "arm6":
        return asset_path(arm6.URDF_ASSET)
    raise ValueError(f"unknown robot {name!r}; choose one of {', '.join(ROBOTS)}")


class Kinematics(Protocol):
    """What the world needs of a robot, given the desired tool pose at rest."""

    name: str
    joint_names: tuple[str, ...]
    dofs: tuple[str, ...]
    max_vel: NDArray[np.float64]
    max_acc: NDArray[np.float64]

    def joints_for(
        self, q: NDArray[np.float64], near: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        """Joints that put the camera at displacement ``q`` (over :attr:`dofs`)."""
        ...

    def T_world_tool(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        """(4, 4) tool frame of ``joints`` (forward kinematics)."""
        ...

    def tool_pose(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        """(4,) tool point (x, y, z) [m] and yaw [rad] of its x axis about world +z."""
        ...

    def hand_q(self, joints: NDArray[np.float64], twist: Twist) -> NDArray[np.float64]:
        """Displacement (over :attr:`dofs`) of the camera at ``joints``."""
        ...

    def noise_state(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pose numbers that seed the sensor noise (a function of the pose, not the joints)."""
        ...


class ScaraKinematics:
    """The SCARA: q = (x, y, z, theta) added to the tool pose (x, y, z, yaw)."""

    name = "scara"
    joint_names: tuple[str, ...] = robot.JOINT_NAMES
    dofs: tuple[str, ...] = ROBOT_DOFS["scara"]
    max_vel = robot.MAX_VEL
    max_acc = robot.MAX_ACC

    def __init__(self, tool_point: NDArray[np.float64], yaw: float) -> None:
        self.pose_des = np.array([*tool_point, yaw])

    def joints_for(
        self, q: NDArray[np.float64], near: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        return robot.ik(self.pose_des + q, near_roll=None if near is None else float(near[3]))

    def tool_pose(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        return robot.fk(joints)

    def T_world_tool(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        x, y, z, yaw = robot.fk(joints)
        T = np.eye(4)
        T[:3, :3] = rot_z(yaw)
        T[:3, 3] = (x, y, z)
        return T

    def hand_q(self, joints: NDArray[np.float64], twist: Twist) -> NDArray[np.float64]:
        d = robot.fk(joints) - self.pose_des
        d[3] = float(wrap_angle_rad(d[3]))
        return d

    def noise_state(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        return robot.fk(joints)  # pose, not joints: the roll's 2 pi branch does not matter


class Arm6Kinematics:
    """The six-axis arm: q over all seven DOF names (``rig.displacement``)."""

    name = "arm6"
    joint_names: tuple[str, ...] = arm6.JOINT_NAMES
    dofs: tuple[str, ...] = ROBOT_DOFS["arm6"]
    max_vel = arm6.MAX_VEL
    max_acc = arm6.MAX_ACC

    def __init__(self, tool_point: NDArray[np.float64], yaw: float) -> None:
        T = np.eye(4)
        T[:3, :3] = rot_z(yaw)
        T[:3, 3] = tool_point
        self.T_world_tool0 = T
        self.T_world_camera0 = T @ T_TOOL_CAMERA
        self.pivot = np.asarray(tool_point, dtype=np.float64).copy()
        self._T_camera_tool = np.linalg.inv(T_TOOL_CAMERA)

    def joints_for(
        self, q: NDArray[np.float64], near: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        T_wc = compose(q, self.T_world_camera0, self.pivot)
        return arm6.ik(T_wc @ self._T_camera_tool, near=near)

    def T_world_tool(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        return arm6.fk(joints)

    def tool_pose(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        T = arm6.fk(joints)
        return np.array([*T[:3, 3], np.arctan2(T[1, 0], T[0, 0])])

    def hand_q(self, joints: NDArray[np.float64], twist: Twist) -> NDArray[np.float64]:
        T_wc = arm6.fk(joints) @ T_TOOL_CAMERA
        return decompose(T_wc, self.T_world_camera0, self.pivot, twist=twist)

    def noise_state(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        T = arm6.fk(joints)
        return np.concatenate([T[:3, 3], rotvec_from_matrix(T[:3, :3])])


def kinematics(name: str, tool_point: NDArray[np.float64], yaw: float) -> Kinematics:
    """The kinematics of robot ``name`` with the desired tool point (3,) [m] and yaw [rad]."""
    if name == "scara":
        return ScaraKinematics(tool_point, yaw)
    if name == "arm6":
        return Arm6Kinematics(tool_point, yaw)
    raise ValueError(f"unknown robot {name!r}; choose one of {', '.join(ROBOTS)}")
