"""The controller emulator alone, driven by a hand-written sensor over real loopback UDP."""

from __future__ import annotations

import dataclasses
import math
import socket

import numpy as np
import pytest

from exec_rig import HOME, LIMITS
from tube_common.plan import Arm
from tube_exec.egm import MciState, MotorState, RapidState, SensorCodec, decode_robot
from tube_exec.exec_config import load_egm_config
from yumi_sim.egm_controller import EgmControllerEmulator, SessionEnd

ARM = Arm.RIGHT


class Sensor:
    """A minimal EGM sensor: a UDP socket that reads EgmRobot and can answer."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.addr = self.sock.getsockname()
        self.codec = SensorCodec()
        self.peer = None
        self.seq = 0

    def read(self):
        data, self.peer = self.sock.recvfrom(65536)
        return decode_robot(data)

    def read_all(self):
        self.sock.setblocking(False)
        out = []
        try:
            while True:
                data, self.peer = self.sock.recvfrom(65536)
                out.append(decode_robot(data))
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.5)
        return out

    def send(self, q, sock=None):
        self.seq += 1
        (sock or self.sock).sendto(self.codec.encode(seqno=self.seq, tm_ms=0, q_rad=q), self.peer)

    def close(self):
        self.sock.close()


@pytest.fixture
def setup(kin_world):
    s = Sensor()
    cfg = load_egm_config()
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, comm_timeout_s=0.2))
    c = EgmControllerEmulator(kin_world, ARM, port=0, sensor_addr=s.addr, config=cfg, limits=LIMITS[ARM],
                              clock=lambda: kin_world.sim_time_s)  # lock-step: every tick a full cycle
    try:
        yield kin_world, c, s
    finally:
        c.close()
        s.close()


def step(world, c):
    world.step()
    c.tick(world.sim_time_s)


def test_session_messages_count_up_with_states_and_feedback(setup):
    world, c, s = setup
    frames = []
    for _ in range(5):
        step(world, c)
        frames.append(s.read())
    assert [f.seqno for f in frames] == [0, 1, 2, 3, 4]
    assert [f.tm_ms for f in frames] == [4, 8, 12, 16, 20]
    assert all(f.motor == MotorState.ON and f.mci == MciState.RUNNING and f.rapid == RapidState.RUNNING for f in frames)
    np.testing.assert_allclose(frames[-1].feedback_q_rad, HOME[ARM], atol=1e-9)
    assert frames[1].feedback_time_s - frames[0].feedback_time_s == pytest.approx(0.004, abs=2e-6)


def test_reference_is_applied_and_held_and_stale_cycles_counted(setup):
    world, c, s = setup
    step(world, c)
    s.read()
    target = HOME[ARM] + 0.003
    s.send(target)
    step(world, c)  # the controller reads the reference
    s.read()
    for _ in range(4):  # no new reference: hold the last one
        step(world, c)
        f = s.read()
    np.testing.assert_allclose(f.feedback_q_rad, target, atol=1e-9)
    np.testing.assert_allclose(f.planned_q_rad, target, atol=1e-9)
    assert c.stale_cycles == 4 + 0 and c.session_active
    assert c.late_cycles == 0


def test_a_tick_too_soon_after_a_late_one_is_a_late_cycle_not_a_stale_reference(kin_world):
    """The emulator's own late tick (less than half a cycle after its previous EgmRobot left)
    gave the sensor no time to answer: counted in late_cycles; a full cycle without an
    answer is a stale reference."""
    s = Sensor()
    now = [0.0]
    c = EgmControllerEmulator(kin_world, ARM, port=0, sensor_addr=s.addr, config=load_egm_config(),
                              limits=LIMITS[ARM], clock=lambda: now[0])
    try:
        step(kin_world, c)
        s.read()
        s.send(HOME[ARM])  # the sensor streams
        now[0] += 0.004
        step(kin_world, c)
        s.read()
        now[0] += 0.0005  # a late tick right after the previous one: no time to answer
        step(kin_world, c)
        s.read()
        assert (c.stale_cycles, c.late_cycles) == (0, 1)
        now[0] += 0.004  # a full cycle and still no answer: stale
        step(kin_world, c)
        assert (c.stale_cycles, c.late_cycles) == (1, 1)
        s.read()
        s.send(HOME[ARM])
        now[0] += 0.0005  # answered in time even on a short cycle: fresh, neither
        step(kin_world, c)
        assert (c.stale_cycles, c.late_cycles) == (1, 1)
    finally:
        c.close()
        s.close()


@pytest.mark.parametrize(
    "bad",
    [
        [math.nan] + [0.0] * 6,  # NaN
        [math.inf] + [0.0] * 6,  # inf
        "outside",  # a joint beyond its URDF limit
        "jump",  # a step faster than 1.5 x the velocity limit
    ],
)
def test_bad_reference_gives_error_state_motors_off_then_silence(setup, bad):
    world, c, s = setup
    step(world, c)
    s.read()
    if bad == "outside":
        q = HOME[ARM].copy()
        q[0] = LIMITS[ARM].upper_rad[0] + 0.001
    elif bad == "jump":
        q = HOME[ARM] + 0.1
    else:
        q = np.array(bad, dtype=float)
    if not np.all(np.isfinite(q)):  # our codec refuses to encode NaN: build the datagram by hand
        import abb_egm_pb2 as pb

        m = pb.EgmSensor()
        m.header.seqno = 1
        m.planned.joints.joints.extend([float(q[i]) * 57.29577951308232 for i in (0, 1, 3, 4, 5, 6)])
        m.planned.externalJoints.joints.append(float(q[2]))
        s.sock.sendto(m.SerializeToString(), s.peer)
    else:
        s.send(q)
    for _ in range(10):
        step(world, c)
    frames = s.read_all()
    assert frames and frames[0].motor == MotorState.OFF and frames[0].mci == MciState.ERROR
    assert frames[0].rapid == RapidState.STOPPED and not frames[0].collision_triggered
    assert len(frames) == load_egm_config().controller.final_messages  # then silence
    assert c.end_reason == SessionEnd.OUT_OF_BOUNDS and not c.sending
    np.testing.assert_allclose(world.arm_q_rad(ARM), HOME[ARM], atol=1e-9)  # it did not move


def test_datagrams_from_another_address_are_ignored(setup):
    world, c, s = setup
    step(world, c)
    s.read()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other.bind(("127.0.0.1", 0))
        s.send(HOME[ARM] + 0.003, sock=other)
        step(world, c)
        f = s.read()
    finally:
        other.close()
    assert c.foreign_datagrams == 1
    np.testing.assert_allclose(f.planned_q_rad, HOME[ARM], atol=1e-9)


def test_comm_timeout_ends_the_session(setup):
    world, c, s = setup
    n = int(round(0.2 / 0.004))
    for _ in range(n - 1):
        step(world, c)
    assert c.session_active
    step(world, c)
    assert c.end_reason == SessionEnd.COMM_TIMEOUT
    frames = s.read_all()
    assert frames[-1].mci == MciState.STOPPED and frames[-1].rapid == RapidState.STOPPED
    assert frames[-1].motor == MotorState.ON


@pytest.mark.parametrize("how", ["overload", "torque", "blocked"])
def test_motor_supervision_collision_stop(setup, how):
    world, c, s = setup
    step(world, c)
    s.read()
    q = HOME[ARM].copy()
    for k in range(20):  # move joint 0 steadily
        q[0] += 0.004
        s.send(q)
        step(world, c)
        s.read()
    if how == "overload":
        c.inject_overload()
    elif how == "torque":
        world.torque(ARM, 1, 1000.0)
    else:
        world.block(ARM, 0)
    q_before = world.arm_q_rad(ARM)[0]
    for k in range(30):
        q[0] += 0.004
        s.send(q)
        step(world, c)
    frames = s.read_all()
    stopped = [f for f in frames if f.collision_triggered]
    assert stopped and all(f.mci == MciState.ERROR and f.rapid == RapidState.STOPPED for f in stopped)
    assert stopped[0].motor == MotorState.ON  # a collision stop keeps the motors on
    assert len(stopped) == load_egm_config().controller.final_messages and not c.sending
    assert c.end_reason == SessionEnd.COLLISION
    # stopped and backed off against the motion of joint 0
    assert world.arm_q_rad(ARM)[0] < q_before + 0.03
    assert stopped[-1].planned_q_rad[0] < stopped[0].feedback_q_rad[0] or how == "blocked"
    c.restart_session()
    step(world, c)
    f = s.read()
    assert f.seqno == 0 and f.mci == MciState.RUNNING and not f.collision_triggered


def test_delay_hook_holds_messages_back_in_sim_time(setup):
    world, c, s = setup
    c.delay_s = 0.012  # three cycles
    for _ in range(3):
        step(world, c)
    assert s.read_all() == []
    step(world, c)
    frames = s.read_all()
    assert [f.seqno for f in frames] == [0]
    c.delay_s = 0.0  # what is in flight keeps its delay; nothing is lost or reordered
    got = []
    for _ in range(4):
        step(world, c)
        got += [f.seqno for f in s.read_all()]
    assert got == list(range(1, c.seqno))  # every message since, in order


def test_drop_hook_loses_outgoing_datagrams_and_seqno_shows_the_gap(setup):
    world, c, s = setup
    c.drop_packets(2, incoming=False)
    for _ in range(4):
        step(world, c)
    assert [f.seqno for f in s.read_all()] == [2, 3]
    assert c.dropped_datagrams == 2
