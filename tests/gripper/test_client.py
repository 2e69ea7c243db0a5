"""CanGripper (python-can, socketcand interface) against the simulator's bridge over real TCP.

Both arms' clients share the one bus, each on its own connection, as in the cell. The world is
the kinematic finger model (tests/gripper/fingers.py); test_sim_world.py repeats the gripping
tests on the pybullet world.
"""

from __future__ import annotations

import dataclasses
import queue
import socket
import threading
import time

import pytest

from tube_common.config import config_dir
from tube_common.errors import ProtocolError, StateError, TubeError
from tube_common.plan import Arm
from tube_exec.gripper import (
    FAULT_DEVICE,
    FAULT_HEARTBEAT,
    FAULT_OBJECT_LOST,
    CanGripper,
    GripperOutcome,
    load_gripper_config,
)
from tube_exec.gripper.codec import FaultCode, Opcode
from yumi_sim.can_gripper import CanGripperBridge, make_component

from .fingers import CellLoop, KinematicFingers, relaxed_config

WAIT_S = 5.0  # liveness bound for events, not a performance threshold


class Cell:
    def __init__(self) -> None:
        base = load_gripper_config()
        self.world = KinematicFingers()
        self.bridge = CanGripperBridge(self.world, base, port=0)
        self.config = relaxed_config(base, self.bridge.port)
        self.loop = CellLoop(self.world, self.bridge)
        self.events: dict[Arm, queue.Queue] = {arm: queue.Queue() for arm in Arm}
        self.grippers: dict[Arm, CanGripper] = {}

    def gripper(self, arm: Arm, config=None) -> CanGripper:
        g = CanGripper(config or self.config, arm, on_fault=self.events[arm].put)
        self.grippers[arm] = g
        return g

    def next_event(self, arm: Arm):
        return self.events[arm].get(timeout=WAIT_S)


@pytest.fixture
def cell():
    c = Cell()
    c.loop.__enter__()
    try:
        for arm in Arm:
            assert c.gripper(arm).wait_ready(WAIT_S)
        yield c
    finally:
        for g in c.grippers.values():
            g.shutdown()
        c.loop.__exit__(None, None, None)
        c.bridge.close()


def test_open_grip_close_with_object_detection_on_both_arms(cell):
    left, right = cell.grippers[Arm.LEFT], cell.grippers[Arm.RIGHT]
    assert left.open(0.04).ok and right.open(0.035).ok
    assert left.status().width_m == pytest.approx(0.04, abs=1e-4)
    assert right.status().width_m == pytest.approx(0.035, abs=1e-4)
    cell.loop.call(lambda: cell.world.place_tube(Arm.LEFT, "blue_0", 0.016))

    held = left.grip(0.016, 10.0)
    assert held.outcome == GripperOutcome.OK and held.object_held
    assert held.width_m == pytest.approx(0.016, abs=1e-4) and held.force_n == pytest.approx(10.0, abs=0.01)
    assert cell.world.held_tube(Arm.LEFT) == "blue_0"

    empty = right.grip(0.016, 10.0)  # nothing between the right fingers
    assert empty.outcome == GripperOutcome.NO_OBJECT and not empty.object_held
    assert "without an object" in empty.reason

    closed = right.close_fingers(5.0)
    assert closed.ok and not closed.object_held and closed.width_m == pytest.approx(0.0, abs=1e-4)

    released = left.open(0.03)
    assert released.ok and not released.object_held
    assert cell.world.held_tube(Arm.LEFT) is None
    assert left.counters().errors == 0 and left.counters().frames > 0


def test_grip_judges_the_object_width(cell):
    g = cell.grippers[Arm.RIGHT]
    cell.loop.call(lambda: cell.world.place_tube(Arm.RIGHT, "blue_0", 0.016))
    wider = g.grip(0.011, 8.0)  # expected 11 mm; a 16 mm tube stops the fingers
    assert wider.outcome == GripperOutcome.UNEXPECTED_WIDTH and wider.object_held
    assert "16.00 mm wide, expected 11.00 mm" in wider.reason
    assert g.open(0.03).ok
    cell.loop.call(lambda: cell.world.place_tube(Arm.RIGHT, "red_0", 0.008))
    thinner = g.grip(0.016, 8.0)  # the fingers aim only squeeze_m inside 16 mm: 8 mm is not met
    assert thinner.outcome == GripperOutcome.NO_OBJECT


