"""CAN frame codec of the servo-gripper protocol (ROS-free, python-can-free).

The protocol is documented in ``docs/can_protocol.md``; this module is its one
implementation, used by both the executive (:mod:`tube_exec.gripper.client`) and the
simulator (:mod:`yumi_sim.can_gripper`).

All identifiers are 11-bit standard identifiers built as ``function base + node id``
(node id 1..127, one node per gripper), all multi-byte fields are little-endian:

=========  ==========  ===  =========================================================
function   identifier  DLC  payload
=========  ==========  ===  =========================================================
fault      0x080+node  4    code u8, active u8 (1 raised, 0 cleared), detail u16
status     0x180+node  8    width u16 [10 um], force u16 [10 mN], flags u8, seq u8,
                            opcode u8, fault code u8
command    0x200+node  8    opcode u8, seq u8, width u16 [10 um], force u16 [10 mN],
                            reserved u16 (0)
heartbeat  0x700+node  2    state u8, counter u8
=========  ==========  ===  =========================================================

:func:`encode` raises :class:`~tube_common.errors.ProtocolError` for values that cannot or
must not be sent (misuse). :func:`decode` never raises on wire data: a frame that is not
one of ours or is malformed comes back as a :class:`FrameError` value.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Union

from tube_common.errors import ProtocolError

__all__ = [
    "FAULT_BASE",
    "STATUS_BASE",
    "COMMAND_BASE",
    "HEARTBEAT_BASE",
    "WIDTH_LSB_M",
    "FORCE_LSB_N",
    "MAX_COMMAND_WIDTH_M",
    "MAX_COMMAND_FORCE_N",
    "Opcode",
    "FaultCode",
    "NodeState",
    "StatusFlag",
    "CommandFrame",
    "StatusFrame",
    "HeartbeatFrame",
    "FaultFrame",
    "Frame",
    "FrameError",
    "encode",
    "decode",
    "arbitration_id",
]

#: Function bases of the 11-bit identifiers [CAN id]; the node id (1..127) is added.
FAULT_BASE = 0x080
STATUS_BASE = 0x180
COMMAND_BASE = 0x200
HEARTBEAT_BASE = 0x700
_FUNCTION_MASK = 0x780
_NODE_MASK = 0x07F

#: Wire resolution of widths [m per LSB] (10 micrometres) and forces [N per LSB] (10 mN).
WIDTH_LSB_M = 1e-5
FORCE_LSB_N = 1e-2
_U16_MAX = 0xFFFF

#: Largest values a command may carry: the YuMi finger stroke and the servo's rated force.
MAX_COMMAND_WIDTH_M = 0.05
MAX_COMMAND_FORCE_N = 20.0

_COMMAND = struct.Struct("<BBHHH")
_STATUS = struct.Struct("<HHBBBB")
_HEARTBEAT = struct.Struct("<BB")
_FAULT = struct.Struct("<BBH")


class Opcode(IntEnum):
    """Command opcodes (command byte 0)."""

    NONE = 0  #: only in status: no command received since power-up
    OPEN = 1  #: move the fingers to ``width`` (force field ignored)
    CLOSE = 2  #: close fully, limited to ``force`` (width field ignored, send 0)
    GRIP = 3  #: close on an object expected ``width`` wide, squeezing with ``force``
    STOP = 4  #: hold the present opening (width and force fields ignored)
    CLEAR_FAULT = 5  #: acknowledge and clear a latched fault


class FaultCode(IntEnum):
    """Fault codes (fault byte 0, status byte 7). Codes not listed here are still decoded."""

    NONE = 0
    OVERLOAD = 1  #: motor current above its limit for too long
    OVERTEMPERATURE = 2  #: motor or driver too hot
    ENCODER = 3  #: finger position implausible
    MOTION_TIMEOUT = 4  #: a motion did not settle within the motion timeout
    SUPPLY_VOLTAGE = 5  #: supply out of range
    INTERNAL = 6  #: firmware error


class NodeState(IntEnum):
    """Heartbeat byte 0."""

    BOOT = 0
    OPERATIONAL = 1
    FAULT = 2


class StatusFlag(IntEnum):
    """Bits of status byte 4; bits 5..7 are reserved and sent as 0."""

    MOVING = 0x01  #: the fingers are moving
    OBJECT_HELD = 0x02  #: stopped on an object with at least the holding force
    FAULT_ACTIVE = 0x04  #: a fault is latched (code in byte 7)
    DONE = 0x08  #: the command echoed in byte 5 has finished
    REJECTED = 0x10  #: the command echoed in byte 5 was refused (bad value or faulted)


_FLAGS_MASK = 0x1F


def _check_node(node: int) -> None:
    if not (isinstance(node, int) and 1 <= node <= _NODE_MASK):
        raise ProtocolError(f"gripper node id {node!r} outside 1..127")


def _check_u8(name: str, value: int) -> None:
    if not (isinstance(value, int) and 0 <= value <= 0xFF):
        raise ProtocolError(f"{name} {value!r} outside 0..255")


def _to_lsb(name: str, value: float, lsb: float, maximum: float) -> int:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise ProtocolError(f"{name} {value!r} is not a finite number")
    if value < 0.0 or value > maximum:
        raise ProtocolError(f"{name} {value!r} outside 0..{maximum!r}")
    return min(_U16_MAX, int(round(value / lsb)))


@dataclass(frozen=True)
class CommandFrame:
    """Executive -> gripper.

    Attributes:
        node: gripper node id (1..127).
        opcode: what to do.
        seq: command sequence number (0..255), echoed in status; the client never sends 0.
        width_m: target opening for OPEN, expected object width for GRIP, else 0 [m].
        force_n: force limit for CLOSE and GRIP, else 0 [N].
    """

    node: int
    opcode: Opcode
    seq: int
    width_m: float = 0.0
    force_n: float = 0.0


@dataclass(frozen=True)
class StatusFrame:
    """Gripper -> executive, periodically and at once after each command.

    Attributes:
        node: gripper node id.
        width_m: measured opening between the fingers [m].
        force_n: measured grip force [N].
        flags: :class:`StatusFlag` bits.
        seq: sequence number of the last command received (0 before the first).
        opcode: opcode of that command.
        fault_code: latched fault, 0 when none.
    """

    node: int
    width_m: float
    force_n: float
    flags: int
    seq: int
    opcode: int
    fault_code: int

    @property
    def moving(self) -> bool:
        """True while the fingers move."""
        return bool(self.flags & StatusFlag.MOVING)

    @property
    def object_held(self) -> bool:
        """True while stopped on an object with at least the holding force."""
        return bool(self.flags & StatusFlag.OBJECT_HELD)

    @property
    def fault_active(self) -> bool:
        """True while a fault is latched."""
        return bool(self.flags & StatusFlag.FAULT_ACTIVE)

    @property
    def done(self) -> bool:
        """True once the command ``seq`` has finished."""
        return bool(self.flags & StatusFlag.DONE)

    @property
    def rejected(self) -> bool:
        """True when the command ``seq`` was refused."""
        return bool(self.flags & StatusFlag.REJECTED)


@dataclass(frozen=True)
class HeartbeatFrame:
    """Gripper -> executive, every heartbeat period.

    Attributes:
        node: gripper node id.
        state: :class:`NodeState` value.
        counter: rolling counter 0..255, +1 per heartbeat.
    """

    node: int
    state: int
    counter: int


@dataclass(frozen=True)
class FaultFrame:
    """Gripper -> executive, on each edge of a fault.

    Attributes:
        node: gripper node id.
        code: :class:`FaultCode` value (or a vendor code 7..255).
        active: True when raised, False when cleared.
        detail: code-specific detail (e.g. the current in mA for OVERLOAD).
    """

    node: int
    code: int
    active: bool
    detail: int = 0


Frame = Union[CommandFrame, StatusFrame, HeartbeatFrame, FaultFrame]


@dataclass(frozen=True)
class FrameError:
    """A received frame that is not a valid frame of this protocol.

    Attributes:
        arbitration_id: the identifier received.
        kind: ``foreign_id`` (not one of our identifiers: someone else's traffic),
            ``extended_id``, ``bad_dlc`` or ``bad_value``.
        reason: one line, human readable.
    """

    arbitration_id: int
    kind: str
    reason: str


def arbitration_id(base: int, node: int) -> int:
    """Identifier of function ``base`` (e.g. :data:`STATUS_BASE`) for ``node``."""
    _check_node(node)
    return base + node


def encode(frame: Frame) -> tuple[int, bytes]:
    """Encode one frame.

    Args:
        frame: the frame to send.

    Returns:
        ``(arbitration_id, data)``: 11-bit identifier and payload (DLC = ``len(data)``).

    Raises:
        ProtocolError: a value is out of range, not finite, or of the wrong type.
    """
    if isinstance(frame, CommandFrame):
        _check_node(frame.node)
        _check_u8("command seq", frame.seq)
        try:
            opcode = Opcode(frame.opcode)
        except ValueError:
            raise ProtocolError(f"command opcode {frame.opcode!r} is not an Opcode") from None
        if opcode == Opcode.NONE:
            raise ProtocolError("command opcode NONE cannot be sent")
        width = _to_lsb("command width_m", frame.width_m, WIDTH_LSB_M, MAX_COMMAND_WIDTH_M)
        force = _to_lsb("command force_n", frame.force_n, FORCE_LSB_N, MAX_COMMAND_FORCE_N)
        return COMMAND_BASE + frame.node, _COMMAND.pack(int(opcode), frame.seq, width, force, 0)
    if isinstance(frame, StatusFrame):
        _check_node(frame.node)
        width = _to_lsb("status width_m", frame.width_m, WIDTH_LSB_M, _U16_MAX * WIDTH_LSB_M)
        force = _to_lsb("status force_n", frame.force_n, FORCE_LSB_N, _U16_MAX * FORCE_LSB_N)
        if not (isinstance(frame.flags, int) and 0 <= frame.flags <= _FLAGS_MASK):
            raise ProtocolError(f"status flags {frame.flags!r} outside 0..0x1f")
        _check_u8("status seq", frame.seq)
        _check_u8("status opcode", int(frame.opcode))
        _check_u8("status fault_code", int(frame.fault_code))
        data = _STATUS.pack(width, force, frame.flags, frame.seq, int(frame.opcode), int(frame.fault_code))
        return STATUS_BASE + frame.node, data
    if isinstance(frame, HeartbeatFrame):
        _check_node(frame.node)
        _check_u8("heartbeat state", int(frame.state))
        _check_u8("heartbeat counter", frame.counter)
        return HEARTBEAT_BASE + frame.node, _HEARTBEAT.pack(int(frame.state), frame.counter)
    if isinstance(frame, FaultFrame):
        _check_node(frame.node)
        _check_u8("fault code", int(frame.code))
        if int(frame.code) == 0:
            raise ProtocolError("fault code 0 means no fault and cannot be sent")
        if not (isinstance(frame.detail, int) and 0 <= frame.detail <= _U16_MAX):
            raise ProtocolError(f"fault detail {frame.detail!r} outside 0..65535")
        return FAULT_BASE + frame.node, _FAULT.pack(int(frame.code), 1 if frame.active else 0, frame.detail)
    raise ProtocolError(f"cannot encode {type(frame).__name__}; expected a gripper frame")


def decode(arb_id: int, data: bytes | bytearray, is_extended_id: bool = False) -> Frame | FrameError:
    """Decode one received frame; never raises on wire data.

    Args:
        arb_id: received identifier.
        data: received payload (0..8 bytes; longer payloads are a ``bad_dlc`` error).
        is_extended_id: the frame used a 29-bit identifier (never ours).

    Returns:
        The decoded frame, or a :class:`FrameError` saying why it is not one.
    """
    if is_extended_id:
        return FrameError(arb_id, "extended_id", f"extended identifier 0x{arb_id:x} is not a gripper frame")
    if not (0 <= arb_id <= 0x7FF):
        return FrameError(arb_id, "bad_value", f"identifier 0x{arb_id:x} does not fit 11 bits")
    function, node = arb_id & _FUNCTION_MASK, arb_id & _NODE_MASK
    if node == 0 or function not in (FAULT_BASE, STATUS_BASE, COMMAND_BASE, HEARTBEAT_BASE):
        return FrameError(arb_id, "foreign_id", f"identifier 0x{arb_id:03x} is not a gripper identifier")
    data = bytes(data)
    if function == COMMAND_BASE:
        if len(data) != _COMMAND.size:
            return _bad_dlc(arb_id, "command", len(data), _COMMAND.size)
        op, seq, width, force, reserved = _COMMAND.unpack(data)
        if op == Opcode.NONE or op > max(Opcode):
            return FrameError(arb_id, "bad_value", f"command opcode {op} unknown")
        if reserved != 0:
            return FrameError(arb_id, "bad_value", f"command reserved bytes 0x{reserved:04x} are not 0")
        return CommandFrame(node, Opcode(op), seq, width * WIDTH_LSB_M, force * FORCE_LSB_N)
    if function == STATUS_BASE:
        if len(data) != _STATUS.size:
            return _bad_dlc(arb_id, "status", len(data), _STATUS.size)
        width, force, flags, seq, op, code = _STATUS.unpack(data)
        if flags & ~_FLAGS_MASK:
            return FrameError(arb_id, "bad_value", f"status flags 0x{flags:02x} set reserved bits")
        return StatusFrame(node, width * WIDTH_LSB_M, force * FORCE_LSB_N, flags, seq, op, code)
    if function == HEARTBEAT_BASE:
        if len(data) != _HEARTBEAT.size:
            return _bad_dlc(arb_id, "heartbeat", len(data), _HEARTBEAT.size)
        state, counter = _HEARTBEAT.unpack(data)
        if state > max(NodeState):
            return FrameError(arb_id, "bad_value", f"heartbeat state {state} unknown")
        return HeartbeatFrame(node, state, counter)
    if len(data) != _FAULT.size:
        return _bad_dlc(arb_id, "fault", len(data), _FAULT.size)
    code, active, detail = _FAULT.unpack(data)
    if code == 0 or active > 1:
        return FrameError(arb_id, "bad_value", f"fault code {code} active {active} invalid")
    return FaultFrame(node, code, bool(active), detail)


def _bad_dlc(arb_id: int, what: str, got: int, want: int) -> FrameError:
    return FrameError(arb_id, "bad_dlc", f"{what} frame 0x{arb_id:03x} has DLC {got}, expected {want}")
