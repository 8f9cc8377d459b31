"""Frame and quaternion helpers (over ``scipy.spatial.transform.Rotation``).

pybullet quaternions are ``xyzw`` (scipy's order too); viser's are ``wxyz``.
Convert only here. Poses are named ``T_a_b``: the pose of frame ``b``
expressed in frame ``a``, as a (4, 4) homogeneous matrix mapping points in
``b`` to points in ``a``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = [
    "angle_difference_rad",
    "matrix_from_pose",
    "matrix_from_rotvec",
    "pose_from_matrix",
    "quat_from_matrix",
    "rot_z",
    "rotvec_from_matrix",
    "wrap_angle_rad",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
    "yaw_quat_xyzw",
]


def xyzw_to_wxyz(q: ArrayLike) -> NDArray[np.float64]:
    """Reorder a quaternion (or (N, 4) array of them) from pybullet ``xyzw`` to viser ``wxyz``."""
    a = np.asarray(q, dtype=np.float64)
    return np.concatenate([a[..., 3:4], a[..., 0:3]], axis=-1)


def wxyz_to_xyzw(q: ArrayLike) -> NDArray[np.float64]:
    """Reorder a quaternion (or (N, 4) array of them) from viser ``wxyz`` to pybullet ``xyzw``."""
    a = np.asarray(q, dtype=np.float64)
    return np.concatenate([a[..., 1:4], a[..., 0:1]], axis=-1)


def wrap_angle_rad(angle: ArrayLike) -> NDArray[np.float64]:
    """An angle (or array of them) [rad] wrapped into [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def angle_difference_rad(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a - b`` [rad] wrapped into [-pi, pi): the shortest turn from ``b`` to ``a``.

    The one place an angle difference is taken: yaws read from the joints wrap
    at +-180 deg while a turntable angle keeps counting, so a plain difference
    can be off by a multiple of 360 deg.
    """
    return wrap_angle_rad(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))


def rot_z(theta: float) -> NDArray[np.float64]:
    """(3, 3) rotation by ``theta`` [rad] about +z (right-handed)."""
    return np.asarray(Rotation.from_rotvec([0.0, 0.0, float(theta)]).as_matrix())


def matrix_from_rotvec(rotvec: ArrayLike) -> NDArray[np.float64]:
    """(3, 3) rotation of a rotation vector (3,) (axis times angle [rad])."""
    return np.asarray(Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix())


def rotvec_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector (3,) (axis times angle [rad], angle in [0, pi]) of a (3, 3) rotation."""
    return np.asarray(Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec())


def yaw_quat_xyzw(theta: float) -> tuple[float, float, float, float]:
    """pybullet ``xyzw`` quaternion of a rotation by ``theta`` [rad] about +z."""
    x, y, z, w = Rotation.from_rotvec([0.0, 0.0, float(theta)]).as_quat()
    return (float(x), float(y), float(z), float(w))


def matrix_from_pose(position: ArrayLike, xyzw: ArrayLike) -> NDArray[np.float64]:
    """(4, 4) homogeneous matrix from a position (3,) [m] and an ``xyzw`` quaternion."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(xyzw, dtype=np.float64)).as_matrix()
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def quat_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """``xyzw`` quaternion (w >= 0) of a (3, 3) rotation matrix."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat(canonical=True)
    return np.asarray(q, dtype=np.float64)


def pose_from_matrix(T: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(position (3,) [m], ``xyzw`` quaternion (4,)) of a (4, 4) homogeneous matrix."""
    m = np.asarray(T, dtype=np.float64)
    return m[:3, 3].copy(), quat_from_matrix(m[:3, :3])