def test_slip_is_reported_as_object_lost(cell):
    g = cell.grippers[Arm.LEFT]
    cell.loop.call(lambda: cell.world.place_tube(Arm.LEFT, "blue_0", 0.016))
    assert g.grip(0.016, 10.0).ok
    cell.loop.call(lambda: cell.world.remove_tube(Arm.LEFT))
    ev = cell.next_event(Arm.LEFT)
    assert ev.name == FAULT_OBJECT_LOST and ev.arm == Arm.LEFT and "object lost" in ev.cause
    st = g.status()
    assert st.object_lost and not st.object_held and st.fault is None
    assert g.open(0.03).ok and not g.status().object_lost  # a new command starts afresh


def test_heartbeat_loss_is_detected_by_name_and_blocks_until_cleared(cell):
    left, right = cell.grippers[Arm.LEFT], cell.grippers[Arm.RIGHT]
    cell.bridge.silence(None, Arm.LEFT)
    ev = cell.next_event(Arm.LEFT)
    assert ev.name == FAULT_HEARTBEAT and ev.code == 0 and "no heartbeat" in ev.cause
    st = left.status()
    assert st.fault == FAULT_HEARTBEAT and st.heartbeat_age_s > cell.config.timing.heartbeat_timeout_s
    assert right.status().fault is None  # the other node on the same bus is fine
    refused = left.open(0.03)
    assert refused.outcome == GripperOutcome.HEARTBEAT and "clear_fault" in refused.reason
    assert left.clear_fault().outcome == GripperOutcome.HEARTBEAT  # still silent
    cell.bridge.silence(0.0, Arm.LEFT)
    assert left.wait_ready(WAIT_S)
    cell.loop.run_for(2 * cell.config.timing.heartbeat_period_s)
    assert left.clear_fault().ok
    assert left.status().fault is None and left.open(0.03).ok
    assert left.counters().heartbeat_gaps > 0
    assert cell.events[Arm.RIGHT].empty()


def test_silence_during_a_command_ends_the_wait_with_heartbeat(cell):
    g = cell.grippers[Arm.RIGHT]
    cell.world.speed_mps = 0.01  # [m/s] 15 mm take 1.5 s: the silence falls inside the motion
    box: list = []
    worker = threading.Thread(target=lambda: box.append(g.open(0.045)))
    worker.start()
    try:
        deadline = time.monotonic() + WAIT_S
        while not g.status().moving and time.monotonic() < deadline:
            time.sleep(0.005)
        assert g.status().moving
        cell.bridge.silence(None, Arm.RIGHT)
    finally:
        worker.join(WAIT_S)
    assert box[0].outcome == GripperOutcome.HEARTBEAT
    assert cell.next_event(Arm.RIGHT).name == FAULT_HEARTBEAT
    assert g.status().fault == FAULT_HEARTBEAT


