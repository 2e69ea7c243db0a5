"""A small kinematic world for the EGM tests until/alongside the pybullet SimWorld.

Each arm's joints follow their target like a stiff position servo: per 4 ms step the joint
moves towards the target by at most its velocity limit, so the controller's reference is
reached one step later. ``block(arm, j)`` freezes a joint (a collision), ``offset(arm, j, d)``
displaces the measured value (an encoder slip), ``torque(arm, j, tau)`` forces a torque reading.
"""

from __future__ import annotations

import numpy as np

from tube_common.plan import Arm


class KinematicWorld:
    def __init__(self, q0: dict[Arm, np.ndarray], velocity_limit_rad_s: np.ndarray, time_step_s: float = 0.004):
        self.dt = time_step_s
        self._t = 0.0
        self._q = {a: np.array(q, dtype=float) for a, q in q0.items()}
        self._dq = {a: np.zeros(7) for a in q0}
        self._target = {a: np.array(q, dtype=float) for a, q in q0.items()}
        self._vmax = np.asarray(velocity_limit_rad_s, dtype=float)
        self._blocked = {a: np.zeros(7, dtype=bool) for a in q0}
        self._offset = {a: np.zeros(7) for a in q0}
        self._torque = {a: np.zeros(7) for a in q0}

    @property
    def sim_time_s(self) -> float:
        return self._t

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            for a in self._q:
                step = np.clip(self._target[a] - self._q[a], -self._vmax * self.dt, self._vmax * self.dt)
                step[self._blocked[a]] = 0.0
                self._q[a] = self._q[a] + step
                self._dq[a] = step / self.dt
            self._t += self.dt

    def arm_q_rad(self, arm: Arm) -> np.ndarray:
        return self._q[arm] + self._offset[arm]

    def arm_dq_rad_s(self, arm: Arm) -> np.ndarray:
        return self._dq[arm].copy()

    def arm_torque_nm(self, arm: Arm) -> np.ndarray:
        return self._torque[arm].copy()

    def set_arm_target_rad(self, arm: Arm, q_rad, dq_rad_s=None) -> None:
        self._target[arm] = np.array(q_rad, dtype=float)

    def block(self, arm: Arm, joint: int) -> None:
        self._blocked[arm][joint] = True

    def offset(self, arm: Arm, joint: int, d_rad: float) -> None:
        self._offset[arm][joint] += d_rad

    def torque(self, arm: Arm, joint: int, tau_nm: float) -> None:
        self._torque[arm][joint] = tau_nm
