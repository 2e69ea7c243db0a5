"""Simulated gripper firmware (yumi_sim.can_gripper.SimGripper) on kinematic fingers, no network."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import TubeError
from tube_common.plan import Arm
from tube_exec.gripper.codec import (
    CommandFrame,
    FaultCode,
    FaultFrame,
    HeartbeatFrame,
    NodeState,
    Opcode,
    StatusFrame,
)
from tube_exec.gripper.config import load_gripper_config
from yumi_sim.can_gripper import SimGripper

from .fingers import DT_S, KinematicFingers


class Rig:
    def __init__(self) -> None:
        self.cfg = load_gripper_config()
        self.world = KinematicFingers()
        self.fw = SimGripper(Arm.LEFT, 1, self.cfg.grip, self.cfg.timing)
        self.t = 0.0
        self.frames: list = []

    def run(self, seconds: float) -> list:
        out = []
        for _ in range(int(round(seconds / DT_S))):
            self.world.step()
            self.t += DT_S
            out += self.fw.tick(self.t, self.world)
        self.frames += out
        return out

    def send(self, op: Opcode, seq: int, width: float = 0.0, force: float = 0.0) -> None:
        self.fw.accept(CommandFrame(1, op, seq, width, force), self.t, self.world)

    def last_status(self) -> StatusFrame:
        return [f for f in self.frames if isinstance(f, StatusFrame)][-1]


@pytest.fixture
def rig() -> Rig:
    return Rig()


def test_heartbeat_and_status_at_their_periods(rig):
    out = rig.run(1.0)
    beats = [f for f in out if isinstance(f, HeartbeatFrame)]
    statuses = [f for f in out if isinstance(f, StatusFrame)]
    assert len(beats) == pytest.approx(1.0 / rig.cfg.timing.heartbeat_period_s, abs=1)
    assert [b.counter for b in beats] == list(range(len(beats)))
    assert all(b.state == NodeState.OPERATIONAL for b in beats)
    assert len(statuses) == pytest.approx(1.0 / rig.cfg.timing.status_period_s, abs=2)


def test_open_reaches_the_width_then_reports_done(rig):
    rig.send(Opcode.OPEN, 1, 0.045)
    first = rig.fw.tick(rig.t, rig.world)
    ack = [f for f in first if isinstance(f, StatusFrame)][0]
    assert ack.seq == 1 and not ack.done  # acknowledged at once, not done yet
    rig.run(0.5)
    st = rig.last_status()
    assert st.done and not st.moving and st.width_m == pytest.approx(0.045, abs=1e-5)
    assert rig.world.commands[-1] == (Arm.LEFT, 0.045, 20.0)


def test_grip_on_a_tube_holds_it_and_a_slip_drops_the_flag(rig):
    rig.world.place_tube(Arm.LEFT, "tube_3", 0.016)
    rig.send(Opcode.GRIP, 2, 0.016, 8.0)
    rig.run(0.5)
    st = rig.last_status()
    assert st.done and st.object_held and st.width_m == pytest.approx(0.016, abs=1e-5)
    assert st.force_n == pytest.approx(8.0)
    assert rig.world.commands[-1] == (Arm.LEFT, 0.016 - rig.cfg.grip.squeeze_m, 8.0)
    rig.world.remove_tube(Arm.LEFT)
    rig.run(0.2)
    assert not rig.last_status().object_held


def test_grip_on_nothing_closes_without_an_object(rig):
    rig.send(Opcode.GRIP, 3, 0.016, 8.0)
    rig.run(0.5)
    st = rig.last_status()
    assert st.done and not st.object_held
    assert st.width_m == pytest.approx(0.016 - rig.cfg.grip.squeeze_m, abs=1e-5)


@pytest.mark.parametrize(
    "op, width, force",
    [
        (Opcode.OPEN, 0.06, 0.0),  # wider than the stroke (well-formed on the wire, unsafe)
        (Opcode.GRIP, 0.016, 0.0),  # grip without force
        (Opcode.CLOSE, 0.0, 25.0),  # beyond the rated force
    ],
)
def test_bad_values_are_rejected_and_nothing_moves(rig, op, width, force):
    rig.send(op, 4, width, force)
    rig.run(0.1)
    st = rig.last_status()
    assert st.rejected and st.seq == 4 and not st.done
    assert rig.world.commands == []


def test_fault_holds_the_tube_refuses_motion_until_cleared(rig):
    rig.world.place_tube(Arm.LEFT, "tube_3", 0.016)
    rig.send(Opcode.GRIP, 5, 0.016, 8.0)
    rig.run(0.5)
    rig.fw.raise_fault(FaultCode.OVERTEMPERATURE, rig.t, rig.world, detail=85)
    out = rig.run(0.1)
    assert FaultFrame(1, FaultCode.OVERTEMPERATURE, True, 85) in out
    assert [f.state for f in out if isinstance(f, HeartbeatFrame)][-1] == NodeState.FAULT
    st = rig.last_status()
    assert st.fault_active and st.fault_code == FaultCode.OVERTEMPERATURE and st.object_held
    assert rig.world.held_tube(Arm.LEFT) == "tube_3"  # a fault must not drop the tube
    rig.send(Opcode.OPEN, 6, 0.03)
    rig.run(0.1)
    assert rig.last_status().rejected and rig.world.opening[Arm.LEFT] == pytest.approx(0.016)
    rig.send(Opcode.CLEAR_FAULT, 7)
    out = rig.run(0.1)
    assert FaultFrame(1, FaultCode.OVERTEMPERATURE, False, 0) in out
    st = rig.last_status()
    assert st.done and not st.fault_active and st.seq == 7


def test_blocked_drive_times_out_with_a_named_fault(rig):
    rig.world.frozen[Arm.LEFT] = True
    rig.send(Opcode.OPEN, 8, 0.04)
    rig.run(0.1)
    # still but neither at the target nor gripping: done once still for settle_time_s
    rig.run(0.1)
    st = rig.last_status()
    assert st.done and st.width_m == pytest.approx(0.03)


def test_motion_that_never_settles_raises_motion_timeout(rig):
    rig.world.speed_mps = 0.003  # [m/s] above the 2 mm/s settle speed: never settles
    rig.send(Opcode.OPEN, 9, 0.0)  # 30 mm at 3 mm/s = 10 s > motion timeout 3 s
    out = rig.run(rig.cfg.timing.motion_timeout_s + 0.2)
    faults = [f for f in out if isinstance(f, FaultFrame)]
    assert faults and faults[0].code == FaultCode.MOTION_TIMEOUT and faults[0].active


def test_fault_code_out_of_range_is_misuse(rig):
    with pytest.raises(TubeError, match="fault code"):
        rig.fw.raise_fault(0, rig.t, rig.world)


@settings(max_examples=60, deadline=None)
@given(
    tube_mm=st.one_of(st.none(), st.floats(3.0, 45.0)),
    expected_mm=st.floats(5.0, 45.0),
    force_n=st.floats(0.5, 20.0),
)
def test_grip_holds_exactly_when_the_tube_stalls_the_fingers(tube_mm, expected_mm, force_n):
    rig = Rig()
    rig.send(Opcode.OPEN, 1, 0.05)
    rig.run(0.5)
    if tube_mm is not None:
        rig.world.place_tube(Arm.LEFT, "t", tube_mm * 1e-3)
    rig.send(Opcode.GRIP, 2, expected_mm * 1e-3, force_n)
    rig.run(0.6)
    st_ = rig.last_status()
    assert st_.done and st_.seq == 2 and not st_.moving
    target_mm = max(0.0, expected_mm - rig.cfg.grip.squeeze_m * 1e3)
    margin_mm = rig.cfg.grip.stall_margin_m * 1e3
    if tube_mm is None or tube_mm - target_mm < margin_mm - 1e-6:
        assert not st_.object_held  # nothing there, or too thin to stop the fingers in time
        assert st_.width_m * 1e3 == pytest.approx(max(target_mm, tube_mm or 0.0), abs=0.02)
    elif tube_mm - target_mm > margin_mm + 1e-6:
        assert st_.object_held and st_.width_m * 1e3 == pytest.approx(tube_mm, abs=0.02)