def test_a_muted_gripper_obeys_the_grip_whose_acknowledgement_is_lost(cell):
    # can_mute (fault injection): the grip is carried out, no frame reaches the bus for a while;
    # a client that took the missing acknowledgement for empty fingers would lift the tube away
    g = cell.grippers[Arm.RIGHT]
    cell.loop.call(lambda: cell.world.place_tube(Arm.RIGHT, "blue_1", 0.016))
    cell.bridge.mute_from_next(Opcode.GRIP, 2.0, Arm.RIGHT)
    assert g.open(0.03).ok  # other commands are not muted
    res = g.grip(0.016, 10.0)
    assert res.outcome in (GripperOutcome.TIMEOUT, GripperOutcome.HEARTBEAT) and not res.object_held
    assert cell.world.held_tube(Arm.RIGHT) == "blue_1"  # it obeyed all the same
    assert cell.bridge.stats().dropped_silenced > 0
    deadline = time.monotonic() + WAIT_S
    while (g.status().heartbeat_age_s > 0.2 or not g.status().object_held) and time.monotonic() < deadline:
        time.sleep(0.01)  # frames again after the mute: the status says what the fingers hold
    assert g.status().object_held
    if g.status().fault is not None:
        assert g.clear_fault().ok
    assert g.open(0.03).ok and cell.world.held_tube(Arm.RIGHT) is None
    with pytest.raises(TubeError, match="mute duration"):
        cell.bridge.mute_from_next(Opcode.GRIP, -1.0)
    # armed for either gripper: the first to grip is muted, the other is not (once per call)
    cell.loop.call(lambda: cell.world.place_tube(Arm.RIGHT, "blue_1", 0.016))
    left = cell.grippers[Arm.LEFT]
    cell.loop.call(lambda: cell.world.place_tube(Arm.LEFT, "red_1", 0.016))
    cell.bridge.mute_from_next(Opcode.GRIP, 2.0)
    assert g.grip(0.016, 10.0).outcome in (GripperOutcome.TIMEOUT, GripperOutcome.HEARTBEAT)
    assert left.grip(0.016, 10.0).ok


def test_fault_frame_is_detected_by_name_with_its_code(cell):
    g = cell.grippers[Arm.RIGHT]
    cell.loop.call(lambda: cell.world.place_tube(Arm.RIGHT, "blue_1", 0.016))
    assert g.grip(0.016, 10.0).ok
    cell.bridge.inject_fault(FaultCode.OVERLOAD, Arm.RIGHT, detail=1500)
    ev = cell.next_event(Arm.RIGHT)
    assert ev.name == FAULT_DEVICE and ev.code == FaultCode.OVERLOAD and "OVERLOAD" in ev.cause
    st = g.status()
    assert st.fault == FAULT_DEVICE and st.fault_code == FaultCode.OVERLOAD
    assert st.object_held and cell.world.held_tube(Arm.RIGHT) == "blue_1"  # the tube is kept
    refused = g.open(0.03)
    assert refused.outcome == GripperOutcome.FAULT and refused.fault_code == FaultCode.OVERLOAD
    assert cell.world.held_tube(Arm.RIGHT) == "blue_1"
    assert g.clear_fault().ok and cell.bridge.fault_code(Arm.RIGHT) == 0
    assert g.open(0.03).ok and cell.world.held_tube(Arm.RIGHT) is None


def test_vendor_fault_code_is_named_too(cell):
    cell.bridge.inject_fault(200, Arm.LEFT)
    ev = cell.next_event(Arm.LEFT)
    assert ev.name == FAULT_DEVICE and ev.code == 200 and "vendor code 200" in ev.cause


def test_unanswered_command_times_out(cell):
    # a client for node 9, which no gripper serves; heartbeat watchdog set long on purpose
    cfg = dataclasses.replace(
        cell.config,
        nodes={Arm.LEFT: 9, Arm.RIGHT: 2},
        timing=dataclasses.replace(cell.config.timing, heartbeat_timeout_s=30.0),
    )
    ghost = CanGripper(cfg, Arm.LEFT)
    try:
        result = ghost.open(0.02)
        assert result.outcome == GripperOutcome.TIMEOUT and "not acknowledged" in result.reason
    finally:
        ghost.shutdown()


def test_misuse_raises(cell):
    g = cell.grippers[Arm.LEFT]
    with pytest.raises(ProtocolError, match="width_m"):
        g.open(0.06)
    with pytest.raises(ProtocolError, match="force"):
        g.grip(0.016, 0.0)
    with pytest.raises(ProtocolError, match="force_n"):
        g.grip(0.016, 25.0)
    g.shutdown()
    with pytest.raises(StateError, match="after shutdown"):
        g.open(0.02)


def test_unreachable_bus_is_one_clear_error():
    cfg = load_gripper_config()
    with socket.socket() as s:  # a port with no server behind it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, port=port, connect_timeout_s=0.5))
    with pytest.raises(ProtocolError, match=f"cannot reach socketcand at 127.0.0.1:{port}"):
        CanGripper(cfg, Arm.LEFT)


