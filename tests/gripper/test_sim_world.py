"""The grippers on the real pybullet world (yumi_sim.world.SimWorld) over a real socketcand
connection: python-can client <-> CanGripperBridge <-> SimWorld fingers, with a real tube.

The arm stays at home; a tube of the default scene is held in the air between the open fingers
(its pose re-set before each step) until the world's grasp model attaches it, as if handed over.
"""

from __future__ import annotations

import queue

import pybullet as pb
import pytest

from tube_common.plan import Arm
from tube_exec.gripper import FAULT_DEVICE, FAULT_OBJECT_LOST, CanGripper, GripperOutcome, load_gripper_config
from tube_exec.gripper.codec import FaultCode
from yumi_sim.can_gripper import CanGripperBridge
from yumi_sim.scene import default_scene_path, load_scene
from yumi_sim.world import SimWorld

from .fingers import CellLoop, relaxed_config

WAIT_S = 5.0  # liveness bound for events, not a performance threshold


class Handover:
    """Keeps one tube between ``arm``'s fingers until the world holds it (loop thread only)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.active: tuple[Arm, str] | None = None

    def offer(self, arm: Arm, tube_id: str) -> None:
        self.active = (arm, tube_id)

    def __call__(self) -> None:
        if self.active is None:
            return
        arm, tube_id = self.active
        if self.world.held_tube(arm) == tube_id:
            self.active = None
            return
        xyz, quat = self.world.tcp_pose_world(arm)
        body, cid = self.world.tubes[tube_id].body_id, self.world.client
        pb.resetBasePositionAndOrientation(body, xyz.tolist(), quat.tolist(), physicsClientId=cid)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)


@pytest.fixture
def sim():
    world = SimWorld(load_scene(default_scene_path()))
    base = load_gripper_config()
    bridge = CanGripperBridge(world, base, port=0)
    config = relaxed_config(base, bridge.port)
    handover = Handover(world)
    events = {arm: queue.Queue() for arm in Arm}
    grippers = {}
    loop = CellLoop(world, bridge, before_step=handover)
    loop.__enter__()
    try:
        for arm in Arm:
            grippers[arm] = CanGripper(config, arm, on_fault=events[arm].put)
            assert grippers[arm].wait_ready(WAIT_S)
        yield world, loop, handover, grippers, events
    finally:
        for g in grippers.values():
            g.shutdown()
        loop.__exit__(None, None, None)
        bridge.close()
        world.close()


def _first_tube(world: SimWorld) -> tuple[str, float]:
    tube_id = sorted(world.tubes)[0]
    return tube_id, world.tubes[tube_id].grasp_diameter_m


def test_open_grip_release_a_real_tube(sim):
    world, loop, handover, grippers, _ = sim
    left = grippers[Arm.LEFT]
    tube_id, width_m = _first_tube(world)
    opened = left.open(0.04)
    assert opened.ok and loop.call(lambda: world.finger_opening_m(Arm.LEFT)) == pytest.approx(0.04, abs=1e-3)
    loop.call(lambda: handover.offer(Arm.LEFT, tube_id))

    held = left.grip(width_m, 10.0)
    assert held.outcome == GripperOutcome.OK, held.reason
    assert held.object_held and loop.call(lambda: world.held_tube(Arm.LEFT)) == tube_id
    assert abs(held.width_m - width_m) <= 0.004

    released = left.open(0.04)
    assert released.ok and not released.object_held
    loop.run_for(0.3)
    assert loop.call(lambda: world.held_tube(Arm.LEFT)) is None
    tube_z_m, tcp_z_m = loop.call(
        lambda: (float(world.tube_pose_world(tube_id)[0][2]), float(world.tcp_pose_world(Arm.LEFT)[0][2]))
    )
    assert tube_z_m < tcp_z_m - 0.02  # it fell out of the fingers


def test_grip_on_nothing_and_close_on_a_real_world(sim):
    world, loop, _, grippers, _ = sim
    right = grippers[Arm.RIGHT]
    empty = right.grip(0.016, 10.0)
    assert empty.outcome == GripperOutcome.NO_OBJECT and not empty.object_held
    closed = right.close_fingers(5.0)
    assert closed.ok and not closed.object_held and closed.width_m < 0.002
    assert loop.call(lambda: world.held_tube(Arm.RIGHT)) is None


def test_slip_in_the_world_is_object_lost(sim):
    world, loop, handover, grippers, events = sim
    left = grippers[Arm.LEFT]
    tube_id, width_m = _first_tube(world)
    assert left.open(0.04).ok
    loop.call(lambda: handover.offer(Arm.LEFT, tube_id))
    assert left.grip(width_m, 10.0).ok
    assert loop.call(lambda: world.release_grasp(Arm.LEFT)) == tube_id  # the simulator's slip fault
    ev = events[Arm.LEFT].get(timeout=WAIT_S)
    assert ev.name == FAULT_OBJECT_LOST
    assert left.status().object_lost and not left.status().object_held


def test_fault_while_holding_keeps_the_real_tube(sim):
    world, loop, handover, grippers, events = sim
    right = grippers[Arm.RIGHT]
    tube_id, width_m = _first_tube(world)
    assert right.open(0.04).ok
    loop.call(lambda: handover.offer(Arm.RIGHT, tube_id))
    assert right.grip(width_m, 10.0).ok
    loop.bridge.inject_fault(FaultCode.OVERTEMPERATURE, Arm.RIGHT)
    ev = events[Arm.RIGHT].get(timeout=WAIT_S)
    assert ev.name == FAULT_DEVICE and ev.code == FaultCode.OVERTEMPERATURE
    loop.run_for(0.5)
    assert loop.call(lambda: world.held_tube(Arm.RIGHT)) == tube_id
    assert right.open(0.04).outcome == GripperOutcome.FAULT
    assert loop.call(lambda: world.held_tube(Arm.RIGHT)) == tube_id
    assert right.clear_fault().ok and right.open(0.04).ok
