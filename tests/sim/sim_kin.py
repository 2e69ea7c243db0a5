"""Test helper: damped-least-squares IK for one arm on the world's own pybullet client.

Only for tests (to move a gripper over a tube); the planners have their own kinematics.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tube_common.plan import Arm


def solve_tcp_down(world, arm: Arm, xyz_world_m, yaw_rad: float = 0.0, seed_rad=None, iters: int = 300):
    """Joint positions (7,) [rad] that put ``arm``'s TCP at ``xyz_world_m`` pointing straight down.

    Works on the world's client with ``resetJointState`` and restores the arm afterwards.
    Returns None when it does not converge to 0.1 mm / 1 mrad.
    """
    cid, rid = world.client, world.robot_id
    idx = world._arm_idx[arm]
    tcp = world._tcp_link[arm]
    movable = [j for j in range(pb.getNumJoints(rid, physicsClientId=cid))
               if pb.getJointInfo(rid, j, physicsClientId=cid)[2] != pb.JOINT_FIXED]
    cols = [movable.index(j) for j in idx]
    saved = [pb.getJointState(rid, j, physicsClientId=cid)[:2] for j in movable]
    R_des = np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler([np.pi, 0.0, yaw_rad]))).reshape(3, 3)
    lo, hi = world._lower[arm], world._upper[arm]
    q = np.array(seed_rad if seed_rad is not None else world.arm_q_rad(arm), dtype=float)
    result = None
    try:
        for _ in range(iters):
            for j, v in zip(idx, q):
                pb.resetJointState(rid, j, float(v), physicsClientId=cid)
            ls = pb.getLinkState(rid, tcp, computeForwardKinematics=True, physicsClientId=cid)
            R = np.array(pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            ep = np.asarray(xyz_world_m) - np.asarray(ls[4])
            er = 0.5 * sum(np.cross(R[:, k], R_des[:, k]) for k in range(3))
            if np.linalg.norm(ep) < 1e-4 and np.linalg.norm(er) < 1e-3:
                result = q.copy()
                break
            allq = [pb.getJointState(rid, j, physicsClientId=cid)[0] for j in movable]
            zeros = [0.0] * len(allq)
            jl, ja = pb.calculateJacobian(rid, tcp, [0, 0, 0], allq, zeros, zeros, physicsClientId=cid)
            J = np.vstack([np.asarray(jl)[:, cols], np.asarray(ja)[:, cols]])
            e = np.concatenate([ep, er])
            q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e), lo, hi)
    finally:
        for j, (pos, vel) in zip(movable, saved):
            pb.resetJointState(rid, j, pos, vel, physicsClientId=cid)
    return result
