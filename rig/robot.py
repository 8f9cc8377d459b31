"""The Adept-like SCARA arm: geometry, URDF, analytic kinematics, joint controller.

Frames: world = robot base frame, z up, table top at z = 0. The tool point is
the gripper tip on the wrist-roll axis; the tool yaw is its rotation about
world +z. Joint order everywhere: (shoulder [rad], elbow [rad], quill [m, down
positive], wrist_roll [rad]).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .data import asset_path
from .frames import wrap_angle_rad
from .urdf import DARK, GREY, WHITE, Box, Cylinder, UrdfWriter, hand_visuals, write_urdf

__all__ = [
    "CAMERA_OFFSET",
    "JOINT_NAMES",
    "URDF_ASSET",
    "JointController",
    "Unreachable",
    "fk",
    "ik",
    "urdf_path",
    "urdf_text",
]

URDF_ASSET = "robot/scara.urdf"  # under rig/data/, see rig.data.asset_path

JOINT_NAMES = ("shoulder", "elbow", "quill", "wrist_roll")

# Adept Cobra-800-like proportions [m].
SHOULDER_Z = 0.42  # shoulder axis height above the table
L1 = 0.425  # shoulder -> elbow
L2 = 0.375  # elbow -> quill axis
QUILL_DROP = 0.12  # quill joint -> wrist flange at quill = 0
TOOL_DROP = 0.06  # wrist flange -> gripper tip
TOOL_Z0 = SHOULDER_Z - QUILL_DROP - TOOL_DROP  # tool z at quill = 0
# Camera optical centre in the wrist frame (beside the gripper, looking down).
CAMERA_OFFSET = np.array([0.05, 0.0, -TOOL_DROP + 0.03])
# Hand light in the wrist frame (on the other side of the gripper).
LIGHT_OFFSET = np.array([0.0, 0.045, -0.03])

LOWER = np.array([np.radians(-110.0), np.radians(-150.0), 0.0, -2 * np.pi])
UPPER = np.array([np.radians(110.0), np.radians(150.0), 0.22, 2 * np.pi])
MAX_VEL = np.array([3.0, 3.0, 0.5, 6.0])  # rad/s, rad/s, m/s, rad/s
MAX_ACC = np.array([25.0, 25.0, 4.0, 50.0])


class Unreachable(ValueError):
    """The commanded pose lies outside the arm's workspace or joint limits."""


def _wrap(a: float) -> float:
    return float(wrap_angle_rad(a))


