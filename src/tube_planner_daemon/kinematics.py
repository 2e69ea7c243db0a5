"""Forward and inverse kinematics of one YuMi arm, pure numpy, from the URDF's chain.

The chain runs from the URDF root (``world``) to ``yumi_tcp_{l,r}`` through the arm's seven
revolute joints (kinematic-chain order, see ``tube_common.robot.ARM_JOINT_NAMES``). FK, the
geometric Jacobian and the IK are vectorised over a batch of configurations, so that the grasp
reasoning solves every candidate of a bouquet in one call.

IK is a damped least-squares / Levenberg-Marquardt iteration on the 6-D pose error (position and
rotation vector, world frame) with joint-limit clamping, started from the seed and then from
seeded random restarts; among converged solutions the one nearest the seed wins, after the
multi-turn joints (axes 4 and 6) are shifted by 2 pi towards the seed where the limits allow.
Expected failure is a value (:class:`IKResult` with ``success=False``), never an exception.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from tube_common.errors import ConfigError
from tube_common.plan import Arm
from tube_common.robot import ARM_JOINT_NAMES
from tube_planner_daemon.planner_config import IKConfig
from tube_planner_daemon.transforms import make_transform, rpy_to_matrix

__all__ = ["ArmKinematics", "IKResult", "load_arm_kinematics", "batch_rotation_log"]


@dataclass(frozen=True)
class IKResult:
    """Outcome of one IK solve.

    Attributes:
        success: the pose is reached within tolerance and the limits hold.
        q_rad: the solution (7,) [rad] (the best attempt when ``success`` is False).
        position_error_m: remaining position error [m].
        rotation_error_rad: remaining rotation error [rad].
        iterations: LM iterations spent over all starts.
    """

    success: bool
    q_rad: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    iterations: int


def _axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Batch of 3x3 rotations about a fixed unit axis by ``angles`` (N,) -> (N, 3, 3)."""
    x, y, z = axis
    c = np.cos(angles)
    s = np.sin(angles)
    C = 1.0 - c
    R = np.empty((angles.shape[0], 3, 3))
    R[:, 0, 0] = c + x * x * C
    R[:, 0, 1] = x * y * C - z * s
    R[:, 0, 2] = x * z * C + y * s
    R[:, 1, 0] = y * x * C + z * s
    R[:, 1, 1] = c + y * y * C
    R[:, 1, 2] = y * z * C - x * s
    R[:, 2, 0] = z * x * C - y * s
    R[:, 2, 1] = z * y * C + x * s
    R[:, 2, 2] = c + z * z * C
    return R


