"""Executive side of one servo gripper over CAN (python-can), with a heartbeat watchdog.

``CanGripper(config, arm)`` opens its own connection to the bus named in
``config/gripper.yaml`` (socketcand to the simulator by default, socketcan on hardware);
both arms' grippers share the one bus. A background thread receives every frame, keeps the
latest status, and runs the watchdog; the calling thread sends a command and waits on a
condition variable with a deadline, so no call blocks longer than its timeout.

Expected failures (no object, timeout, fault, heartbeat lost) come back as a
:class:`GripperResult` with a named :class:`GripperOutcome`. Misuse (values out of range,
a call after :meth:`CanGripper.shutdown`) raises from :mod:`tube_common.errors`.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time
from dataclasses import dataclass
from enum import Enum
from typing import Callable

import can

from tube_common.errors import ProtocolError, StateError
from tube_common.plan import Arm
from tube_exec.gripper.codec import (
    CommandFrame,
    FaultCode,
    FaultFrame,
    FrameError,
    HeartbeatFrame,
    Opcode,
    StatusFrame,
    decode,
    encode,
)
from tube_exec.gripper.config import BusConfig, GripperConfig

__all__ = [
    "FAULT_HEARTBEAT",
    "FAULT_DEVICE",
    "FAULT_OBJECT_LOST",
    "GripperOutcome",
    "GripperResult",
    "GripperStatus",
    "GripperFault",
    "GripperCounters",
    "CanGripper",
    "open_bus",
]

#: Fault names (as in ``msg/Fault.msg``).
FAULT_HEARTBEAT = "gripper_heartbeat"
FAULT_DEVICE = "gripper_fault"
FAULT_OBJECT_LOST = "object_lost"

_POLL_S = 0.02  # receive-thread wake-up period [s]: bounds the watchdog's reaction delay
#: A command is lost (``TIMEOUT``) only once this many status frames were read after its acknowledgement
#: deadline and none echoed its sequence number; with fewer the link is stalled and the wait goes on
#: (each command is echoed by the first status the gripper sends after accepting it). Frames read
#: before the deadline do not count: a receive thread that lags reads statuses sent before the
#: gripper saw the command.
_LOST_AFTER_STATUSES = 3
_HANDSHAKE_ATTEMPTS = 3


class GripperOutcome(str, Enum):
    """How a gripper command ended."""

    OK = "ok"  #: open: at the width; grip: holding an object of the expected width; close: done
    NO_OBJECT = "no_object"  #: grip: the fingers closed without finding an object
    UNEXPECTED_WIDTH = "unexpected_width"  #: grip: holding something, but not of the expected width
    BLOCKED = "blocked"  #: open: the fingers stopped short of the width
    REJECTED = "rejected"  #: the gripper refused the command
    TIMEOUT = "gripper_timeout"  #: no acknowledgement, or not done, in time
    FAULT = "gripper_fault"  #: the gripper reported (or has latched) a fault
    HEARTBEAT = "gripper_heartbeat"  #: the gripper's heartbeat is missing
    BUS_ERROR = "gripper_bus"  #: the frame could not be sent


@dataclass(frozen=True)
class GripperResult:
    """Result of one command.

    Attributes:
        outcome: how it ended.
        arm: whose gripper.
        object_held: the gripper reported an object between the fingers at the end.
        width_m: opening at the end [m] (nan when no status was received).
        force_n: grip force at the end [N] (nan when no status was received).
        fault_code: latched device fault code, 0 when none.
        elapsed_s: from the call to the result [s].
        ack_s: from sending the command to the status that acknowledged it [s] (nan if none).
        reason: one line for the log, naming the problem when not ``ok``.
    """

    outcome: GripperOutcome
    arm: Arm
    object_held: bool
    width_m: float
    force_n: float
    fault_code: int
    elapsed_s: float
    ack_s: float
    reason: str

    @property
    def ok(self) -> bool:
        """True when the command did what was asked."""
        return self.outcome == GripperOutcome.OK


@dataclass(frozen=True)
class GripperStatus:
    """Latest known state of one gripper.

    Attributes:
        arm: whose gripper.
        width_m: opening between the fingers [m] (nan before the first status).
        force_n: grip force [N] (nan before the first status).
        object_held: an object is held.
        moving: the fingers are moving.
        stamp_s: ``time.monotonic()`` when that status arrived [s] (nan before the first).
        heartbeat_age_s: time since the last heartbeat (since connecting, before the first) [s].
        fault: latched fault name (``gripper_heartbeat`` or ``gripper_fault``), None when none.
        fault_code: device fault code (0 none; for ``gripper_heartbeat`` 0).
        object_lost: an object held after a grip was lost since (cleared by the next command).
    """

    arm: Arm
    width_m: float
    force_n: float
    object_held: bool
    moving: bool
    stamp_s: float
    heartbeat_age_s: float
    fault: str | None
    fault_code: int
    object_lost: bool


@dataclass(frozen=True)
class GripperFault:
    """One fault edge, as given to the ``on_fault`` callback.

    Attributes:
        name: ``gripper_heartbeat``, ``gripper_fault`` or ``object_lost``.
        arm: whose gripper.
        code: device fault code (0 when not a device fault).
        cause: one line, human readable.
        stamp_s: ``time.monotonic()`` of the detection [s].
    """

    name: str
    arm: Arm
    code: int
    cause: str
    stamp_s: float


@dataclass(frozen=True)
class GripperCounters:
    """Receive statistics.

    Attributes:
        frames: frames of this gripper decoded.
        errors: frames with this protocol's identifiers that did not decode.
        foreign: frames of other nodes or protocols (ignored).
        heartbeat_gaps: heartbeats missed, judged from the rolling counter.
        bus_errors: receive or send errors of the bus.
    """

    frames: int
    errors: int
    foreign: int
    heartbeat_gaps: int
    bus_errors: int


def _fault_label(code: int) -> str:
    try:
        return FaultCode(code).name
    except ValueError:
        return f"vendor code {code}"


def open_bus(bus: BusConfig) -> can.BusABC:
    """Open the configured python-can bus.

    Raises:
        ProtocolError: the bus cannot be reached or opened (one line naming where).
    """
    if bus.interface == "socketcand":
        # python-can retries a refused connection for 10 s; find out quickly first.
        try:
            with socket.create_connection((bus.host, bus.port), timeout=bus.connect_timeout_s):
                pass
        except OSError as exc:
            raise ProtocolError(
                f"gripper bus: cannot reach socketcand at {bus.host}:{bus.port}: {exc.strerror or exc}"
            ) from None
        last: Exception | None = None
        for _ in range(_HANDSHAKE_ATTEMPTS):
            try:
                return can.Bus(interface="socketcand", channel=bus.channel, host=bus.host, port=bus.port, tcp_tune=True)
            except (can.CanError, OSError) as exc:
                # python-can reads each handshake reply with one recv(); on a starved machine a
                # frame can arrive in the same read as "< ok >": try again on a new connection.
                last = exc
                if "unknown bus" in str(exc):
                    break
        raise ProtocolError(f"gripper bus: socketcand at {bus.host}:{bus.port} refused {bus.channel}: {last}") from None
    try:
        return can.Bus(interface="socketcan", channel=bus.channel)
    except (can.CanError, OSError) as exc:
        raise ProtocolError(f"gripper bus: cannot open socketcan {bus.channel}: {exc}") from None


class CanGripper:
    """One arm's servo gripper over CAN.

    Args:
        config: ``config/gripper.yaml`` (:func:`~tube_exec.gripper.config.load_gripper_config`).
        arm: whose gripper.
        on_fault: called from the receive thread on each fault edge (heartbeat lost, device
            fault, object lost); must return quickly and must not call back into this object's
            blocking methods.

    Raises:
        ProtocolError: the bus cannot be reached.
    """

    def __init__(
        self,
        config: GripperConfig,
        arm: Arm,
        *,
        on_fault: Callable[[GripperFault], None] | None = None,
    ) -> None:
        self.arm = arm
        self._config = config
        self._node = config.node(arm)
        self._on_fault = on_fault
        self._bus = open_bus(config.bus)
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        now = time.monotonic()
        self._status: StatusFrame | None = None
        self._status_stamp_s = math.nan
        self._status_frames = 0  # status frames received (a command counts those after its ack deadline)
        self._heartbeat_stamp_s = now  # the watchdog counts from connecting
        self._heartbeat_seen = False
        self._heartbeat_counter: int | None = None
        self._heartbeat_lost = False
        self._fault: str | None = None
        self._fault_code = 0
        self._fault_gen = 0
        self._holding = False
        self._object_lost = False
        self._seq = 0
        self._frames = self._errors = self._foreign = self._gaps = self._bus_errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive_loop, name=f"can-gripper-{arm.value}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ commands
    def open(self, width_m: float) -> GripperResult:
        """Open (or close) the fingers to ``width_m`` [m], 0..0.05, and wait until done."""
        return self._command(Opcode.OPEN, width_m, 0.0)

    def grip(self, width_m: float, force_n: float) -> GripperResult:
        """Close on an object expected ``width_m`` wide [m] with ``force_n`` [N] (0 < f <= 20).

        ``ok`` means an object is held and the fingers stopped within the configured
        tolerance of ``width_m``; ``no_object`` that they closed on nothing.
        """
        if not (isinstance(force_n, (int, float)) and force_n > 0.0):
            raise ProtocolError(f"grip force {force_n!r} N must be above 0")
        return self._command(Opcode.GRIP, width_m, force_n)

    def close_fingers(self, force_n: float) -> GripperResult:
        """Close fully, limited to ``force_n`` [N] (0 < f <= 20); ``object_held`` tells what stopped them."""
        if not (isinstance(force_n, (int, float)) and force_n > 0.0):
            raise ProtocolError(f"close force {force_n!r} N must be above 0")
        return self._command(Opcode.CLOSE, 0.0, force_n)

    def stop(self) -> GripperResult:
        """Hold the present opening."""
        return self._command(Opcode.STOP, 0.0, 0.0)

    def clear_fault(self) -> GripperResult:
        """Explicit recovery: clear the device's fault and this client's latched fault.

        Returns ``gripper_heartbeat`` while the heartbeat is still missing.
        """
        return self._command(Opcode.CLEAR_FAULT, 0.0, 0.0)

    # ------------------------------------------------------------------ state
    def status(self) -> GripperStatus:
        """The latest known state (never blocks on the bus)."""
        with self._cond:
            return self._snapshot(time.monotonic())

    def counters(self) -> GripperCounters:
        """Receive statistics since construction."""
        with self._cond:
            return GripperCounters(self._frames, self._errors, self._foreign, self._gaps, self._bus_errors)

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until a heartbeat and a status have arrived; False after ``timeout_s`` [s]."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not (self._heartbeat_seen and self._status is not None):
                left = deadline - time.monotonic()
                if left <= 0.0 or self._stop.is_set():
                    return False
                self._cond.wait(left)
            return True

    def shutdown(self) -> None:
        """Stop the receive thread and close the bus; idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self._bus.shutdown()
        except (can.CanError, OSError):
            pass
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> "CanGripper":
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ internals
    def _snapshot(self, now_s: float) -> GripperStatus:
        st = self._status
        return GripperStatus(
            arm=self.arm,
            width_m=st.width_m if st else math.nan,
            force_n=st.force_n if st else math.nan,
            object_held=st.object_held if st else False,
            moving=st.moving if st else False,
            stamp_s=self._status_stamp_s,
            heartbeat_age_s=now_s - self._heartbeat_stamp_s,
            fault=self._fault,
            fault_code=self._fault_code,
            object_lost=self._object_lost,
        )

    def _result(self, outcome: GripperOutcome, t0: float, reason: str, ack_s: float = math.nan) -> GripperResult:
        st = self._status
        return GripperResult(
            outcome=outcome,
            arm=self.arm,
            object_held=st.object_held if st else False,
            width_m=st.width_m if st else math.nan,
            force_n=st.force_n if st else math.nan,
            fault_code=self._fault_code,
            elapsed_s=time.monotonic() - t0,
            ack_s=ack_s,
            reason=reason,
        )

    def _fault_result(self, t0: float, ack_s: float = math.nan) -> GripperResult:
        if self._fault == FAULT_HEARTBEAT:
            return self._result(GripperOutcome.HEARTBEAT, t0, f"{self.arm.value} gripper: heartbeat missing", ack_s)
        return self._result(
            GripperOutcome.FAULT, t0, f"{self.arm.value} gripper: fault {_fault_label(self._fault_code)}", ack_s
        )

    def _command(self, opcode: Opcode, width_m: float, force_n: float) -> GripperResult:
        if self._stop.is_set():
            raise StateError(f"{self.arm.value} gripper: used after shutdown")
        t0 = time.monotonic()
        with self._cond:
            self._seq = self._seq % 255 + 1  # 1..255; 0 means "none yet" in status
            seq = self._seq
            # Raises ProtocolError for out-of-range values, before anything changes.
            arb_id, data = encode(CommandFrame(self._node, opcode, seq, width_m, force_n))
            if opcode == Opcode.CLEAR_FAULT:
                if self._fault == FAULT_HEARTBEAT:
                    if t0 - self._heartbeat_stamp_s > self._config.timing.heartbeat_timeout_s:
                        return self._fault_result(t0)
                    self._fault = None
            elif self._fault is not None:
                result = self._fault_result(t0)
                return dataclasses.replace(result, reason=result.reason + "; call clear_fault() first")
            self._holding = False
            self._object_lost = False
            fault_gen = self._fault_gen
        msg = can.Message(arbitration_id=arb_id, data=data, is_extended_id=False)
        t_send = time.monotonic()
        try:
            with self._send_lock:
                self._bus.send(msg)
        except (can.CanError, OSError) as exc:
            with self._cond:
                self._bus_errors += 1
                return self._result(GripperOutcome.BUS_ERROR, t0, f"{self.arm.value} gripper: send failed: {exc}")
        timing = self._config.timing
        ack_deadline = t_send + timing.ack_timeout_s
        done_deadline = t_send + timing.command_timeout_s
        ack_s = math.nan
        counted_from: int | None = None  # status frames read when the ack deadline passed
        with self._cond:
            while True:
                if self._fault_gen != fault_gen and self._fault is not None:
                    return self._fault_result(t0, ack_s)
                st = self._status
                if st is not None and self._status_stamp_s >= t_send and st.seq == seq:
                    if math.isnan(ack_s):
                        ack_s = self._status_stamp_s - t_send
                    if st.rejected:
                        return self._result(
                            GripperOutcome.REJECTED, t0, f"{self.arm.value} gripper refused {opcode.name.lower()}", ack_s
                        )
                    if st.done:
                        return self._judge(opcode, width_m, st, t0, ack_s)
                if self._stop.is_set():
                    raise StateError(f"{self.arm.value} gripper: shut down while waiting")
                now = time.monotonic()
                acked = not math.isnan(ack_s)
                if not acked and now >= ack_deadline:
                    if counted_from is None:
                        counted_from = self._status_frames
                    unanswered = self._status_frames - counted_from
                    if unanswered < _LOST_AFTER_STATUSES and now < done_deadline:
                        # Too few status frames since the deadline to call the command lost: the link
                        # (or this process's receive thread) stalls, as a loaded 2-core machine does for
                        # 0.4-0.5 s at times. Wait on: the acknowledgement comes with the next status
                        # frames, or the heartbeat watchdog's fault ends the wait, or the command's deadline.
                        ack_deadline = min(done_deadline, now + timing.status_period_s)
                        continue
                    return self._result(
                        GripperOutcome.TIMEOUT,
                        t0,
                        f"{self.arm.value} gripper: {opcode.name.lower()} not acknowledged within "
                        f"{now - t_send:.2f} s ({unanswered} status frames after {timing.ack_timeout_s} s, none echoing it)",
                    )
                if now >= done_deadline:
                    return self._result(
                        GripperOutcome.TIMEOUT,
                        t0,
                        f"{self.arm.value} gripper: {opcode.name.lower()} not done within {timing.command_timeout_s} s",
                        ack_s,
                    )
                self._cond.wait((done_deadline if acked else ack_deadline) - now)

    def _judge(self, opcode: Opcode, width_m: float, st: StatusFrame, t0: float, ack_s: float) -> GripperResult:
        g = self._config.grip
        name = self.arm.value
        if opcode == Opcode.OPEN:
            if abs(st.width_m - width_m) <= g.width_tolerance_m:
                return self._result(GripperOutcome.OK, t0, f"{name} gripper open at {st.width_m * 1e3:.2f} mm", ack_s)
            return self._result(
                GripperOutcome.BLOCKED,
                t0,
                f"{name} gripper stopped at {st.width_m * 1e3:.2f} mm, asked {width_m * 1e3:.2f} mm",
                ack_s,
            )
        if opcode == Opcode.GRIP:
            if not st.object_held:
                return self._result(
                    GripperOutcome.NO_OBJECT,
                    t0,
                    f"{name} gripper closed to {st.width_m * 1e3:.2f} mm without an object "
                    f"(expected {width_m * 1e3:.2f} mm)",
                    ack_s,
                )
            if abs(st.width_m - width_m) > g.object_width_tolerance_m:
                return self._result(
                    GripperOutcome.UNEXPECTED_WIDTH,
                    t0,
                    f"{name} gripper holds an object {st.width_m * 1e3:.2f} mm wide, expected {width_m * 1e3:.2f} mm",
                    ack_s,
                )
            self._holding = True
            return self._result(
                GripperOutcome.OK,
                t0,
                f"{name} gripper holds an object at {st.width_m * 1e3:.2f} mm, {st.force_n:.1f} N",
                ack_s,
            )
        if opcode == Opcode.CLOSE:
            self._holding = st.object_held
        if opcode == Opcode.CLEAR_FAULT:
            if st.fault_active:
                return self._fault_result(t0, ack_s)
            self._fault, self._fault_code = None, 0
        return self._result(GripperOutcome.OK, t0, f"{name} gripper {opcode.name.lower()} done", ack_s)

    # ------------------------------------------------------------------ receive thread
    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                msg = self._bus.recv(timeout=_POLL_S)
            except (can.CanError, OSError, ValueError):
                msg = None
                with self._cond:
                    self._bus_errors += 1
            now = time.monotonic()
            events: list[GripperFault] = []
            with self._cond:
                if msg is not None:
                    self._handle(msg, now, events)
                lost = now - self._heartbeat_stamp_s > self._config.timing.heartbeat_timeout_s
                if lost and not self._heartbeat_lost:  # edge: latch once per loss
                    self._latch(FAULT_HEARTBEAT, 0, f"no heartbeat for {now - self._heartbeat_stamp_s:.3f} s", now, events)
                self._heartbeat_lost = lost
                if msg is not None or events:
                    self._cond.notify_all()
            for ev in events:
                if self._on_fault is not None:
                    try:
                        self._on_fault(ev)
                    except Exception:  # a callback's bug must not kill the watchdog
                        pass
            if msg is None and time.monotonic() - t0 < 0.5 * _POLL_S:
                # A closed connection makes recv return at once: do not spin.
                self._stop.wait(_POLL_S)

    def _latch(self, name: str, code: int, cause: str, now: float, events: list[GripperFault]) -> None:
        self._fault, self._fault_code = name, code
        self._fault_gen += 1
        events.append(GripperFault(name, self.arm, code, f"{self.arm.value} gripper: {cause}", now))

    def _handle(self, msg: can.Message, now: float, events: list[GripperFault]) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            self._foreign += 1
            return
        frame = decode(msg.arbitration_id, msg.data, msg.is_extended_id)
        if isinstance(frame, FrameError):
            if frame.kind in ("foreign_id", "extended_id"):
                self._foreign += 1
            else:
                self._errors += 1
            return
        if frame.node != self._node or isinstance(frame, CommandFrame):
            self._foreign += 1
            return
        self._frames += 1
        if isinstance(frame, HeartbeatFrame):
            if self._heartbeat_counter is not None:
                self._gaps += (frame.counter - self._heartbeat_counter - 1) & 0xFF
            self._heartbeat_counter = frame.counter
            self._heartbeat_stamp_s = now
            self._heartbeat_seen = True
        elif isinstance(frame, StatusFrame):
            was_held = self._status.object_held if self._status is not None else False
            self._status, self._status_stamp_s = frame, now
            self._status_frames += 1
            if frame.fault_active and self._fault is None:
                # The fault frame may have been lost: the status byte carries the code too.
                self._latch(FAULT_DEVICE, frame.fault_code, f"fault {_fault_label(frame.fault_code)}", now, events)
            if self._holding and was_held and not frame.object_held:
                self._holding = False
                self._object_lost = True
                events.append(
                    GripperFault(
                        FAULT_OBJECT_LOST,
                        self.arm,
                        0,
                        f"{self.arm.value} gripper: object lost at {frame.width_m * 1e3:.2f} mm, {frame.force_n:.2f} N",
                        now,
                    )
                )
        elif isinstance(frame, FaultFrame) and frame.active and (self._fault is None or self._fault_code != frame.code):
            self._latch(FAULT_DEVICE, frame.code, f"fault {_fault_label(frame.code)} (detail {frame.detail})", now, events)
