"""The executive against the real pybullet SimWorld through the controller emulator (loopback UDP)."""

from __future__ import annotations

import numpy as np
import pytest

from exec_rig import LIMITS, Rig
from tube_common.plan import Arm
from tube_exec.egm import MciState
from tube_exec.faults import FaultName
from tube_exec.trajectory import time_parameterize

world_mod = pytest.importorskip("yumi_sim.world")
scene_mod = pytest.importorskip("yumi_sim.scene")
DT = 0.004


@pytest.fixture(scope="module")
def sim_rig():
    world = world_mod.SimWorld(scene_mod.load_scene("config/scenes/default.yaml"))
    rig = None
    try:
        rig = Rig(world)
        rig.cycle(25)
        yield rig
    finally:
        if rig is not None:
            rig.close()
        world.close()


def test_streamed_trajectories_tracked_on_pybullet_within_limits(sim_rig):
    rig = sim_rig
    trajs = {}
    for arm in Arm:
        start = np.array(rig.loop.snapshot(arm).reference_q_rad)
        goal = start.copy()
        goal[[0, 3, 5]] += np.array([0.5, -0.3, -0.3]) * (1 if arm is Arm.RIGHT else -1)
        r = time_parameterize(np.array([start, (start + goal) / 2 + 0.05, goal]), LIMITS[arm])
        assert r.ok, r.reason
        trajs[arm] = (r.trajectory, goal)
        rig.loop.start_trajectory(arm, r.trajectory)
    k0 = len(rig.feedback[Arm.LEFT])
    rig.cycle(max(t.n_samples for t, _ in trajs.values()) + 60)
    assert not [e for e in rig.loop.peek_events() if e.kind in ("fault", "rejected")]
    for arm, (t, goal) in trajs.items():
        fb = np.array(rig.feedback[arm][k0:])
        worst = max(
            float(np.min(np.max(np.abs(t.q_rad[np.clip(np.arange(k - 4, k + 1), 0, t.n_samples - 1)] - fb[k]), axis=1)))
            for k in range(len(fb))
        )
        assert worst <= 0.01, f"{arm.value}: feedback {worst:.4f} rad from the plan"
        assert float(np.max(np.abs(fb[-1] - goal))) <= 0.002
        v = np.diff(fb, axis=0) / DT
        assert np.all(np.abs(v) <= LIMITS[arm].velocity_rad_s * 1.05)
        assert rig.controllers[arm].stale_cycles == 0


def test_overload_on_pybullet_is_a_collision_stop_detected_at_once(sim_rig):
    rig = sim_rig
    arm = Arm.LEFT
    start = np.array(rig.loop.snapshot(arm).reference_q_rad)
    goal = start.copy()
    goal[0] += 0.6
    t = time_parameterize(np.array([start, goal]), LIMITS[arm]).trajectory
    for a in Arm:  # forget what the previous test left
        while rig.loop.pop_event(a) is not None:
            pass
    rig.loop.start_trajectory(arm, t)
    rig.cycle(t.n_samples // 2)
    rig.controllers[arm].inject_overload()
    rig.cycle(1)
    [f] = [e.fault for e in rig.loop.peek_events() if e.kind == "fault"]
    assert f.name is FaultName.MOTOR_SUPERVISION and rig.controllers[arm].mci == MciState.ERROR
    rig.cycle(100)
    assert np.all(np.abs(rig.world.arm_dq_rad_s(arm)) < 0.01)
    rig.controllers[arm].restart_session()
    rig.loop.clear_faults(arm)
    rig.cycle(5)
    assert rig.loop.snapshot(arm).faults == ()
