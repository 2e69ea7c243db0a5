"""Rigid-transform helpers: round trips and group properties (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_vision.geometry import (
    invert_transform,
    make_transform,
    matrix_to_rpy,
    pose_error,
    quaternion_from_matrix,
    rpy_to_matrix,
    transform_points,
    wrap_angle,
)

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch = st.floats(-1.5, 1.5, allow_nan=False)
coord = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_rpy_round_trip(r, p, y):
    R = rpy_to_matrix((r, p, y))
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(rpy_to_matrix(matrix_to_rpy(R)), R, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(coord, coord, coord, angle, pitch, angle)
def test_inverse_and_points(x, y, z, r, p, yaw):
    T = make_transform((x, y, z), (r, p, yaw))
    assert np.allclose(T @ invert_transform(T), np.eye(4), atol=1e-12)
    pts = np.array([[0.1, -0.2, 0.3], [1.0, 0.0, 0.0]])
    back = transform_points(invert_transform(T), transform_points(T, pts))
    assert np.allclose(back, pts, atol=1e-12)
    dt, dr = pose_error(T, T)
    assert dt < 1e-12 and dr < 1e-6


@settings(max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_quaternion_matches_rotation(r, p, y):
    R = rpy_to_matrix((r, p, y))
    qx, qy, qz, qw = quaternion_from_matrix(R)
    assert math.isclose(qx * qx + qy * qy + qz * qz + qw * qw, 1.0, rel_tol=1e-9)
    # rotation matrix from the quaternion
    Rq = np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ])
    assert np.allclose(Rq, R, atol=1e-9)


@given(st.floats(-50.0, 50.0, allow_nan=False))
def test_wrap_angle_range(a):
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_pose_error_of_known_offset():
    A = make_transform((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    B = make_transform((0.003, 0.004, 0.0), (0.0, 0.0, math.radians(2.0)))
    dt, dr = pose_error(A, B)
    assert math.isclose(dt, 0.005, rel_tol=1e-9)
    assert math.isclose(dr, math.radians(2.0), rel_tol=1e-6)
