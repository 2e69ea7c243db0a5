"""Small rigid-transform helpers on 4x4 homogeneous numpy matrices (metres, radians).

Naming: ``T_a_b`` maps coordinates in frame ``b`` to frame ``a`` (``p_a = T_a_b @ p_b``).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from tube_common.transforms import matrix_to_quaternion_xyzw  # noqa: F401  (re-exported)

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "rpy_to_matrix",
    "matrix_to_rpy",
    "make_transform",
    "translation",
    "rotation_log",
    "pose_error",
    "axis_tilt_rad",
    "matrix_to_quaternion_xyzw",
    "quaternion_xyzw_to_matrix",
]


def rot_x(a: float) -> np.ndarray:
    """Rotation about x by ``a`` [rad] (3x3)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by ``a`` [rad] (3x3)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation about z by ``a`` [rad] (3x3)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) to a 3x3 rotation: Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_to_matrix` (pitch in [-pi/2, pi/2]) [rad]."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    else:
        roll = math.atan2(-float(R[1, 2]), float(R[1, 1]))
        yaw = 0.0
    return (roll, pitch, yaw)


def make_transform(R: np.ndarray | None = None, p: Sequence[float] | None = None) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a translation [m]."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def translation(p: Sequence[float]) -> np.ndarray:
    """Pure translation [m]."""
    return make_transform(None, p)


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, [rad]) of a 3x3 rotation matrix, robust near 0 and pi."""
    cos_a = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    angle = math.acos(cos_a)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-7:
        return 0.5 * w
    if math.pi - angle < 1e-4:
        # Near pi: axis from the diagonal of (R + I) / 2 = a a^T.
        M = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(M)))
        axis = M[:, i] / math.sqrt(max(M[i, i], 1e-12))
        if np.dot(axis, w) < 0.0:
            axis = -axis
        return axis * angle
    return w * (angle / (2.0 * math.sin(angle)))


def pose_error(T_current: np.ndarray, T_target: np.ndarray) -> np.ndarray:
    """6-vector error (position [m], rotation vector [rad]) in the world frame, target minus current."""
    dp = T_target[:3, 3] - T_current[:3, 3]
    dR = T_target[:3, :3] @ T_current[:3, :3].T
    return np.concatenate([dp, rotation_log(dR)])


def axis_tilt_rad(axis_world: np.ndarray) -> float:
    """Angle between a direction and world +z [rad]."""
    n = float(np.linalg.norm(axis_world))
    return math.acos(max(-1.0, min(1.0, float(axis_world[2]) / n)))


def quaternion_xyzw_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Unit quaternion (x, y, z, w) to a 3x3 rotation."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
