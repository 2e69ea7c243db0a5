"""Codec of the gripper CAN protocol: round trips, wire layout, range checks, fuzzed decoding."""

from __future__ import annotations

import random
import re
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import ProtocolError
from tube_exec.gripper.codec import (
    COMMAND_BASE,
    FAULT_BASE,
    HEARTBEAT_BASE,
    STATUS_BASE,
    WIDTH_LSB_M,
    CommandFrame,
    FaultCode,
    FaultFrame,
    FrameError,
    HeartbeatFrame,
    Opcode,
    StatusFlag,
    StatusFrame,
    decode,
    encode,
)

nodes = st.integers(1, 127)
u8 = st.integers(0, 255)
widths = st.integers(0, 5000).map(lambda n: n * WIDTH_LSB_M)  # 0..0.05 m on the wire grid
forces = st.integers(0, 2000).map(lambda n: n * 0.01)  # 0..20 N


@settings(max_examples=300, deadline=None)
@given(nodes, st.sampled_from([op for op in Opcode if op != Opcode.NONE]), u8, widths, forces)
def test_command_round_trip(node, op, seq, width, force):
    frame = CommandFrame(node, op, seq, width, force)
    arb_id, data = encode(frame)
    assert arb_id == COMMAND_BASE + node and len(data) == 8
    back = decode(arb_id, data)
    assert isinstance(back, CommandFrame)
    assert (back.node, back.opcode, back.seq) == (node, op, seq)
    assert back.width_m == pytest.approx(width, abs=1e-12)
    assert back.force_n == pytest.approx(force, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(nodes, st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), st.integers(0, 0x1F), u8, u8, u8)
def test_status_round_trip_is_exact_on_the_wire_grid(node, w, f, flags, seq, op, code):
    frame = StatusFrame(node, w * 1e-5, f * 1e-2, flags, seq, op, code)
    arb_id, data = encode(frame)
    assert arb_id == STATUS_BASE + node
    back = decode(arb_id, data)
    assert isinstance(back, StatusFrame)
    assert encode(back) == (arb_id, data)
    assert (back.flags, back.seq, back.opcode, back.fault_code) == (flags, seq, op, code)
    assert back.moving == bool(flags & StatusFlag.MOVING)
    assert back.object_held == bool(flags & StatusFlag.OBJECT_HELD)
    assert back.done == bool(flags & StatusFlag.DONE)


@given(nodes, st.integers(0, 2), u8)
def test_heartbeat_round_trip(node, state, counter):
    arb_id, data = encode(HeartbeatFrame(node, state, counter))
    assert arb_id == HEARTBEAT_BASE + node and len(data) == 2
    assert decode(arb_id, data) == HeartbeatFrame(node, state, counter)


@given(nodes, st.integers(1, 255), st.booleans(), st.integers(0, 0xFFFF))
def test_fault_round_trip(node, code, active, detail):
    arb_id, data = encode(FaultFrame(node, code, active, detail))
    assert arb_id == FAULT_BASE + node and len(data) == 4
    assert decode(arb_id, data) == FaultFrame(node, code, active, detail)


def test_wire_layout_matches_the_document():
    # docs/can_protocol.md, worked example: left gripper (node 1), GRIP seq 7, 16 mm, 10 N.
    arb_id, data = encode(CommandFrame(1, Opcode.GRIP, 7, 0.016, 10.0))
    assert arb_id == 0x201
    assert data == bytes([0x03, 0x07, 0x40, 0x06, 0xE8, 0x03, 0x00, 0x00])
    # status: 16.00 mm, 9.50 N, DONE|OBJECT_HELD, seq 7, GRIP, no fault.
    arb_id, data = encode(StatusFrame(2, 0.016, 9.5, 0x0A, 7, 3, 0))
    assert arb_id == 0x182 and data == struct.pack("<HHBBBB", 1600, 950, 0x0A, 7, 3, 0)
    assert encode(HeartbeatFrame(1, 1, 42)) == (0x701, bytes([1, 42]))
    assert encode(FaultFrame(2, FaultCode.OVERLOAD, True, 1500)) == (0x082, bytes([1, 1, 0xDC, 0x05]))


@pytest.mark.parametrize(
    "frame, words",
    [
        (CommandFrame(0, Opcode.OPEN, 1, 0.01), "node id"),  # node 0 is not a gripper
        (CommandFrame(128, Opcode.OPEN, 1, 0.01), "node id"),
        (CommandFrame(1, Opcode.OPEN, 256, 0.01), "seq"),
        (CommandFrame(1, Opcode.OPEN, 1, 0.051), "width_m"),  # beyond the finger stroke
        (CommandFrame(1, Opcode.OPEN, 1, -0.001), "width_m"),
        (CommandFrame(1, Opcode.GRIP, 1, 0.01, 20.5), "force_n"),  # beyond the rated force
        (CommandFrame(1, Opcode.GRIP, 1, float("nan"), 5.0), "finite"),
        (CommandFrame(1, Opcode.GRIP, 1, 0.01, float("inf")), "finite"),
        (CommandFrame(1, Opcode.NONE, 1), "NONE"),
        (CommandFrame(1, 9, 1), "Opcode"),  # type: ignore[arg-type]
        (FaultFrame(1, 0, True), "no fault"),
        (StatusFrame(1, 0.01, 1.0, 0x20, 0, 0, 0), "flags"),
    ],
)
def test_encode_refuses_unsendable_values(frame, words):
    with pytest.raises(ProtocolError, match=words):
        encode(frame)


