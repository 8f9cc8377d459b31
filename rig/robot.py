"""The Adept-like SCARA arm: geometry, URDF, analytic kinematics, joint controller.

Frames: world = robot base frame, z up, table top at z = 0. The tool point is
the gripper tip on the wrist-roll axis; the tool yaw is its rotation about
world +z. Joint order everywhere: (shoulder [rad], elbow [rad], quill [m, down
positive], wrist_roll [rad]).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .data import asset_path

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

LOWER = np.array([np.radians(-110.0), np.radians(-150.0), 0.0, -2 * np.pi])
UPPER = np.array([np.radians(110.0), np.radians(150.0), 0.22, 2 * np.pi])
MAX_VEL = np.array([3.0, 3.0, 0.5, 6.0])  # rad/s, rad/s, m/s, rad/s
MAX_ACC = np.array([25.0, 25.0, 4.0, 50.0])


class Unreachable(ValueError):
    """The commanded pose lies outside the arm's workspace or joint limits."""


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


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
    ``MAX_VEL`` and ``MAX_ACC`` per joint; exact once arrived.
    """

    position: NDArray[np.float64]
    target: NDArray[np.float64]
    velocity: NDArray[np.float64]

    @classmethod
    def at(cls, joints: ArrayLike) -> JointController:
        j = np.array(joints, dtype=np.float64)
        return cls(position=j.copy(), target=j.copy(), velocity=np.zeros(4))

    def step(self, dt: float) -> None:
        err = self.target - self.position
        # velocity that can still stop in time: v = sqrt(2 a |e|)
        v_stop = np.sign(err) * np.minimum(MAX_VEL, np.sqrt(2.0 * MAX_ACC * np.abs(err)))
        dv = np.clip(v_stop - self.velocity, -MAX_ACC * dt, MAX_ACC * dt)
        v = self.velocity + dv
        move = v * dt
        arrive = np.abs(move) >= np.abs(err)
        self.position = np.where(arrive, self.target, self.position + move)
        self.velocity = np.where(arrive, 0.0, v)

    @property
    def settled(self) -> bool:
        return bool(np.all(self.position == self.target))


def _mat(rgba: str) -> str:
    return "rgba_" + rgba.replace(" ", "_").replace(".", "p")


def _box(size: tuple[float, float, float], xyz: tuple[float, float, float], rgba: str) -> str:
    return (
        f'    <visual><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/>'
        f'<geometry><box size="{size[0]} {size[1]} {size[2]}"/></geometry>'
        f'<material name="{_mat(rgba)}"><color rgba="{rgba}"/></material></visual>\n'
    )


def _cyl(radius: float, length: float, xyz: tuple[float, float, float], rgba: str) -> str:
    return (
        f'    <visual><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/>'
        f'<geometry><cylinder radius="{radius}" length="{length}"/></geometry>'
        f'<material name="{_mat(rgba)}"><color rgba="{rgba}"/></material></visual>\n'
    )


def _inertial(mass: float) -> str:
    return (
        f'    <inertial><mass value="{mass}"/>'
        '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>\n'
    )


def urdf_text() -> str:
    """The SCARA URDF (primitives only), generated from the constants of this module."""
    grey, dark, white, black = (
        "0.75 0.76 0.78 1",
        "0.25 0.26 0.28 1",
        "0.93 0.93 0.9 1",
        "0.08 0.08 0.09 1",
    )
    wrist_len = 0.03
    parts = ['<?xml version="1.0"?>\n<robot name="scara">\n']
    parts.append(
        '  <link name="base_link">\n'
        + _inertial(20.0)
        + _box((0.25, 0.25, 0.02), (0.0, 0.0, 0.01), dark)
        + _cyl(0.08, SHOULDER_Z - 0.06, (0.0, 0.0, (SHOULDER_Z - 0.06) / 2 + 0.02), white)
        + "  </link>\n"
    )
    parts.append(
        '  <link name="upper_arm">\n'
        + _inertial(8.0)
        + _cyl(0.085, 0.09, (0.0, 0.0, 0.0), white)
        + _box((L1, 0.12, 0.08), (L1 / 2, 0.0, 0.0), white)
        + "  </link>\n"
    )
    parts.append(
        '  <link name="forearm">\n'
        + _inertial(5.0)
        + _cyl(0.065, 0.08, (0.0, 0.0, 0.07), grey)
        + _box((L2, 0.10, 0.07), (L2 / 2, 0.0, 0.07), grey)
        + _cyl(0.055, 0.10, (L2, 0.0, 0.09), grey)
        + "  </link>\n"
    )
    parts.append(
        '  <link name="quill_link">\n'
        + _inertial(1.0)
        + _cyl(0.012, 0.40, (0.0, 0.0, -QUILL_DROP + 0.20), grey)
        + "  </link>\n"
    )
    cam = CAMERA_OFFSET
    parts.append(
        '  <link name="wrist_link">\n'
        + _inertial(0.5)
        + _cyl(0.03, wrist_len, (0.0, 0.0, -wrist_len / 2), dark)
        + _box((0.06, 0.02, 0.01), (0.03, 0.0, -0.005), dark)
        + _box((0.02, 0.03, 0.012), (0.0, 0.03, -0.006), dark)
        + _cyl(0.006, 0.02, (0.0, 0.045, -0.02), "1 0.95 0.7 1")
        + _box(
            (0.012, 0.02, TOOL_DROP - wrist_len), (0.0, 0.008, -(TOOL_DROP + wrist_len) / 2), black
        )
        + _box(
            (0.012, 0.02, TOOL_DROP - wrist_len), (0.0, -0.008, -(TOOL_DROP + wrist_len) / 2), black
        )
        + _cyl(0.012, 0.03, (cam[0], cam[1], cam[2] + 0.015), black)
        + "  </link>\n"
    )
    parts.append('  <link name="tool">\n' + _inertial(0.01) + "  </link>\n")
    parts.append('  <link name="camera">\n' + _inertial(0.01) + "  </link>\n")
    lim = {n: (LOWER[i], UPPER[i], MAX_VEL[i]) for i, n in enumerate(JOINT_NAMES)}

    def joint(
        name: str, kind: str, parent: str, child: str, xyz: tuple[float, ...], axis: str
    ) -> str:
        lo, hi, v = lim[name]
        return (
            f'  <joint name="{name}" type="{kind}">\n'
            f'    <parent link="{parent}"/><child link="{child}"/>\n'
            f'    <origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" rpy="0 0 0"/>\n'
            f'    <axis xyz="{axis}"/>\n'
            f'    <limit lower="{lo:.6f}" upper="{hi:.6f}" effort="100" velocity="{v}"/>\n'
            "  </joint>\n"
        )

    parts.append(
        joint("shoulder", "revolute", "base_link", "upper_arm", (0, 0, SHOULDER_Z), "0 0 1")
    )
    parts.append(joint("elbow", "revolute", "upper_arm", "forearm", (L1, 0, 0), "0 0 1"))
    parts.append(joint("quill", "prismatic", "forearm", "quill_link", (L2, 0, 0), "0 0 -1"))
    parts.append(
        joint("wrist_roll", "revolute", "quill_link", "wrist_link", (0, 0, -QUILL_DROP), "0 0 1")
    )
    parts.append(
        '  <joint name="tool_joint" type="fixed">\n'
        '    <parent link="wrist_link"/><child link="tool"/>\n'
        f'    <origin xyz="0 0 {-TOOL_DROP}" rpy="0 0 0"/>\n  </joint>\n'
    )
    # camera optical frame (x right, y down, z forward = world -z at rest)
    parts.append(
        '  <joint name="camera_joint" type="fixed">\n'
        '    <parent link="wrist_link"/><child link="camera"/>\n'
        f'    <origin xyz="{cam[0]} {cam[1]} {cam[2]}" rpy="{np.pi:.9f} 0 0"/>\n  </joint>\n'
    )
    parts.append("</robot>\n")
    return "".join(parts)


def urdf_path() -> Path:
    """The shipped SCARA URDF as a real file (``rig.data.AssetMissing`` if not installed)."""
    return asset_path(URDF_ASSET)


def write_urdf(path: Path | None = None) -> Path:
    """Write :func:`urdf_text` to ``path`` (default: the source tree's ``rig/data/robot/scara.urdf``)."""
    if path is None:
        path = Path(__file__).resolve().parent / "data" / URDF_ASSET
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf_text())
    return path


if __name__ == "__main__":
    print(write_urdf())