def ik(pose: ArrayLike, *, near_roll: float | None = None) -> NDArray[np.float64]:
    """Analytic inverse kinematics (elbow sign fixed: elbow >= 0).

    Parameters
    ----------
    pose : (4,) array
        Tool point (x, y, z) [m] in the world frame and tool yaw [rad] about +z.
    near_roll : float, optional
        Pick the wrist roll 2*pi-equivalent nearest this value (avoids wrist
        flips while tracking); default wraps it into (-pi, pi].

    Returns
    -------
    (4,) array: shoulder, elbow [rad], quill [m], wrist roll [rad].

    Raises
    ------
    Unreachable
        When the pose is out of reach or violates a joint limit.
    """
    x, y, z, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64))
    r2 = x * x + y * y
    c = (r2 - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    if not -1.0 <= c <= 1.0 or not np.isfinite(c):
        raise Unreachable(
            f"tool point ({x:.4f}, {y:.4f}) m is {np.sqrt(r2):.4f} m from the base axis; "
            f"the arm reaches {abs(L1 - L2):.3f}..{L1 + L2:.3f} m"
        )
    e = float(np.arccos(c))
    s = float(np.arctan2(y, x) - np.arctan2(L2 * np.sin(e), L1 + L2 * np.cos(e)))
    s = _wrap(s)
    d = TOOL_Z0 - z
    roll = _wrap(yaw - s - e)
    if near_roll is not None:
        roll += 2 * np.pi * round((near_roll - roll) / (2 * np.pi))
    joints = np.array([s, e, d, roll])
    bad = (joints < LOWER - 1e-12) | (joints > UPPER + 1e-12)
    if bad.any():
        names = ", ".join(
            f"{JOINT_NAMES[i]}={joints[i]:.4f} not in [{LOWER[i]:.4f}, {UPPER[i]:.4f}]"
            for i in np.flatnonzero(bad)
        )
        raise Unreachable(
            f"pose {np.round([x, y, z, yaw], 5).tolist()} violates joint limits: {names}"
        )
    return joints


def fk(joints: ArrayLike) -> NDArray[np.float64]:
    """Forward kinematics: joints (4,) -> tool pose (x, y, z [m], yaw [rad]) in the world.

    The yaw is wrapped into (-pi, pi].
    """
    s, e, d, roll = (float(v) for v in np.asarray(joints, dtype=np.float64))
    x = L1 * np.cos(s) + L2 * np.cos(s + e)
    y = L1 * np.sin(s) + L2 * np.sin(s + e)
    return np.array([x, y, TOOL_Z0 - d, _wrap(s + e + roll)])


@dataclass
class JointController:
    """Rate- and acceleration-limited joint position controller (trapezoidal profile).

    ``step(dt)`` moves ``position`` towards ``target`` with at most
    ``max_vel`` and ``max_acc`` per joint (the SCARA's ``MAX_VEL`` and
    ``MAX_ACC`` unless given); exact once arrived.  All arrays have shape (n,).
    """

    position: NDArray[np.float64]
    target: NDArray[np.float64]
    velocity: NDArray[np.float64]
    max_vel: NDArray[np.float64] = field(default_factory=lambda: MAX_VEL.copy())
    max_acc: NDArray[np.float64] = field(default_factory=lambda: MAX_ACC.copy())

    @classmethod
    def at(
        cls,
        joints: ArrayLike,
        *,
        max_vel: ArrayLike | None = None,
        max_acc: ArrayLike | None = None,
    ) -> JointController:
        """A controller at rest at ``joints`` (n,)."""
        j = np.array(joints, dtype=np.float64)
        vel = MAX_VEL if max_vel is None else np.asarray(max_vel, dtype=np.float64)
        acc = MAX_ACC if max_acc is None else np.asarray(max_acc, dtype=np.float64)
        if vel.shape != j.shape or acc.shape != j.shape:
            raise ValueError(
                f"joint limits of shape {vel.shape} / {acc.shape} for {j.shape[0]} joints"
            )
        return cls(j.copy(), j.copy(), np.zeros_like(j), vel.copy(), acc.copy())

    def step(self, dt: float) -> None:
        err = self.target - self.position
        # velocity that can still stop in time: v = sqrt(2 a |e|)
        v_stop = np.sign(err) * np.minimum(self.max_vel, np.sqrt(2.0 * self.max_acc * np.abs(err)))
        dv = np.clip(v_stop - self.velocity, -self.max_acc * dt, self.max_acc * dt)
        v = self.velocity + dv
        move = v * dt
        arrive = np.abs(move) >= np.abs(err)
        self.position = np.where(arrive, self.target, self.position + move)
        self.velocity = np.where(arrive, 0.0, v)

    @property
    def settled(self) -> bool:
        return bool(np.all(self.position == self.target))


def urdf_text() -> str:
    """The SCARA URDF (primitives only), generated from the constants of this module."""
    u = UrdfWriter("scara")
    u.link(
        "base_link",
        20.0,
        [
            Box((0.25, 0.25, 0.02), (0.0, 0.0, 0.01), DARK),
            Cylinder(0.08, SHOULDER_Z - 0.06, (0.0, 0.0, (SHOULDER_Z - 0.06) / 2 + 0.02), WHITE),
        ],
    )
    u.link(
        "upper_arm",
        8.0,
        [
            Cylinder(0.085, 0.09, (0.0, 0.0, 0.0), WHITE),
            Box((L1, 0.12, 0.08), (L1 / 2, 0.0, 0.0), WHITE),
        ],
    )
    u.link(
        "forearm",
        5.0,
        [
            Cylinder(0.065, 0.08, (0.0, 0.0, 0.07), GREY),
            Box((L2, 0.10, 0.07), (L2 / 2, 0.0, 0.07), GREY),
            Cylinder(0.055, 0.10, (L2, 0.0, 0.09), GREY),
        ],
    )
    u.link("quill_link", 1.0, [Cylinder(0.012, 0.40, (0.0, 0.0, -QUILL_DROP + 0.20), GREY)])
    u.link("wrist_link", 0.5, hand_visuals(TOOL_DROP, CAMERA_OFFSET, LIGHT_OFFSET))
    u.link("tool", 0.01)
    u.link("camera", 0.01)

    def lim(name: str) -> tuple[float, float, float]:
        i = JOINT_NAMES.index(name)
        return float(LOWER[i]), float(UPPER[i]), float(MAX_VEL[i])

    z = (0.0, 0.0, 1.0)
    u.joint(
        "shoulder",
        "revolute",
        "base_link",
        "upper_arm",
        (0, 0, SHOULDER_Z),
        axis=z,
        limit=lim("shoulder"),
    )
    u.joint("elbow", "revolute", "upper_arm", "forearm", (L1, 0, 0), axis=z, limit=lim("elbow"))
    u.joint(
        "quill",
        "prismatic",
        "forearm",
        "quill_link",
        (L2, 0, 0),
        axis=(0, 0, -1),
        limit=lim("quill"),
    )
    u.joint(
        "wrist_roll",
        "revolute",
        "quill_link",
        "wrist_link",
        (0, 0, -QUILL_DROP),
        axis=z,
        limit=lim("wrist_roll"),
    )
    u.joint("tool_joint", "fixed", "wrist_link", "tool", (0, 0, -TOOL_DROP))
    # camera optical frame (x right, y down, z forward = world -z at rest)
    u.joint(
        "camera_joint", "fixed", "wrist_link", "camera", tuple(CAMERA_OFFSET), rpy=(np.pi, 0, 0)
    )
    return u.text()


def urdf_path() -> Path:
    """The shipped SCARA URDF as a real file (``rig.data.AssetMissing`` if not installed)."""
    return asset_path(URDF_ASSET)


if __name__ == "__main__":
    print(write_urdf(urdf_text(), URDF_ASSET))
