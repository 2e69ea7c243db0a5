"""EGM codec: round trips, the YuMi axis-7 mapping, units on the wire, fuzzed decoding."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import abb_egm_pb2 as pb
from tube_common.errors import ProtocolError
from tube_exec.egm import (
    MciState,
    MotorState,
    RapidState,
    RobotCodec,
    RobotFrame,
    SensorCodec,
    SensorFrame,
    chain_rad_to_wire_deg,
    decode_robot,
    decode_sensor,
    encode_robot,
    encode_sensor,
    wire_deg_to_chain_rad,
)

angle = st.floats(min_value=-6.0, max_value=6.0, allow_nan=False, allow_infinity=False)
joints7 = st.tuples(*[angle] * 7)


@settings(max_examples=200, deadline=None)
@given(q=joints7, dq=joints7, seq=st.integers(0, 2**32 - 1), tm=st.integers(0, 2**32 - 1))
def test_sensor_round_trip(q, dq, seq, tm):
    back = decode_sensor(encode_sensor(SensorFrame(seqno=seq, tm_ms=tm, q_rad=q, dq_rad_s=dq)))
    assert back.seqno == seq and back.tm_ms == tm
    np.testing.assert_allclose(back.q_rad, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.dq_rad_s, dq, rtol=0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    q=joints7,
    p=joints7,
    seq=st.integers(0, 2**32 - 1),
    t=st.floats(min_value=0.0, max_value=2e9),
    motor=st.sampled_from(list(MotorState)),
    mci=st.sampled_from(list(MciState)),
    rapid=st.sampled_from(list(RapidState)),
    coll=st.booleans(),
    util=st.floats(min_value=0.0, max_value=500.0),
)
def test_robot_round_trip(q, p, seq, t, motor, mci, rapid, coll, util):
    f = RobotFrame(seqno=seq, tm_ms=seq // 3, feedback_q_rad=q, feedback_time_s=t, planned_q_rad=p,
                   motor=motor, mci=mci, rapid=rapid, utilization_pct=util, collision_triggered=coll)
    back = decode_robot(encode_robot(f))
    assert (back.seqno, back.tm_ms, back.motor, back.mci, back.rapid, back.collision_triggered) == (
        seq, seq // 3, motor, mci, rapid, coll)
    np.testing.assert_allclose(back.feedback_q_rad, q, atol=1e-12)
    np.testing.assert_allclose(back.planned_q_rad, p, atol=1e-12)
    assert back.feedback_time_s == pytest.approx(t, abs=1e-6)
    assert back.utilization_pct == util


def test_axis7_travels_as_first_external_joint_in_degrees():
    q = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)  # chain order: axes 1, 2, 7, 3, 4, 5, 6
    msg = pb.EgmSensor()
    msg.ParseFromString(encode_sensor(SensorFrame(seqno=1, tm_ms=2, q_rad=q)))
    assert list(msg.planned.joints.joints) == pytest.approx([math.degrees(v) for v in (0.1, 0.2, 0.4, 0.5, 0.6, 0.7)])
    assert list(msg.planned.externalJoints.joints) == pytest.approx([math.degrees(0.3)])
    assert msg.header.mtype == pb.EgmHeader.MSGTYPE_CORRECTION
    assert not msg.HasField("speedRef")
    j, e = chain_rad_to_wire_deg(q)
    assert wire_deg_to_chain_rad(j, e) == pytest.approx(q)


def test_field_numbers_match_abb_layout():
    # A hand-built datagram with ABB's numbers: EgmSensor.planned = 2, EgmPlanned.joints = 1,
    # externalJoints = 3, EgmJoints.joints = 1 (packed doubles); header = 1, seqno = 1.
    d = pb.EgmRobot.DESCRIPTOR
    assert {f.name: f.number for f in d.fields} == {
        "header": 1, "feedBack": 2, "planned": 3, "motorState": 4, "mciState": 5,
        "mciConvergenceMet": 6, "testSignals": 7, "rapidExecState": 8, "measuredForce": 9,
        "utilizationRate": 10, "moveIndex": 11, "CollisionInfo": 12, "RAPIDfromRobot": 13}
    assert {f.name: f.number for f in pb.EgmSensor.DESCRIPTOR.fields} == {
        "header": 1, "planned": 2, "speedRef": 3, "RAPIDtoRobot": 4}
    assert {f.name: f.number for f in pb.EgmCollisionInfo.DESCRIPTOR.fields} == {
        "collsionTriggered": 1, "collDetQuota": 2}
    assert pb.EgmClock.DESCRIPTOR.fields_by_name["usec"].number == 2


def test_encoding_nan_is_refused():
    with pytest.raises(ProtocolError, match="non-finite"):
        encode_sensor(SensorFrame(seqno=0, tm_ms=0, q_rad=(0.0, 0.0, math.nan, 0, 0, 0, 0)))


def test_decoding_nan_is_left_to_the_controller():
    msg = pb.EgmSensor()
    msg.header.seqno = 1
    msg.planned.joints.joints.extend([0, 0, math.nan, 0, 0, 0])
    msg.planned.externalJoints.joints.append(math.inf)
    back = decode_sensor(msg.SerializeToString())
    assert math.isnan(back.q_rad[3]) and math.isinf(back.q_rad[2])


@pytest.mark.parametrize(
    "datagram, problem",
    [
        (b"", "no header"),  # empty: parses as an empty message
        (b"\xff\xff\xff\xff", "malformed"),  # invalid tag
        (b"\x0a\x02\x08\x01", "no planned"),  # header only
    ],
)
def test_sensor_decode_errors_are_protocol_errors(datagram, problem):
    with pytest.raises(ProtocolError, match=problem):
        decode_sensor(datagram)


def test_robot_with_five_joints_is_rejected():
    msg = pb.EgmRobot()
    msg.header.seqno = 1
    msg.feedBack.joints.joints.extend([0.0] * 5)
    msg.feedBack.externalJoints.joints.append(0.0)
    with pytest.raises(ProtocolError, match="expected 6 joints"):
        decode_robot(msg.SerializeToString())


def _fuzz(decoder, valid: bytes, n: int, seed: int) -> tuple[int, int]:
    rng = random.Random(seed)
    ok = errors = 0
    for i in range(n):
        if i % 2:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 120)))
        else:  # mutate a valid datagram: flip, insert, delete, truncate
            b = bytearray(valid)
            for _ in range(rng.randint(1, 4)):
                op = rng.randint(0, 3)
                pos = rng.randrange(len(b)) if b else 0
                if op == 0 and b:
                    b[pos] ^= 1 << rng.randint(0, 7)
                elif op == 1:
                    b.insert(pos, rng.getrandbits(8))
                elif op == 2 and b:
                    del b[pos]
                else:
                    b = b[: rng.randint(0, len(b))]
            data = bytes(b)
        try:
            decoder(data)
            ok += 1
        except ProtocolError:
            errors += 1
    return ok, errors


def test_fuzzed_datagrams_never_crash_either_decoder():
    rc, sc = RobotCodec(), SensorCodec()
    robot = rc.encode(seqno=7, tm_ms=28, feedback_q_rad=[0.1] * 7, feedback_time_s=1.5,
                      planned_q_rad=[0.2] * 7, motor=1, mci=3, rapid=2)
    sensor = sc.encode(seqno=7, tm_ms=28, q_rad=[0.1] * 7, dq_rad_s=[0.0] * 7)
    n = 100_000  # per decoder, half random, half mutated
    ok_r, err_r = _fuzz(rc.decode_into_self, robot, n, seed=1)
    ok_s, err_s = _fuzz(sc.decode_into_self, sensor, n, seed=2)
    assert ok_r + err_r == n and ok_s + err_s == n
    assert err_r > n // 4 and err_s > n // 4  # most garbage is recognised as such
    # the codecs stay usable after all that garbage
    rc.decode_into_self(robot)
    assert rc.seqno == 7 and rc.feedback_q_rad == pytest.approx([0.1] * 7)
