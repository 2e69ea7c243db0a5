"""FK against pybullet, IK round trips (hypothesis), limits and seed preference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tube_common.errors import ConfigError
from tube_common.plan import Arm
from tube_planner_daemon.kinematics import batch_rotation_log, load_arm_kinematics
from tube_planner_daemon.transforms import rotation_log

POS_TOL_M = 1e-4  # the requirement: 0.1 mm
ROT_TOL_RAD = math.radians(0.1)  # and 0.1 degree


def _errors(T_a, T_b):
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    dr = float(np.linalg.norm(rotation_log(T_a[:3, :3] @ T_b[:3, :3].T)))
    return dp, dr


def test_fk_matches_pybullet(cell, kin):
    import pybullet as pb

    from tube_common.robot import ARM_JOINT_NAMES

    c = pb.connect(pb.DIRECT)
    try:
        rid = pb.loadURDF(str(cell.urdf_path), useFixedBase=True, physicsClientId=c)
        joints = {pb.getJointInfo(rid, i, physicsClientId=c)[1].decode(): i for i in range(pb.getNumJoints(rid, physicsClientId=c))}
        links = {pb.getJointInfo(rid, i, physicsClientId=c)[12].decode(): i for i in range(pb.getNumJoints(rid, physicsClientId=c))}
        rng = np.random.default_rng(3)
        for arm in Arm:
            for _ in range(5):
                q = rng.uniform(kin[arm].lower_rad, kin[arm].upper_rad)
                for name, v in zip(ARM_JOINT_NAMES[arm], q):
                    pb.resetJointState(rid, joints[name], float(v), physicsClientId=c)
                ls = pb.getLinkState(rid, links[f"yumi_tcp_{arm.suffix}"], computeForwardKinematics=True, physicsClientId=c)
                T = kin[arm].fk(q)
                R = np.array(pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
                assert np.allclose(T[:3, 3], ls[4], atol=1e-6)
                assert np.allclose(T[:3, :3], R, atol=1e-5)
    finally:
        pb.disconnect(physicsClientId=c)


def test_jacobian_matches_finite_differences(kin):
    rng = np.random.default_rng(4)
    k = kin[Arm.LEFT]
    q = rng.uniform(k.lower_rad, k.upper_rad)
    T, J = k.jacobian_batch(q[None])
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        T2 = k.fk(q + dq)
        dp = (T2[:3, 3] - T[0, :3, 3]) / eps
        dw = rotation_log(T2[:3, :3] @ T[0, :3, :3].T) / eps
        assert np.allclose(J[0, :3, i], dp, atol=1e-4)
        assert np.allclose(J[0, 3:, i], dw, atol=1e-4)


@settings(max_examples=40, deadline=None)
@given(arm=st.sampled_from(list(Arm)), u=st.lists(st.floats(0.02, 0.98), min_size=7, max_size=7),
       noise=st.lists(st.floats(-0.3, 0.3), min_size=7, max_size=7), seed=st.integers(0, 2**16))
def test_ik_round_trip_from_a_nearby_seed(kin, cfg, arm, u, noise, seed):
    k = kin[arm]
    q = k.lower_rad + np.asarray(u) * (k.upper_rad - k.lower_rad)
    # Near a singularity (a 6x7 Jacobian losing rank) no IK converges to 0.02 mm in bounded
    # iterations; the claim is for well-conditioned poses, which grasps are checked to be.
    _, J = k.jacobian_batch(q[None, :])
    # Scale the angular rows by a typical lever arm (0.3 m) so both kinds of rows compare.
    Js = J[0] * np.array([1.0, 1.0, 1.0, 0.3, 0.3, 0.3])[:, None]
    assume(np.linalg.svd(Js, compute_uv=False)[-1] > 0.02)
    T = k.fk(q)
    res = k.ik(T, np.clip(q + np.asarray(noise), k.lower_rad, k.upper_rad), cfg.ik, np.random.default_rng(seed))
    assert res.success
    assert k.within_limits(res.q_rad)
    dp, dr = _errors(k.fk(res.q_rad), T)
    assert dp <= POS_TOL_M and dr <= ROT_TOL_RAD


@settings(max_examples=25, deadline=None)
@given(arm=st.sampled_from(list(Arm)), u=st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7), seed=st.integers(0, 2**16))
def test_ik_success_is_always_accurate_and_within_limits(kin, cfg, arm, u, seed):
    """From a far seed IK may fail; when it says success, it is accurate and within the limits."""
    k = kin[arm]
    q = k.lower_rad + np.asarray(u) * (k.upper_rad - k.lower_rad)
    T = k.fk(q)
    res = k.ik(T, np.zeros(7), cfg.ik, np.random.default_rng(seed))
    if res.success:
        dp, dr = _errors(k.fk(res.q_rad), T)
        assert dp <= POS_TOL_M and dr <= ROT_TOL_RAD
        assert k.within_limits(res.q_rad)
    else:
        assert res.position_error_m > cfg.ik.tolerance_m or res.rotation_error_rad > cfg.ik.tolerance_rad


def test_ik_prefers_the_seed_and_reports_unreachable(kin, cfg):
    k = kin[Arm.RIGHT]
    rng = np.random.default_rng(5)
    q = k.lower_rad + 0.4 * (k.upper_rad - k.lower_rad)
    res = k.ik(k.fk(q), q, cfg.ik, rng)
    assert res.success and np.max(np.abs(res.q_rad - q)) < 1e-3  # the seed itself solves it
    far = np.eye(4)
    far[:3, 3] = (2.0, 0.0, 0.5)  # two metres away: out of reach
    res = k.ik(far, q, cfg.ik, rng)
    assert not res.success and res.position_error_m > 1.0


def test_batch_rotation_log_matches_scalar_near_zero_and_pi():
    from tube_planner_daemon.transforms import rot_x, rot_z

    Rs = np.stack([np.eye(3), rot_x(1e-9), rot_z(1.0), rot_x(math.pi - 1e-6), rot_z(math.pi)])
    got = batch_rotation_log(Rs)
    for R, w in zip(Rs, got):
        assert np.allclose(np.linalg.norm(w), np.linalg.norm(rotation_log(R)), atol=1e-6)


def test_wrong_urdf_names_the_problem(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='world'/></robot>")
    with pytest.raises(ConfigError, match="no chain to yumi_tcp_l"):
        load_arm_kinematics(bad, Arm.LEFT)
