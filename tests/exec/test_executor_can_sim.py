"""MoveExecutor on the whole simulated chain: pybullet SimWorld, EGM controller emulators over
UDP, the CAN grippers over a real socketcand connection (python-can), with a real tube."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pybullet as pb
import pytest

from exec_rig import LIMITS, Rig
from tube_common.plan import Arm, GraspSpec, GripperStep, HoleRef, JointPathStep, MovePlan
from tube_exec.executor import MoveExecutor
from tube_exec.faults import FaultName

world_mod = pytest.importorskip("yumi_sim.world")
scene_mod = pytest.importorskip("yumi_sim.scene")
can_sim = pytest.importorskip("yumi_sim.can_gripper")
gripper_mod = pytest.importorskip("tube_exec.gripper")

ARM = Arm.RIGHT


class Handover:
    """Holds a tube between the open fingers until the world's grasp model takes it."""

    def __init__(self, world):
        self.world = world
        self.tube_id = None
        self.slip = False  # set from the test: the tube slips out (done in the world's thread)

    def tick(self, _t):
        if self.slip:
            self.slip = False
            self.world.release_grasp(ARM)
        if self.tube_id is None:
            return
        if self.world.held_tube(ARM) == self.tube_id:
            self.tube_id = None
            return
        xyz, quat = self.world.tcp_pose_world(ARM)
        body = self.world.tubes[self.tube_id].body_id
        pb.resetBasePositionAndOrientation(body, xyz.tolist(), quat.tolist(), physicsClientId=self.world.client)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.world.client)


class Paced:
    """The rig cycling every 4 ms of wall time (the CAN client's watchdog runs on wall time)."""

    def __init__(self, rig):
        self.rig = rig
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        t0, k = time.monotonic(), 0
        while not self.stop.is_set():
            k += 1
            d = t0 + k * 0.004 - time.monotonic()
            if d > 0:
                time.sleep(d)
            self.rig.cycle(1)

    def close(self):
        self.stop.set()
        self.thread.join(5)


@pytest.fixture
def chain():
    world = world_mod.SimWorld(scene_mod.load_scene(scene_mod.default_scene_path()))
    base = gripper_mod.load_gripper_config()
    bridge = can_sim.CanGripperBridge(world, base, port=0)
    timing = dataclasses.replace(base.timing, heartbeat_timeout_s=1.0, ack_timeout_s=1.0)  # a starved machine
    cfg = dataclasses.replace(base, bus=dataclasses.replace(base.bus, port=bridge.port), timing=timing)
    handover = Handover(world)
    rig = paced = None
    grippers = {}
    try:
        rig = Rig(world, components=[bridge, handover],
                  exec_overrides={"egm_timeout_s": 1.0, "tracking_tolerance_rad": 0.2})
        rig.cycle(10)
        paced = Paced(rig)
        for arm in Arm:
            grippers[arm] = gripper_mod.CanGripper(cfg, arm)
            assert grippers[arm].wait_ready(5.0)
        ex = MoveExecutor(rig.loop, grippers, LIMITS, rig.cfg, clock=rig.clock)
        yield world, rig, ex, handover, grippers
    finally:
        for g in grippers.values():
            g.shutdown()
        if paced is not None:
            paced.close()
        if rig is not None:
            rig.close()
        bridge.close()
        world.close()


def _plan(q0, tube_width):
    q1 = q0.copy()
    q1[0] += 0.15
    q2 = q1.copy()
    q2[0] += 0.15
    q2[3] -= 0.1
    steps = (
        GripperStep("open", ARM, "open", 0.03),
        JointPathStep("approach", ARM, (tuple(q0), tuple(q1))),
        GripperStep("grip", ARM, "grip", tube_width, 10.0, expect_object=True),
        JointPathStep("transit", ARM, (tuple(q1), tuple((q1 + q2) / 2), tuple(q2))),
        GripperStep("release", ARM, "open", 0.03, expect_object=False),
    )
    return MovePlan("t", HoleRef("r", 0, 0), HoleRef("r", 0, 1), ARM, GraspSpec(0, 0, 0.08, 0, 0.03), steps)


def _tube(world):
    tid = sorted(world.tubes)[0]
    return tid, world.tubes[tid].grasp_diameter_m


def test_pick_carry_release_over_egm_and_can(chain):
    world, rig, ex, handover, grippers = chain
    tid, width = _tube(world)
    q0 = np.array(rig.loop.snapshot(ARM).feedback_q_rad)
    plan = _plan(q0, width)
    handover.tube_id = tid  # the tube is handed between the fingers once they are open
    out = ex.execute(plan)
    assert out.success, out.reason
    assert out.completed_steps == 5 and out.holding[ARM] is False
    np.testing.assert_allclose(out.final_q_rad[ARM], plan.steps[3].waypoints_rad[-1], atol=0.005)


def test_tube_lost_in_transit_over_can_stops_the_arm(chain):
    world, rig, ex, handover, grippers = chain
    tid, width = _tube(world)
    q0 = np.array(rig.loop.snapshot(ARM).feedback_q_rad)
    plan = _plan(q0, width)
    handover.tube_id = tid
    first = ex.execute(MovePlan(plan.tube_type, plan.from_hole, plan.to_hole, ARM, plan.grasp, plan.steps[:3]))
    assert first.success, first.reason
    timer = threading.Timer(0.1, lambda: setattr(handover, "slip", True))  # the tube slips out
    timer.start()
    try:
        out = ex.execute(MovePlan(plan.tube_type, plan.from_hole, plan.to_hole, ARM, plan.grasp, plan.steps[3:]))
    finally:
        timer.cancel()
    assert not out.success and out.fault is not None and out.fault.name is FaultName.OBJECT_LOST, out.reason
    assert out.failed_step == "transit" and out.holding[ARM] is False
    time.sleep(0.1)
    assert np.all(np.abs(world.arm_dq_rad_s(ARM)) < 0.02)
