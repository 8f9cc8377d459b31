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

from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .frames import angle_difference_rad, matrix_from_rotvec, rot_z, rotvec_from_matrix

__all__ = ["ALL_DOF_NAMES", "Twist", "compose", "decompose", "named_q", "twist_for"]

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
        theta = float(
            angle_difference_rad(np.arctan2(R[1, 0], R[0, 0]), np.arctan2(R0[1, 0], R0[0, 0]))
        )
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


def named_q(
    q: ArrayLike | Mapping[str, float],
    names: tuple[str, ...],
    *,
    robot: str,
    dofs: Sequence[str] | None = None,
    scene_dofs: tuple[str, ...] = (),
) -> NDArray[np.float64]:
    """A displacement given by name as a vector over a robot's DOF ``names``.

    ``q`` is a mapping DOF name -> value [m or rad], or an array over
    ``dofs``; without ``dofs`` an array may be over ``names``, over all of
    :data:`ALL_DOF_NAMES`, over (x, y, z, theta) or over ``scene_dofs``.
    Names not given are zero.

    Raises
    ------
    ValueError
        For a name the robot does not have (a nonzero rx on the SCARA), an
        unknown name, a wrong length or a value that is not finite.
    """
    if isinstance(q, Mapping):
        pairs = [(str(k), float(v)) for k, v in q.items()]
    else:
        a = np.asarray(q, dtype=np.float64).reshape(-1)
        if dofs is not None:
            given = tuple(dofs)
        elif a.shape == (len(names),):
            given = names
        elif a.shape == (len(ALL_DOF_NAMES),):
            given = ALL_DOF_NAMES
        elif a.shape == (4,):  # the SCARA's full q, on the arm too
            given = ALL_DOF_NAMES[:4]
        elif a.shape == (len(scene_dofs),):
            given = scene_dofs
        else:
            raise ValueError(
                f"q must have {len(names)} entries {names}, {len(ALL_DOF_NAMES)} "
                f"{ALL_DOF_NAMES} or {len(scene_dofs)} {scene_dofs}, got shape {a.shape}"
            )
        if a.shape != (len(given),):
            raise ValueError(f"q has shape {a.shape} but dofs {given} name {len(given)}")
        pairs = list(zip(given, a.tolist(), strict=True))
    out = np.zeros(len(names))
    for name, val in pairs:
        if name in names:
            out[names.index(name)] = val
        elif name in ALL_DOF_NAMES:
            if val != 0.0:
                raise ValueError(f"the {robot} has no DOF {name!r} (its DOFs: {', '.join(names)})")
        else:
            raise ValueError(f"unknown DOF {name!r}; the {robot} has {', '.join(names)}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"q must be finite, got {out}")
    return out
