"""A Puma-560-like six-axis arm: geometry, URDF, analytic kinematics.

Frames: world = robot base frame, z up, table top at z = 0 (as the SCARA's).
Joint order everywhere: ``JOINT_NAMES`` = (waist, shoulder, elbow, wrist_roll,
wrist_pitch, flange_roll) [rad]. The arm has no shoulder or elbow offsets and a
spherical wrist, so its inverse kinematics is closed-form: the wrist centre
fixes the waist, shoulder and elbow (elbow up, facing the wrist), the
remaining rotation is an x-y-x Euler triple.

At all joints zero the upper arm points up (+z), the forearm along +x, and
the flange axis along the forearm (a wrist singularity the rig never uses:
the camera looking down puts the wrist pitch near 90 deg).  The hand at the
flange is the SCARA's (``rig.robot``): the wrist frame has z up when the flange
points down, the gripper tip ``TOOL_DROP`` below it, the camera at
``CAMERA_OFFSET`` and the light at ``LIGHT_OFFSET`` in that frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .frames import angle_difference_rad
from .robot import CAMERA_OFFSET, LIGHT_OFFSET, TOOL_DROP, Unreachable
from .urdf import DARK, GREY, WHITE, Box, Cylinder, UrdfWriter, hand_visuals, write_urdf

__all__ = [
    "JOINT_NAMES",
    "LOWER",
    "MAX_ACC",
    "MAX_VEL",
    "UPPER",
    "URDF_ASSET",
    "fk",
    "ik",
    "urdf_text",
]

URDF_ASSET = "robot/arm6.urdf"  # under rig/data/, see rig.data.asset_path

JOINT_NAMES = ("waist", "shoulder", "elbow", "wrist_roll", "wrist_pitch", "flange_roll")

# Puma-560-like proportions [m], mounted low so that the forearm slopes down at
# 30-50 deg over the table and the wrist pitch stays 40-60 deg from its singularity.
SHOULDER_Z = 0.20  # shoulder axis height above the table (a low pedestal)
L_UPPER = 0.35  # shoulder -> elbow
L_FORE = 0.35  # elbow -> wrist centre (along the forearm)
WRIST_ROLL_AT = 0.17  # elbow -> wrist-roll joint (its axis is the forearm's)
D_FLANGE = 0.10  # wrist centre -> flange face (along the flange axis)

LOWER = np.radians([-170.0, -110.0, -150.0, -170.0, -135.0, -360.0])
UPPER = np.radians([170.0, 110.0, 150.0, 170.0, 135.0, 360.0])
MAX_VEL = np.array([2.5, 2.5, 3.0, 5.0, 5.0, 6.0])  # rad/s
MAX_ACC = np.array([15.0, 15.0, 20.0, 40.0, 40.0, 50.0])  # rad/s^2

# Flange (wrist) frame in the last link's frame: rotation Ry(-pi/2) maps the
# wrist frame's z (up at the desired pose) to the link's -x (the flange axis, down).
_R_LINK6_WRIST = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
_TOOL_IN_WRIST = np.array([0.0, 0.0, -TOOL_DROP])


def _rx(a: float) -> NDArray[np.float64]:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> NDArray[np.float64]:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> NDArray[np.float64]:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fk(joints: ArrayLike) -> NDArray[np.float64]:
    """Forward kinematics: joints (6,) [rad] -> T_world_tool (4, 4).

    The tool frame is the gripper tip with the wrist frame's axes (z up when
    the flange points down).
    """
    j = np.asarray(joints, dtype=np.float64).reshape(6)
    R03 = _rz(j[0]) @ _ry(j[1] + j[2])
    elbow = np.array([0.0, 0.0, SHOULDER_Z]) + _rz(j[0]) @ _ry(j[1]) @ [0.0, 0.0, L_UPPER]
    wrist_c = elbow + R03 @ [L_FORE, 0.0, 0.0]
    R06 = R03 @ _rx(j[3]) @ _ry(j[4]) @ _rx(j[5])
    R_wrist = R06 @ _R_LINK6_WRIST
    flange = wrist_c + R06 @ [D_FLANGE, 0.0, 0.0]
    T = np.eye(4)
    T[:3, :3] = R_wrist
    T[:3, 3] = flange + R_wrist @ _TOOL_IN_WRIST
    return T


def _limit_message(joints: NDArray[np.float64], what: str) -> str | None:
    bad = (joints < LOWER - 1e-12) | (joints > UPPER + 1e-12)
    if not bad.any():
        return None
    names = ", ".join(
        f"{JOINT_NAMES[i]}={np.degrees(joints[i]):.3f} deg not in "
        f"[{np.degrees(LOWER[i]):.0f}, {np.degrees(UPPER[i]):.0f}]"
        for i in np.flatnonzero(bad)
    )
    return f"{what} violates joint limits: {names}"


def _wrist_candidates(a: float, b: float, c: float) -> NDArray[np.float64]:
    """(k, 3) wrist triples equal to Rx(a) Ry(b) Rx(c) within the limits: both pitch signs,
    2 pi shifts of the rolls."""
    ks = 2 * np.pi * np.arange(-2, 3)
    rows = []
    for a0, b0, c0 in ((a, b, c), (a + np.pi, -b, c + np.pi)):
        aa, cc = np.meshgrid(a0 + ks, c0 + ks, indexing="ij")
        rows.append(np.stack([aa.ravel(), np.full(aa.size, b0), cc.ravel()], axis=1))
    w = np.concatenate(rows)
    ok = np.all((w >= LOWER[3:] - 1e-12) & (w <= UPPER[3:] + 1e-12), axis=1)
    return w[ok]


def ik(T_world_tool: ArrayLike, *, near: ArrayLike | None = None) -> NDArray[np.float64]:
    """Analytic inverse kinematics (elbow up, facing the wrist centre).

    Parameters
    ----------
    T_world_tool : (4, 4) array
        The tool frame (see :func:`fk`) in the world.
    near : (6,) array, optional
        Of the wrist's equivalent solutions (pitch sign, 2 pi shifts of the
        rolls) pick the one nearest these joints (a driven move does not flip
        the wrist); default: positive wrist pitch, rolls nearest zero.

    Returns
    -------
    (6,) array of joint angles [rad].

    Raises
    ------
    Unreachable
        When the pose is out of reach or no solution is within the joint limits.
    """
    T = np.asarray(T_world_tool, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_world_tool must be a finite (4, 4) matrix, got shape {T.shape}")
    R_wrist = T[:3, :3]
    flange = T[:3, 3] - R_wrist @ _TOOL_IN_WRIST
    axis = R_wrist @ _R_LINK6_WRIST.T[:, 0]  # flange axis (link 6's x) in the world
    wc = flange - D_FLANGE * axis
    r = float(np.hypot(wc[0], wc[1]))
    s = float(wc[2] - SHOULDER_Z)
    dist = float(np.hypot(r, s))
    reach = L_UPPER + L_FORE
    if r < 1e-6 or not abs(L_UPPER - L_FORE) <= dist <= reach:
        raise Unreachable(
            f"wrist centre ({wc[0]:.4f}, {wc[1]:.4f}, {wc[2]:.4f}) m is {dist:.4f} m from the "
            f"shoulder; the arm reaches {abs(L_UPPER - L_FORE):.3f}..{reach:.3f} m "
            "(and not straight above its base)"
        )
    waist = float(np.arctan2(wc[1], wc[0]))
    # |W - shoulder|^2 = Lu^2 + Lf^2 - 2 Lu Lf sin(elbow)
    sin_e = (L_UPPER**2 + L_FORE**2 - dist**2) / (2 * L_UPPER * L_FORE)
    elbow = float(np.arcsin(np.clip(sin_e, -1.0, 1.0)))
    a, b = L_UPPER - L_FORE * np.sin(elbow), L_FORE * np.cos(elbow)
    # (s + i r) = (a + i b) exp(i shoulder)
    shoulder = float(angle_difference_rad(np.arctan2(r, s), np.arctan2(b, a)))
    arm = np.array([waist, shoulder, elbow])
    msg = _limit_message(np.concatenate([arm, np.zeros(3)]), "the pose's arm solution")
    if msg is not None:
        raise Unreachable(msg)
    R03 = _rz(waist) @ _ry(shoulder + elbow)
    # Rx(a) Ry(b) Rx(c) = R03^T R_wrist R_link6_wrist^T
    M = R03.T @ R_wrist @ _R_LINK6_WRIST.T
    b5 = float(np.arctan2(np.hypot(M[1, 0], M[2, 0]), M[0, 0]))
    if b5 < 1e-9:
        raise Unreachable("the pose puts the wrist in its singularity (flange along the forearm)")
    a4 = float(np.arctan2(M[1, 0], -M[2, 0]))
    c6 = float(np.arctan2(M[0, 1], M[0, 2]))
    cands = _wrist_candidates(a4, b5, c6)
    if near is None:
        # history-free: positive pitch, then the rolls nearest zero
        positive = cands[cands[:, 1] > 0]
        cands = positive if len(positive) else cands
    if not len(cands):
        joints = np.array([*arm, a4, b5, c6])
        raise Unreachable(
            _limit_message(joints, "the pose's wrist solution")
            or "no wrist solution within the joint limits"
        )
    ref = np.zeros(3) if near is None else np.asarray(near, float).reshape(6)[3:]
    best = cands[int(np.argmin(np.sum((cands - ref) ** 2, axis=1)))]
    return np.array([*arm, *best])


def urdf_text() -> str:
    """The arm's URDF (primitives only), generated from the constants of this module."""
    u = UrdfWriter("arm6")
    u.link(
        "base_link",
        30.0,
        [
            Box((0.30, 0.30, 0.02), (0.0, 0.0, 0.01), DARK),
            Cylinder(0.09, SHOULDER_Z - 0.10, (0.0, 0.0, (SHOULDER_Z - 0.10) / 2 + 0.02), WHITE),
        ],
    )
    u.link("column", 12.0, [Cylinder(0.10, 0.10, (0.0, 0.0, SHOULDER_Z - 0.05), WHITE)])
    hx = (np.pi / 2, 0.0, 0.0)  # a cylinder along y
    u.link(
        "upper_arm",
        8.0,
        [
            Cylinder(0.08, 0.16, (0.0, 0.0, 0.0), WHITE, hx),
            Box((0.09, 0.12, L_UPPER), (0.0, 0.0, L_UPPER / 2), WHITE),
            Cylinder(0.065, 0.14, (0.0, 0.0, L_UPPER), WHITE, hx),
        ],
    )
    along_x = (0.0, np.pi / 2, 0.0)  # a cylinder along x
    u.link(
        "forearm",
        5.0,
        [Cylinder(0.045, WRIST_ROLL_AT, (WRIST_ROLL_AT / 2, 0.0, 0.0), GREY, along_x)],
    )
    u.link(
        "wrist_1",
        1.5,
        [
            Cylinder(
                0.035, L_FORE - WRIST_ROLL_AT, ((L_FORE - WRIST_ROLL_AT) / 2, 0, 0), GREY, along_x
            )
        ],
    )
    u.link("wrist_2", 0.8, [Cylinder(0.04, 0.07, (0.0, 0.0, 0.0), DARK, hx)])
    u.link(
        "wrist_3",
        0.3,
        [Cylinder(0.032, D_FLANGE - 0.02, ((D_FLANGE + 0.02) / 2, 0.0, 0.0), DARK, along_x)],
    )
    u.link("wrist_link", 0.5, hand_visuals(TOOL_DROP, CAMERA_OFFSET, LIGHT_OFFSET))
    u.link("tool", 0.01)
    u.link("camera", 0.01)

    def lim(i: int) -> tuple[float, float, float]:
        return float(LOWER[i]), float(UPPER[i]), float(MAX_VEL[i])

    x, y, z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    n = JOINT_NAMES
    u.joint(n[0], "revolute", "base_link", "column", (0, 0, 0), axis=z, limit=lim(0))
    u.joint(n[1], "revolute", "column", "upper_arm", (0, 0, SHOULDER_Z), axis=y, limit=lim(1))
    u.joint(n[2], "revolute", "upper_arm", "forearm", (0, 0, L_UPPER), axis=y, limit=lim(2))
    u.joint(n[3], "revolute", "forearm", "wrist_1", (WRIST_ROLL_AT, 0, 0), axis=x, limit=lim(3))
    u.joint(
        n[4], "revolute", "wrist_1", "wrist_2", (L_FORE - WRIST_ROLL_AT, 0, 0), axis=y, limit=lim(4)
    )
    u.joint(n[5], "revolute", "wrist_2", "wrist_3", (0, 0, 0), axis=x, limit=lim(5))
    u.joint(
        "flange_joint", "fixed", "wrist_3", "wrist_link", (D_FLANGE, 0, 0), rpy=(0, -np.pi / 2, 0)
    )
    u.joint("tool_joint", "fixed", "wrist_link", "tool", (0, 0, -TOOL_DROP))
    # camera optical frame (x right, y down, z forward = world -z at the desired pose)
    u.joint(
        "camera_joint", "fixed", "wrist_link", "camera", tuple(CAMERA_OFFSET), rpy=(np.pi, 0, 0)
    )
    return u.text()


if __name__ == "__main__":
    print(write_urdf(urdf_text(), URDF_ASSET))
