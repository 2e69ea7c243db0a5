"""Rigid transforms as 4x4 homogeneous matrices (ROS-free, numpy only).

Names carry frames: ``T_world_rack`` maps rack-frame coordinates to world coordinates,
``p_world = T_world_rack @ p_rack``. Lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from tube_common.transforms import matrix_to_quaternion_xyzw

__all__ = [
    "rpy_to_matrix",
    "matrix_to_rpy",
    "make_transform",
    "invert_transform",
    "transform_points",
    "yaw_of",
    "quaternion_from_matrix",
    "pose_error",
    "wrap_angle",
]


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi) [rad]."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def rpy_to_matrix(rpy_rad: Sequence[float]) -> np.ndarray:
    """Rotation matrix (3, 3) from roll, pitch, yaw [rad] (fixed axes x, y, z: R = Rz Ry Rx)."""
    r, p, y = (float(v) for v in rpy_rad)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] of a rotation matrix (inverse of :func:`rpy_to_matrix`)."""
    R = np.asarray(R, dtype=float)[:3, :3]
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if abs(math.cos(pitch)) < 1e-9:  # gimbal lock: put everything into yaw
        return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def make_transform(xyz_m: Sequence[float], rpy_rad: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation [m] and roll-pitch-yaw [rad]."""
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(rpy_rad)
    T[:3, 3] = np.asarray(xyz_m, dtype=float)
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (4, 4)."""
    T = np.asarray(T, dtype=float)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map points (N, 3) given in frame b into frame a; returns float64 (N, 3)."""
    pts = np.asarray(points_b, dtype=float).reshape(-1, 3)
    R = np.asarray(T_a_b, dtype=float)
    # column-wise (no BLAS call): predictable on a loaded machine, exact in float64
    out = np.empty_like(pts)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    for i in range(3):
        out[:, i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + R[i, 3]
    return out


def yaw_of(T: np.ndarray) -> float:
    """Heading of the transform's x axis projected on the world xy plane [rad]."""
    return math.atan2(float(T[1, 0]), float(T[0, 0]))


def quaternion_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (3, 3) or transform (4, 4)."""
    return matrix_to_quaternion_xyzw(R)


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation error [m] and rotation angle error [rad] between two transforms."""
    dt = float(np.linalg.norm(np.asarray(T_est)[:3, 3] - np.asarray(T_true)[:3, 3]))
    R = np.asarray(T_est)[:3, :3].T @ np.asarray(T_true)[:3, :3]
    c = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    return dt, math.acos(c)