def test_simulator_gone_is_a_heartbeat_fault_not_a_hang():
    base = load_gripper_config()
    world = KinematicFingers()
    bridge = CanGripperBridge(world, base, port=0)
    cfg = relaxed_config(base, bridge.port)
    events: queue.Queue = queue.Queue()
    with CellLoop(world, bridge):
        g = CanGripper(cfg, Arm.LEFT, on_fault=events.put)
        try:
            assert g.wait_ready(WAIT_S) and g.open(0.02).ok
            bridge.close()  # the server goes away: the TCP connection closes
            assert events.get(timeout=WAIT_S).name == FAULT_HEARTBEAT
            assert g.open(0.03).outcome == GripperOutcome.HEARTBEAT
        finally:
            g.shutdown()


def test_wrong_channel_is_one_clear_error(cell):
    cfg = dataclasses.replace(cell.config, bus=dataclasses.replace(cell.config.bus, channel="can7"))
    with pytest.raises(ProtocolError, match="refused can7.*unknown bus can7"):
        CanGripper(cfg, Arm.LEFT)


def test_component_factory_serves_on_the_configured_port(tmp_path, monkeypatch):
    # config/sim.yaml lists "yumi_sim.can_gripper:make_component"; both ends read gripper.yaml
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    text = (config_dir() / "gripper.yaml").read_text().replace("port: 29536", f"port: {port}")
    (tmp_path / "gripper.yaml").write_text(text)
    monkeypatch.setenv("TUBE_CONFIG_DIR", str(tmp_path))
    world = KinematicFingers()
    bridge = make_component(world)
    try:
        assert bridge.port == port
        with CellLoop(world, bridge):
            g = CanGripper(load_gripper_config(), Arm.RIGHT)
            try:
                assert g.wait_ready(WAIT_S) and g.open(0.02).ok
            finally:
                g.shutdown()
    finally:
        bridge.close()


def _short_ack(cell, ack_timeout_s: float) -> CanGripper:
    """A second client for the right gripper with a short acknowledgement timeout (the watchdog
    stays at the relaxed 1 s)."""
    timing = dataclasses.replace(cell.config.timing, ack_timeout_s=ack_timeout_s)
    g = CanGripper(dataclasses.replace(cell.config, timing=timing), Arm.RIGHT)
    assert g.wait_ready(WAIT_S)
    return g


def test_a_stalled_link_is_waited_for_not_taken_for_a_lost_command(cell):
    # no frame at all for longer than the acknowledgement timeout (a loaded machine stalls the
    # gripper side or this process for 0.4-0.5 s at times) but shorter than the heartbeat watchdog:
    # the acknowledgement comes with the first frames after the stall, and the command is done
    g = _short_ack(cell, 0.1)
    try:
        cell.bridge.mute_from_next(Opcode.OPEN, 0.4, Arm.RIGHT)
        res = g.open(0.03)
        assert res.outcome == GripperOutcome.OK, res.reason
        assert res.ack_s > 0.1  # it came after the acknowledgement timeout
        assert cell.bridge.stats().dropped_silenced > 0
    finally:
        g.shutdown()


def test_a_command_lost_while_the_gripper_reports_times_out(cell):
    # the command is dropped, the gripper goes on sending status frames that do not echo it:
    # that is a lost command, reported at the acknowledgement timeout
    g = _short_ack(cell, 0.3)
    try:
        cell.bridge.silence(0.1, Arm.RIGHT)  # commands ignored, no frames, for 0.1 s of sim time
        deadline = time.monotonic() + WAIT_S
        while g.status().heartbeat_age_s < 0.06 and time.monotonic() < deadline:
            time.sleep(0.005)  # the silence has begun
        res = g.open(0.03)
        assert res.outcome == GripperOutcome.TIMEOUT, res.reason
        assert "not acknowledged" in res.reason and "none echoing it" in res.reason
        assert res.elapsed_s < 1.0  # at the acknowledgement timeout, not the watchdog's or the command's
        assert g.open(0.03).ok  # the gripper is fine: the next command is done
    finally:
        g.shutdown()
