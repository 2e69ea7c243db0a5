"""Helpers of the executive tests: a lock-step EGM rig over real UDP on loopback.

The rig steps a world (the kinematic one, or the pybullet SimWorld), ticks one
:class:`EgmControllerEmulator` per arm, and lets the executive's :class:`RtLoop` answer, one
4 ms cycle at a time, so that "detected within 3 cycles" is exact and independent of load.
Every socket binds 127.0.0.1 on a free port, and everything is closed after the test.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from kinematic_world import KinematicWorld  # noqa: E402

from tube_common.plan import Arm  # noqa: E402
from tube_exec.egm_client import EgmChannel  # noqa: E402
from tube_exec.exec_config import load_egm_config, load_executive_config  # noqa: E402
from tube_exec.limits import load_arm_limits  # noqa: E402
from tube_exec.rt_loop import RtLoop  # noqa: E402
from yumi_sim.egm_controller import EgmControllerEmulator  # noqa: E402
from yumi_sim.robot_config import load_robot_config  # noqa: E402

LIMITS = {arm: load_arm_limits(arm) for arm in Arm}
HOME = {arm: np.array(load_robot_config().home_rad[arm]) for arm in Arm}


class FakeClock:
    """The loop's monotonic clock, advanced by the rig in lock-step with simulated time."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Rig:
    def __init__(self, world, arms=tuple(Arm), egm_overrides=None, exec_overrides=None, components=(), spin_s=0.0):
        self.world = world
        self.components = list(components)  # more cell components: tick(sim_time_s) after the step
        egm = load_egm_config()
        if egm_overrides:
            egm = dataclasses.replace(egm, controller=dataclasses.replace(egm.controller, **egm_overrides))
        cfg = load_executive_config()
        if exec_overrides:
            cfg = dataclasses.replace(cfg, faults=dataclasses.replace(cfg.faults, **exec_overrides))
        self.cfg = cfg
        self.clock = FakeClock()
        self.channels = {arm: EgmChannel(arm, ("127.0.0.1", 0)) for arm in arms}
        self.controllers = {}
        try:
            for arm in arms:
                self.controllers[arm] = EgmControllerEmulator(
                    world, arm, port=0, sensor_addr=self.channels[arm].address, config=egm, limits=LIMITS[arm],
                    clock=lambda: world.sim_time_s)  # lock-step: every cycle gives the sensor its full window
        except Exception:
            self.close()
            raise
        self.loop = RtLoop(self.channels, LIMITS, cfg, clock=self.clock, spin_s=spin_s)
        self.feedback = {arm: [] for arm in arms}

    def cycle(self, n: int = 1, wait_s: float = 0.002) -> None:
        """n EGM cycles: physics step, controller ticks (EgmRobot out), loop answers."""
        for _ in range(n):
            self.world.step()
            t = self.world.sim_time_s
            for c in self.controllers.values():
                c.tick(t)
            for comp in self.components:
                comp.tick(t)
            self.clock.t = 100.0 + t
            self.loop.poll_once(wait_s if not any(c.sending for c in self.controllers.values()) else 0.05)
            for arm in self.feedback:  # what the executive received over EGM
                self.feedback[arm].append(np.array(self.loop.snapshot(arm).feedback_q_rad))

    def close(self) -> None:
        for c in self.controllers.values():
            c.close()
        for ch in self.channels.values():
            ch.close()