@pytest.mark.parametrize(
    "arb_id, data, ext, kind",
    [
        (0x201, bytes(7), False, "bad_dlc"),  # command one byte short
        (0x181, bytes(9), False, "bad_dlc"),
        (0x701, bytes([1]), False, "bad_dlc"),
        (0x201, bytes([0, 1, 0, 0, 0, 0, 0, 0]), False, "bad_value"),  # opcode NONE
        (0x201, bytes([9, 1, 0, 0, 0, 0, 0, 0]), False, "bad_value"),  # opcode unknown
        (0x201, bytes([1, 1, 0, 0, 0, 0, 1, 0]), False, "bad_value"),  # reserved not zero
        (0x181, bytes([0, 0, 0, 0, 0x20, 0, 0, 0]), False, "bad_value"),  # reserved flag bit
        (0x701, bytes([3, 0]), False, "bad_value"),  # heartbeat state unknown
        (0x081, bytes([0, 1, 0, 0]), False, "bad_value"),  # fault code 0
        (0x081, bytes([1, 2, 0, 0]), False, "bad_value"),  # active neither 0 nor 1
        (0x200, bytes(8), False, "foreign_id"),  # node 0
        (0x123, bytes(8), False, "foreign_id"),  # another function
        (0x201, bytes(8), True, "extended_id"),
        (0x800, bytes(8), False, "bad_value"),  # does not fit 11 bits
    ],
)
def test_decode_names_what_is_wrong(arb_id, data, ext, kind):
    result = decode(arb_id, data, ext)
    assert isinstance(result, FrameError) and result.kind == kind and result.reason


def test_fuzzed_frames_never_crash_and_errors_are_counted():
    rng = random.Random(20261213)
    kinds = {"ok": 0}
    valid = [encode(CommandFrame(1, Opcode.GRIP, 3, 0.016, 10.0)), encode(StatusFrame(2, 0.02, 3.0, 9, 3, 3, 0)),
             encode(HeartbeatFrame(1, 1, 5)), encode(FaultFrame(2, 4, True, 9))]
    for i in range(100_000):
        if i % 2:  # fully random identifier and payload
            arb_id = rng.randrange(0, 0x1000)
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 10)))
            ext = rng.random() < 0.05
        else:  # a valid frame with one byte, the length or the node mutated
            arb_id, data = valid[rng.randrange(4)]
            data = bytearray(data)
            r = rng.random()
            if r < 0.6 and data:
                data[rng.randrange(len(data))] = rng.randrange(256)
            elif r < 0.8:
                data = data[: rng.randrange(len(data) + 1)] if rng.random() < 0.5 else data + b"\0"
            else:
                arb_id = (arb_id & 0x780) | rng.randrange(128)
            ext = False
        result = decode(arb_id, bytes(data), ext)
        if isinstance(result, FrameError):
            kinds[result.kind] = kinds.get(result.kind, 0) + 1
        else:
            kinds["ok"] += 1
            if isinstance(result, CommandFrame) and (result.width_m > 0.05 or result.force_n > 20.0):
                # well-formed on the wire but unsafe: the gripper rejects it, nobody may send it
                with pytest.raises(ProtocolError):
                    encode(result)
                kinds["unsendable"] = kinds.get("unsendable", 0) + 1
            else:
                assert decode(*encode(result), False) == result  # every accepted frame re-encodes
    assert sum(kinds.values()) - kinds.get("unsendable", 0) == 100_000
    assert set(kinds) == {"ok", "unsendable", "bad_dlc", "bad_value", "foreign_id", "extended_id"}
    assert kinds["bad_dlc"] > 1000 and kinds["bad_value"] > 1000 and kinds["ok"] > 1000


def test_the_documented_example_decodes_as_described():
    # docs/can_protocol.md, "Example": every frame line there decodes to what its comment says.
    doc = (Path(__file__).resolve().parents[2] / "docs" / "can_protocol.md").read_text()
    block = doc.split("## Example", 1)[1].split("```")[1]
    frames = []
    for line in block.splitlines():
        m = re.match(r"\s*0x([0-9A-F]{3})\s+\[(\d)\]\s+((?:[0-9A-F]{2} ?)+)", line)
        if m:
            data = bytes.fromhex(m.group(3))
            assert len(data) == int(m.group(2))
            frames.append(decode(int(m.group(1), 16), data))
    assert frames == [
        CommandFrame(1, Opcode.GRIP, 7, 1600 * WIDTH_LSB_M, 1000 * 0.01),
        StatusFrame(1, 1600 * WIDTH_LSB_M, 0.0, StatusFlag.MOVING, 7, Opcode.GRIP, 0),
        StatusFrame(1, 1600 * WIDTH_LSB_M, 1000 * 0.01, StatusFlag.OBJECT_HELD | StatusFlag.DONE, 7, Opcode.GRIP, 0),
        HeartbeatFrame(1, 1, 42),
    ]
