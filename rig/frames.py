"""Frame and quaternion helpers.

pybullet quaternions are ``xyzw``; viser's are ``wxyz``. Convert only here.
Poses are named ``T_a_b``: the pose of frame ``b`` expressed in frame ``a``,
as a (4, 4) homogeneous matrix mapping points in ``b`` to points in ``a``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "matrix_from_pose",
    "pose_from_matrix",
    "quat_from_matrix",
    "rot_z",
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


def rot_z(theta: float) -> NDArray[np.float64]:
    """(3, 3) rotation by ``theta`` [rad] about +z (right-handed)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_quat_xyzw(theta: float) -> tuple[float, float, float, float]:
    """pybullet ``xyzw`` quaternion of a rotation by ``theta`` [rad] about +z."""
    return (0.0, 0.0, float(np.sin(theta / 2)), float(np.cos(theta / 2)))


def matrix_from_pose(position: ArrayLike, xyzw: ArrayLike) -> NDArray[np.float64]:
    """(4, 4) homogeneous matrix from a position (3,) [m] and an ``xyzw`` quaternion."""
    x, y, z, w = np.asarray(xyzw, dtype=np.float64) / np.linalg.norm(xyzw)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def quat_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """``xyzw`` quaternion (w >= 0) of a (3, 3) rotation matrix."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def pose_from_matrix(T: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(position (3,) [m], ``xyzw`` quaternion (4,)) of a (4, 4) homogeneous matrix."""
    m = np.asarray(T, dtype=np.float64)
    return m[:3, 3].copy(), quat_from_matrix(m[:3, :3])