def batch_rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of a batch of rotations (N, 3, 3) -> (N, 3) [rad], robust near 0 and pi."""
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    cos_a = np.clip((tr - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos_a)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    out = np.empty_like(w)
    small = angle < 1e-7
    near_pi = (math.pi - angle) < 1e-4
    mid = ~(small | near_pi)
    out[small] = 0.5 * w[small]
    if np.any(mid):
        out[mid] = w[mid] * (angle[mid] / (2.0 * np.sin(angle[mid])))[:, None]
    for i in np.nonzero(near_pi)[0]:
        M = (R[i] + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(M)))
        axis = M[:, k] / math.sqrt(max(M[k, k], 1e-12))
        if np.dot(axis, w[i]) < 0.0:
            axis = -axis
        out[i] = axis * angle[i]
    return out


class ArmKinematics:
    """Kinematic chain of one arm: FK, Jacobian and IK, batched over configurations.

    Build with :func:`load_arm_kinematics`. Joint values are in chain order [rad].

    Attributes:
        arm: which arm.
        joint_names: the 7 revolute joints in chain order.
        lower_rad, upper_rad: joint limits used by the IK (7,) [rad].
        tip_link: the TCP link name.
    """

    def __init__(
        self,
        arm: Arm,
        joint_names: Sequence[str],
        fixed_before: Sequence[np.ndarray],
        axes: Sequence[np.ndarray],
        T_last_tip: np.ndarray,
        lower_rad: Sequence[float],
        upper_rad: Sequence[float],
        tip_link: str,
    ) -> None:
        self.arm = arm
        self.joint_names = tuple(joint_names)
        self._fixed = np.stack([np.asarray(T, dtype=float) for T in fixed_before])  # (7, 4, 4)
        self._axes = np.stack([np.asarray(a, dtype=float) / np.linalg.norm(a) for a in axes])  # (7, 3)
        self._T_last_tip = np.asarray(T_last_tip, dtype=float)
        self.lower_rad = np.asarray(lower_rad, dtype=float)
        self.upper_rad = np.asarray(upper_rad, dtype=float)
        self.tip_link = tip_link
        for a in (self._fixed, self._axes, self.lower_rad, self.upper_rad):
            a.setflags(write=False)
        # Fast path when every axis is +z or -z (the YuMi's URDF): the sign per joint.
        zs = self._axes[:, 2]
        self._z_sign = zs.copy() if np.allclose(np.abs(zs), 1.0) and np.allclose(self._axes[:, :2], 0.0) else None
        if np.any(self.lower_rad >= self.upper_rad):
            raise ConfigError(f"kinematics.{arm.value}", "a joint's lower limit is not below its upper limit")

    # ----------------------------------------------------------------------------- FK
    def fk_batch(self, q_rad: np.ndarray, with_joints: bool = False):
        """World poses of the TCP for a batch of configurations.

        Args:
            q_rad: (N, 7) joint values [rad].
            with_joints: also return joint axes and origins in the world (for the Jacobian).

        Returns:
            T_world_tcp (N, 4, 4); with ``with_joints`` also (N, 7, 3) axes and (N, 7, 3) origins.
        """
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        n = q.shape[0]
        T = np.broadcast_to(self._fixed[0], (n, 4, 4)).copy()
        axes_w = np.empty((n, 7, 3)) if with_joints else None
        origins_w = np.empty((n, 7, 3)) if with_joints else None
        if self._z_sign is not None:
            # Every joint turns about its local +-z: T @ Rz(q) only mixes the first two columns.
            qs = q * self._z_sign
            c = np.cos(qs)
            s_ = np.sin(qs)
            for i in range(7):
                if i:
                    T = T @ self._fixed[i]
                if with_joints:
                    axes_w[:, i] = T[:, :3, 2] * self._z_sign[i]
                    origins_w[:, i] = T[:, :3, 3]
                col0 = T[:, :3, 0].copy()
                col1 = T[:, :3, 1]
                ci = c[:, i:i + 1]
                si = s_[:, i:i + 1]
                T[:, :3, 0] = ci * col0 + si * col1
                T[:, :3, 1] = ci * col1 - si * col0
        else:
            J = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
            for i in range(7):
                if i:
                    T = T @ self._fixed[i]
                if with_joints:
                    axes_w[:, i] = T[:, :3, :3] @ self._axes[i]
                    origins_w[:, i] = T[:, :3, 3]
                J[:, :3, :3] = _axis_rotations(self._axes[i], q[:, i])
                T = T @ J
        T = T @ self._T_last_tip
        if with_joints:
            return T, axes_w, origins_w
        return T

    def fk(self, q_rad: Sequence[float]) -> np.ndarray:
        """World pose of the TCP (4, 4) for one configuration (7,) [rad]."""
        return self.fk_batch(np.asarray(q_rad, dtype=float)[None, :])[0]

    def jacobian_batch(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Geometric Jacobians (linear rows first, world frame) of the TCP.

        Returns:
            (T_world_tcp (N, 4, 4), J (N, 6, 7)); columns in [m/rad] and [rad/rad].
        """
        T, axes_w, origins_w = self.fk_batch(q_rad, with_joints=True)
        p = T[:, None, :3, 3]
        Jv = np.cross(axes_w, p - origins_w)  # (N, 7, 3)
        J = np.concatenate([Jv, axes_w], axis=2).transpose(0, 2, 1)  # (N, 6, 7)
        return T, J

    def within_limits(self, q_rad: np.ndarray, tol_rad: float = 1e-9) -> np.ndarray:
        """True per row where every joint is within its limits (N,) or a scalar bool for (7,)."""
        q = np.asarray(q_rad, dtype=float)
        ok = np.all((q >= self.lower_rad - tol_rad) & (q <= self.upper_rad + tol_rad), axis=-1)
        return ok

    # ----------------------------------------------------------------------------- IK
    def _pose_errors(self, T: np.ndarray, T_target: np.ndarray) -> np.ndarray:
        dp = T_target[:, :3, 3] - T[:, :3, 3]
        dR = T_target[:, :3, :3] @ np.transpose(T[:, :3, :3], (0, 2, 1))
        return np.concatenate([dp, batch_rotation_log(dR)], axis=1)

    def _lm(self, q0: np.ndarray, T_target: np.ndarray, cfg: IKConfig) -> tuple[np.ndarray, np.ndarray, int]:
        """Batched LM from starts q0 (N, 7) towards T_target (N, 4, 4); returns q, errors (N, 6), iterations."""
        q = np.clip(q0.copy(), self.lower_rad, self.upper_rad)
        active = np.ones(q.shape[0], dtype=bool)
        err = np.zeros((q.shape[0], 6))
        best = np.full(q.shape[0], np.inf)  # best weighted error so far
        stall = np.zeros(q.shape[0], dtype=int)  # iterations without a 1 % improvement
        eye6 = np.eye(6)
        it = 0
        for it in range(1, cfg.max_iterations + 1):
            idx = np.nonzero(active)[0]
            T, J = self.jacobian_batch(q[idx])
            e = self._pose_errors(T, T_target[idx])
            err[idx] = e
            done = (np.linalg.norm(e[:, :3], axis=1) < cfg.tolerance_m) & (np.linalg.norm(e[:, 3:], axis=1) < cfg.tolerance_rad)
            # A start that stopped improving (stuck at a limit or out of reach) is given up early.
            w = np.linalg.norm(e[:, :3], axis=1) + 0.1 * np.linalg.norm(e[:, 3:], axis=1)
            improved = w < 0.99 * best[idx]
            best[idx] = np.minimum(best[idx], w)
            stall[idx] = np.where(improved, 0, stall[idx] + 1)
            stuck = stall[idx] >= 6
            active[idx[done | stuck]] = False
            keep = ~(done | stuck)
            if not np.any(keep):
                break
            idx, J, e = idx[keep], J[keep], e[keep]
            lam = cfg.damping + 0.05 * np.sum(e * e, axis=1)  # LM: more damping far from the goal
            A = J @ np.transpose(J, (0, 2, 1)) + lam[:, None, None] * eye6
            y = np.linalg.solve(A, e[:, :, None])
            dq = (np.transpose(J, (0, 2, 1)) @ y)[:, :, 0]
            norm = np.linalg.norm(dq, axis=1)
            scale = np.minimum(1.0, 0.5 / np.maximum(norm, 1e-12))  # at most 0.5 rad per step
            q[idx] = np.clip(q[idx] + dq * scale[:, None], self.lower_rad, self.upper_rad)
        else:
            idx = np.nonzero(active)[0]
            if idx.size:
                T = self.fk_batch(q[idx])
                err[idx] = self._pose_errors(T, T_target[idx])
        return q, err, it

    def _shift_towards(self, q: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """Shift multi-turn joints by multiples of 2 pi towards the seed where limits allow."""
        out = q.copy()
        for j in range(7):
            if self.upper_rad[j] - self.lower_rad[j] <= 2.0 * math.pi:
                continue
            for k in (-1.0, 1.0):
                cand = out[..., j] + k * 2.0 * math.pi
                better = (np.abs(cand - seed[..., j]) < np.abs(out[..., j] - seed[..., j])) & \
                         (cand >= self.lower_rad[j]) & (cand <= self.upper_rad[j])
                out[..., j] = np.where(better, cand, out[..., j])
        return out

    def ik_batch(
        self,
        T_world_tcp: np.ndarray,
        seeds_rad: np.ndarray,
        cfg: IKConfig,
        rng: np.random.Generator,
    ) -> list[IKResult]:
        """Solve IK for a batch of target poses.

        Args:
            T_world_tcp: (N, 4, 4) target TCP poses in the world [m].
            seeds_rad: (N, 7) or (7,) preferred configurations [rad].
            cfg: tolerances, iterations, restarts, damping.
            rng: seeded generator for the random restarts.

        Returns:
            One :class:`IKResult` per target, in order.
        """
        T_target = np.asarray(T_world_tcp, dtype=float).reshape(-1, 4, 4)
        n = T_target.shape[0]
        seeds = np.broadcast_to(np.asarray(seeds_rad, dtype=float), (n, 7)).copy()
        q, err, iters = self._lm(seeds, T_target, cfg)
        ok = self._converged(err, cfg)
        best_q = q.copy()
        best_err = err.copy()
        total_iters = np.full(n, iters)
        for _ in range(cfg.restarts):
            todo = np.nonzero(~ok)[0]
            if todo.size == 0:
                break
            starts = rng.uniform(self.lower_rad, self.upper_rad, size=(todo.size, 7))
            # Half-way between seed and a random draw keeps restarts in the seed's neighbourhood.
            starts = 0.5 * (starts + seeds[todo])
            q2, err2, it2 = self._lm(starts, T_target[todo], cfg)
            ok2 = self._converged(err2, cfg)
            total_iters[todo] += it2
            improve = ok2 | (np.linalg.norm(err2, axis=1) < np.linalg.norm(best_err[todo], axis=1))
            best_q[todo[improve]] = q2[improve]
            best_err[todo[improve]] = err2[improve]
            ok[todo[ok2]] = True
        best_q = self._shift_towards(best_q, seeds)
        out = []
        for i in range(n):
            out.append(IKResult(
                success=bool(ok[i] and self.within_limits(best_q[i])),
                q_rad=best_q[i].copy(),
                position_error_m=float(np.linalg.norm(best_err[i, :3])),
                rotation_error_rad=float(np.linalg.norm(best_err[i, 3:])),
                iterations=int(total_iters[i]),
            ))
        return out

    def ik(self, T_world_tcp: np.ndarray, seed_rad: Sequence[float], cfg: IKConfig,
           rng: np.random.Generator) -> IKResult:
        """Solve IK for one target pose (4, 4), preferring a solution near ``seed_rad`` (7,)."""
        return self.ik_batch(np.asarray(T_world_tcp)[None], np.asarray(seed_rad, dtype=float), cfg, rng)[0]

    @staticmethod
    def _converged(err: np.ndarray, cfg: IKConfig) -> np.ndarray:
        return (np.linalg.norm(err[:, :3], axis=1) < cfg.tolerance_m) & (np.linalg.norm(err[:, 3:], axis=1) < cfg.tolerance_rad)


def urdf_origin(el: ET.Element | None) -> np.ndarray:
    """A URDF `<origin xyz rpy>` element as a 4x4 transform (identity when absent)."""
    if el is None:
        return np.eye(4)
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    return make_transform(rpy_to_matrix(rpy), xyz)


def load_arm_kinematics(
    urdf_path: Path,
    arm: Arm,
    lower_rad: Sequence[float] | None = None,
    upper_rad: Sequence[float] | None = None,
) -> ArmKinematics:
    """Build one arm's chain from a URDF file.

    Args:
        urdf_path: the robot description (root link is the world frame).
        arm: which arm; the chain ends at ``yumi_tcp_{l,r}``.
        lower_rad, upper_rad: joint limits for the IK (7,) [rad]; the URDF's when omitted.

    Raises:
        ConfigError: the file is unreadable or the chain does not match ``ARM_JOINT_NAMES``.
    """
    try:
        root = ET.parse(str(urdf_path)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(str(urdf_path), f"cannot read the URDF: {exc}") from None
    by_child = {}
    for j in root.findall("joint"):
        child = j.find("child")
        if child is not None:
            by_child[child.get("link")] = j
    tip = f"yumi_tcp_{arm.suffix}"
    chain = []
    link = tip
    while link in by_child:
        j = by_child[link]
        chain.append(j)
        link = j.find("parent").get("link")
    chain.reverse()
    if not chain:
        raise ConfigError(str(urdf_path), f"no chain to {tip}")
    names = tuple(j.get("name") for j in chain if j.get("type") in ("revolute", "continuous"))
    if names != ARM_JOINT_NAMES[arm]:
        raise ConfigError(str(urdf_path), f"chain to {tip} has joints {names}, expected {ARM_JOINT_NAMES[arm]}")
    fixed_before = []
    axes = []
    lo, hi = [], []
    acc = np.eye(4)
    for j in chain:
        acc = acc @ urdf_origin(j.find("origin"))
        if j.get("type") in ("revolute", "continuous"):
            fixed_before.append(acc)
            axis_el = j.find("axis")
            axes.append(np.array([float(v) for v in (axis_el.get("xyz") if axis_el is not None else "1 0 0").split()]))
            lim = j.find("limit")
            lo.append(float(lim.get("lower")) if lim is not None else -math.pi)
            hi.append(float(lim.get("upper")) if lim is not None else math.pi)
            acc = np.eye(4)
        elif j.get("type") != "fixed":
            raise ConfigError(str(urdf_path), f"joint {j.get('name')} on the arm chain is {j.get('type')}")
    return ArmKinematics(
        arm=arm,
        joint_names=names,
        fixed_before=fixed_before,
        axes=axes,
        T_last_tip=acc,
        lower_rad=lo if lower_rad is None else lower_rad,
        upper_rad=hi if upper_rad is None else upper_rad,
        tip_link=tip,
    )
