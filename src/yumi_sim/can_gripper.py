"""The two simulated servo grippers on a CAN bus served over the socketcand protocol.

A cell component: construct it on the world, call :meth:`CanGripperBridge.tick` every
control period (4 ms) from the thread that owns the world, and :meth:`~CanGripperBridge.close`
at the end. The bus is reachable at ``127.0.0.1:<port>`` by any socketcand client, e.g.
python-can's ``socketcand`` interface (``can.Bus(interface="socketcand", host=..., port=...,
channel="can0")``); the frames are those of ``docs/can_protocol.md``
(:mod:`tube_exec.gripper.codec`).

Threads: one I/O thread owns every socket. :meth:`tick` (the world's thread) only takes the
commands the I/O thread queued and queues frames for it, so the world is never touched from
the network and a slow client never blocks the simulation.

socketcand subset served (ASCII over TCP, as the real daemon):

* server sends ``< hi >`` on connect;
* ``< open CHANNEL >`` -> ``< ok >`` (``< error unknown bus CHANNEL >`` for another name);
* ``< rawmode >`` -> ``< ok >``; afterwards every bus frame is sent as
  ``< frame ID SECONDS.MICROS DATA >`` (ID 3 hex digits standard, 8 extended; DATA hex,
  no spaces) and the client may send ``< send ID DLC B0 B1 ... >``;
* ``< echo >`` -> ``< echo >`` in any mode;
* before rawmode, other commands get ``< error ... >``; in rawmode, malformed commands are
  dropped and counted (an ``< error >`` line would be read as a CAN error frame).

A frame sent by one client reaches the grippers and every other raw client, not its
sender (Linux CAN raw sockets behave so with default options).
"""

from __future__ import annotations

import math
import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from tube_common.errors import StateError, TubeError
from tube_common.plan import Arm
from tube_exec.gripper.codec import (
    MAX_COMMAND_FORCE_N,
    MAX_COMMAND_WIDTH_M,
    CommandFrame,
    FaultCode,
    FaultFrame,
    Frame,
    FrameError,
    HeartbeatFrame,
    NodeState,
    Opcode,
    StatusFlag,
    StatusFrame,
    decode,
    encode,
)
from tube_exec.gripper.config import GripperConfig, GripperTiming, GripThresholds

__all__ = [
    "FingerWorld",
    "SimGripper",
    "SocketcandServer",
    "BridgeStats",
    "CanGripperBridge",
    "parse_send_command",
    "format_frame",
    "make_component",
]

#: Once an object is held, it counts as held until the fingers come within this fraction of
#: ``stall_margin_m`` of their target (hysteresis against jitter of the contact).
HOLD_HYSTERESIS = 0.5
_MAX_LINE = 256  # a socketcand command is far shorter; longer input is garbage
_MAX_OUT_BYTES = 1 << 20  # a client this far behind is disconnected


class FingerWorld(Protocol):
    """The part of ``yumi_sim.world.SimWorld`` the grippers use."""

    def finger_opening_m(self, arm: Arm) -> float:
        """Present opening between the two fingers [m]."""

    def command_fingers(self, arm: Arm, opening_m: float, max_force_n: float) -> None:
        """Drive the fingers towards ``opening_m`` [m] with at most ``max_force_n`` [N]."""

    def finger_contact_force_n(self, arm: Arm) -> float:
        """Present normal force between the fingers and what they touch [N]."""


class SimGripper:
    """Firmware of one servo gripper: commands in, status, heartbeat and fault frames out.

    Pure state machine on a :class:`FingerWorld`; no sockets, no threads.

    Args:
        arm: which gripper.
        node: its CAN node id.
        grip: motion-end and object-detection thresholds.
        timing: status and heartbeat periods, motion timeout.
    """

    def __init__(self, arm: Arm, node: int, grip: GripThresholds, timing: GripperTiming) -> None:
        self.arm = arm
        self.node = node
        self._grip = grip
        self._timing = timing
        self._seq = 0  # last command received
        self._opcode = Opcode.NONE
        self._rejected = False
        self._done = True
        self._motion = Opcode.NONE  # the motion in force
        self._target_m = 0.0
        self._force_limit_n = MAX_COMMAND_FORCE_N
        self._started_s = 0.0
        self._fault = 0
        self._held = False
        self._moving = False
        self._settled_since_s: float | None = None
        self._prev_opening_m: float | None = None
        self._prev_t_s: float | None = None
        self._next_status_s = -math.inf
        self._next_heartbeat_s = -math.inf
        self._heartbeat_counter = 0
        self._last_sent: tuple[int, int, int] | None = None
        self._out: list[Frame] = []

    @property
    def fault_code(self) -> int:
        """Latched fault code, 0 when none."""
        return self._fault

    def accept(self, cmd: CommandFrame, now_s: float, world: FingerWorld) -> None:
        """Take one command (the status answering it goes out on the next :meth:`tick`).

        Args:
            cmd: a decoded command for this node.
            now_s: simulation time [s].
            world: the fingers.
        """
        self._seq, self._opcode = cmd.seq, Opcode(cmd.opcode)
        self._next_status_s = -math.inf  # answer at once
        if cmd.opcode == Opcode.CLEAR_FAULT:
            self._rejected = False
            if self._fault:
                self._out.append(FaultFrame(self.node, self._fault, False))
                self._fault = 0
            self._done = True
            return
        bad_width = cmd.width_m > MAX_COMMAND_WIDTH_M
        bad_force = cmd.opcode in (Opcode.CLOSE, Opcode.GRIP) and not (0.0 < cmd.force_n <= MAX_COMMAND_FORCE_N)
        if self._fault or bad_width or bad_force:
            self._rejected, self._done = True, False
            return
        self._rejected, self._done = False, False
        self._motion, self._started_s, self._settled_since_s = Opcode(cmd.opcode), now_s, None
        self._held = False
        opening = world.finger_opening_m(self.arm)
        if cmd.opcode == Opcode.OPEN:
            self._target_m, self._force_limit_n = cmd.width_m, MAX_COMMAND_FORCE_N
        elif cmd.opcode == Opcode.CLOSE:
            self._target_m, self._force_limit_n = 0.0, cmd.force_n
        elif cmd.opcode == Opcode.GRIP:
            self._target_m = max(0.0, cmd.width_m - self._grip.squeeze_m)
            self._force_limit_n = cmd.force_n
        else:  # STOP
            self._target_m = opening
        world.command_fingers(self.arm, self._target_m, self._force_limit_n)

    def raise_fault(self, code: int, now_s: float, world: FingerWorld, detail: int = 0) -> None:
        """Latch fault ``code``: stop an opening motion where it is (a grip keeps its target
        and force, so that a held tube stays held); refuse motion commands until CLEAR_FAULT."""
        if not (1 <= int(code) <= 0xFF):
            raise TubeError(f"fault code {code!r} outside 1..255")
        if self._fault == int(code):
            return
        self._fault = int(code)
        if self._motion not in (Opcode.CLOSE, Opcode.GRIP):
            # Stop where the fingers are; a grip keeps squeezing so that the tube stays held.
            self._target_m = world.finger_opening_m(self.arm)
            world.command_fingers(self.arm, self._target_m, self._force_limit_n)
        self._out.append(FaultFrame(self.node, self._fault, True, detail))
        self._next_status_s = -math.inf

    def tick(self, now_s: float, world: FingerWorld) -> list[Frame]:
        """Advance to ``now_s`` [s]: judge the motion, return the frames due now."""
        g = self._grip
        opening = world.finger_opening_m(self.arm)
        force = world.finger_contact_force_n(self.arm)
        if self._prev_t_s is not None and now_s > self._prev_t_s:
            speed = abs(opening - self._prev_opening_m) / (now_s - self._prev_t_s)
            self._moving = speed > g.settle_speed_mps
        self._prev_opening_m, self._prev_t_s = opening, now_s
        if self._moving:
            self._settled_since_s = None
        elif self._settled_since_s is None:
            self._settled_since_s = now_s
        gripping = self._motion in (Opcode.CLOSE, Opcode.GRIP)
        if not self._done and not self._rejected and not self._fault:
            # Done: the fingers have been still for settle_time_s since the command (at the
            # target, or stopped by something); judging which is the client's business.
            still_since = None if self._settled_since_s is None else max(self._settled_since_s, self._started_s)
            elapsed = now_s - self._started_s
            if still_since is not None and now_s - still_since >= g.settle_time_s:
                self._done = True
            elif elapsed > self._timing.motion_timeout_s:
                self.raise_fault(FaultCode.MOTION_TIMEOUT, now_s, world, detail=int(min(elapsed, 655.35) * 100))
        if gripping and self._done_motion() and not self._moving and opening >= g.min_object_width_m:
            # Held: stalled outside the target, as a servo gripper knows it (position, not force).
            margin = g.stall_margin_m * (HOLD_HYSTERESIS if self._held else 1.0)
            self._held = opening - self._target_m >= margin
        elif self._moving and self._held and gripping:
            self._held = True  # contact jitter while holding; judged again once still
        else:
            self._held = False
        out, self._out = self._out, []
        flags = (
            (StatusFlag.MOVING if self._moving else 0)
            | (StatusFlag.OBJECT_HELD if self._held else 0)
            | (StatusFlag.FAULT_ACTIVE if self._fault else 0)
            | (StatusFlag.DONE if self._done else 0)
            | (StatusFlag.REJECTED if self._rejected else 0)
        )
        key = (flags, self._seq, self._fault)
        if now_s >= self._next_status_s or key != self._last_sent:
            out.append(
                StatusFrame(
                    self.node,
                    min(max(opening, 0.0), 0.65),
                    min(max(force, 0.0), 655.0),
                    int(flags),
                    self._seq,
                    int(self._opcode),
                    self._fault,
                )
            )
            self._last_sent = key
            self._next_status_s = now_s + self._timing.status_period_s
        if now_s >= self._next_heartbeat_s:
            state = NodeState.FAULT if self._fault else NodeState.OPERATIONAL
            out.append(HeartbeatFrame(self.node, int(state), self._heartbeat_counter))
            self._heartbeat_counter = (self._heartbeat_counter + 1) & 0xFF
            period = self._timing.heartbeat_period_s
            self._next_heartbeat_s = max(self._next_heartbeat_s + period, now_s + 0.5 * period)
        return out

    def _done_motion(self) -> bool:
        # The motion in force has finished (a later rejected command does not undo that).
        return self._done or self._rejected or bool(self._fault)


def format_frame(arb_id: int, data: bytes, is_extended_id: bool, stamp_s: float) -> bytes:
    """One socketcand raw-mode frame line: ``< frame ID SECONDS.MICROS DATA >``."""
    ident = f"{arb_id & 0x1FFFFFFF:08X}" if is_extended_id else f"{arb_id & 0x7FF:03X}"
    secs = int(stamp_s)
    micros = int((stamp_s - secs) * 1e6)
    return f"< frame {ident} {secs}.{micros:06d} {bytes(data).hex().upper()} >".encode("ascii")


def parse_send_command(body: str) -> tuple[int, bytes, bool] | str:
    """Parse the inside of ``< send ID DLC B0 ... >`` (``body`` without ``<``, ``>``).

    Returns:
        ``(arbitration_id, data, is_extended_id)``, or a one-line reason when malformed.
    """
    parts = body.split()
    if len(parts) < 3 or parts[0] != "send":
        return "not a send command"
    ident, dlc_s, byte_s = parts[1], parts[2], parts[3:]
    try:
        arb_id = int(ident, 16)
        dlc = int(dlc_s, 16)
        data = bytes(int(b, 16) for b in byte_s)
    except ValueError:
        return f"non-hex field in {body!r}"
    extended = len(ident) == 8
    if not extended and len(ident) > 3:
        return f"identifier {ident!r} is neither 3 nor 8 hex digits"
    if arb_id > (0x1FFFFFFF if extended else 0x7FF):
        return f"identifier {ident!r} out of range"
    if not (0 <= dlc <= 8) or dlc != len(data):
        return f"DLC {dlc_s!r} does not match {len(data)} data bytes"
    return arb_id, data, extended


@dataclass
class _Client:
    sock: socket.socket
    inbuf: bytearray
    out: bytearray
    mode: str  # "nobus", "bcm", "raw"
    raw_at_s: float = math.inf  # monotonic time of the rawmode < ok >


class SocketcandServer:
    """A socketcand-protocol TCP server for one virtual CAN bus (raw mode only).

    Args:
        host: address to bind (keep 127.0.0.1).
        port: TCP port; 0 picks a free one (see :attr:`port`).
        channel: the bus name clients must open.
        handshake_holdoff_s: frames are not sent to a client during this time after its
            rawmode ``< ok >``, so that a client reading its handshake replies with one
            ``recv`` (python-can does) sees ``< ok >`` alone [s].
        max_clients: further connections are closed at once.
    """

    def __init__(self, host: str, port: int, channel: str, handshake_holdoff_s: float, max_clients: int) -> None:
        self._channel = channel
        self._holdoff_s = handshake_holdoff_s
        self._max_clients = max_clients
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as exc:
            self._listener.close()
            raise StateError(f"socketcand server: cannot bind {host}:{port}: {exc.strerror}") from None
        self._listener.listen(max_clients)
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self.host = host
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listener, selectors.EVENT_READ, None)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._clients: dict[socket.socket, _Client] = {}
        self._outgoing: deque[bytes] = deque()
        self._received: deque[tuple[int, bytes, bool]] = deque()
        self._closing = False
        #: Malformed lines received (dropped), frames received from clients, frames sent out.
        self.rx_malformed = 0
        self.rx_frames = 0
        self.tx_frames = 0
        self._thread = threading.Thread(target=self._run, name="socketcand-server", daemon=True)
        self._thread.start()

    @property
    def n_raw_clients(self) -> int:
        """Clients in raw mode now."""
        return sum(1 for c in list(self._clients.values()) if c.mode == "raw")

    def broadcast(self, arb_id: int, data: bytes, is_extended_id: bool = False) -> None:
        """Put one frame on the bus (to every raw client); never blocks on the network."""
        if self._closing:
            return
        self._outgoing.append(format_frame(arb_id, data, is_extended_id, time.time()))
        self._wake()

    def take_received(self) -> list[tuple[int, bytes, bool]]:
        """Frames sent by clients since the last call: ``(arbitration_id, data, is_extended_id)``."""
        out = []
        while self._received:
            out.append(self._received.popleft())
        return out

    def close(self) -> None:
        """Stop the I/O thread and close every socket."""
        if self._closing:
            return
        self._closing = True
        self._wake()
        self._thread.join(timeout=5.0)
        for c in list(self._clients.values()):
            c.sock.close()
        self._clients.clear()
        self._sel.close()
        self._listener.close()
        self._wake_r.close()
        self._wake_w.close()

    # ---------------------------------------------------------------- I/O thread
    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass  # already awake, or closing

    def _run(self) -> None:
        while not self._closing:
            for key, mask in self._sel.select(timeout=0.1):
                sock = key.fileobj
                if sock is self._listener:
                    self._accept()
                elif sock is self._wake_r:
                    try:
                        while self._wake_r.recv(4096):
                            pass
                    except (BlockingIOError, OSError):
                        pass
                else:
                    client = self._clients.get(sock)  # type: ignore[arg-type]
                    if client is None:
                        continue
                    if mask & selectors.EVENT_READ:
                        self._read(client)
                    if mask & selectors.EVENT_WRITE and sock in self._clients:
                        self._flush(client)
            self._distribute()

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except (BlockingIOError, OSError):
            return
        if len(self._clients) >= self._max_clients:
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, bytearray(), bytearray(), "nobus")
        self._clients[sock] = client
        self._sel.register(sock, selectors.EVENT_READ, None)
        self._send(client, b"< hi >")

    def _drop(self, client: _Client) -> None:
        self._clients.pop(client.sock, None)
        try:
            self._sel.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()

    def _read(self, client: _Client) -> None:
        try:
            chunk = client.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(client)
            return
        if not chunk:
            self._drop(client)
            return
        client.inbuf += chunk
        while client.sock in self._clients:
            start = client.inbuf.find(b"<")
            if start < 0:
                if client.inbuf:
                    self.rx_malformed += 1
                client.inbuf.clear()
                return
            end = client.inbuf.find(b">", start)
            if end < 0:
                if len(client.inbuf) - start > _MAX_LINE:
                    self.rx_malformed += 1
                    client.inbuf.clear()
                elif start:
                    self.rx_malformed += 1
                    del client.inbuf[:start]
                return
            if start:
                self.rx_malformed += 1
            line = bytes(client.inbuf[start + 1 : end])
            del client.inbuf[: end + 1]
            self._command(client, line)

    def _command(self, client: _Client, line: bytes) -> None:
        try:
            body = line.decode("ascii").strip()
        except UnicodeDecodeError:
            self.rx_malformed += 1
            return
        words = body.split()
        verb = words[0] if words else ""
        if verb == "echo":
            self._send(client, b"< echo >")
        elif client.mode == "raw":
            parsed = parse_send_command(body)
            if isinstance(parsed, str):
                self.rx_malformed += 1
                return
            self.rx_frames += 1
            self._received.append(parsed)
            frame = format_frame(parsed[0], parsed[1], parsed[2], time.time())
            for other in list(self._clients.values()):
                if other is not client:
                    self._queue_frame(other, frame, time.monotonic())
        elif client.mode == "nobus":
            if verb == "open" and len(words) == 2:
                if words[1] == self._channel:
                    client.mode = "bcm"
                    self._send(client, b"< ok >")
                else:
                    self._send(client, f"< error unknown bus {words[1][:32]} >".encode("ascii", "replace"))
            else:
                self._send(client, b"< error open a bus first >")
        elif verb == "rawmode" and len(words) == 1:
            client.mode = "raw"
            client.raw_at_s = time.monotonic()
            self._send(client, b"< ok >")
        else:
            self._send(client, b"< error only rawmode is served >")

    def _queue_frame(self, client: _Client, frame: bytes, now_s: float) -> None:
        if client.mode == "raw" and now_s - client.raw_at_s >= self._holdoff_s:
            self._send(client, frame)

    def _send(self, client: _Client, data: bytes) -> None:
        client.out += data
        if len(client.out) > _MAX_OUT_BYTES:
            self._drop(client)
            return
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        if client.out:
            try:
                n = client.sock.send(client.out)
                del client.out[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._drop(client)
                return
        try:
            self._sel.modify(
                client.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if client.out else 0), None
            )
        except (KeyError, ValueError):
            pass

    def _distribute(self) -> None:
        now_s = time.monotonic()
        while self._outgoing:
            frame = self._outgoing.popleft()
            self.tx_frames += 1
            for client in list(self._clients.values()):
                self._queue_frame(client, frame, now_s)


@dataclass(frozen=True)
class BridgeStats:
    """Counters of a :class:`CanGripperBridge`.

    Attributes:
        rx_commands: commands accepted by a gripper.
        rx_errors: received frames with one of our identifiers that did not decode.
        rx_foreign: received frames that were not ours (other identifiers or not commands).
        rx_malformed: socketcand lines that were not valid commands.
        tx_frames: frames put on the bus.
        dropped_silenced: frames not sent (and commands ignored) because the node was silenced,
            or frames not sent because it was muted (:meth:`CanGripperBridge.mute_from_next`).
    """

    rx_commands: int
    rx_errors: int
    rx_foreign: int
    rx_malformed: int
    tx_frames: int
    dropped_silenced: int


class CanGripperBridge:
    """The two simulated grippers on one CAN bus, served over socketcand on ``host:port``.

    Args:
        world: the fingers (``yumi_sim.world.SimWorld``).
        config: ``config/gripper.yaml``.
        host: bind address (default ``config.bus.host``, keep 127.0.0.1).
        port: TCP port (default ``config.bus.port``; 0 picks a free one, see :attr:`port`).

    Raises:
        StateError: the port cannot be bound.
    """

    def __init__(self, world: FingerWorld, config: GripperConfig, *, host: str | None = None, port: int | None = None) -> None:
        self._world = world
        self._config = config
        self._server = SocketcandServer(
            host if host is not None else config.bus.host,
            port if port is not None else config.bus.port,
            config.bus.channel,
            config.handshake_holdoff_s,
            config.max_clients,
        )
        self._grippers = {arm: SimGripper(arm, config.node(arm), config.grip, config.timing) for arm in Arm}
        self._by_node = {g.node: g for g in self._grippers.values()}
        self._lock = threading.Lock()
        self._pending_silence: list[tuple[Arm, float | None]] = []
        self._pending_faults: list[tuple[Arm, int, int]] = []
        self._silenced_until_s = {arm: -math.inf for arm in Arm}
        self._pending_mutes: list[tuple[frozenset[Arm], int, float]] = []
        self._mute_on: list[tuple[frozenset[Arm], int, float]] = []  # armed: (arms, opcode, duration [s])
        self._muted_until_s = {arm: -math.inf for arm in Arm}
        self._now_s = 0.0
        self._rx_commands = self._rx_errors = self._rx_foreign = self._tx = self._dropped = 0
        self._closed = False

    @property
    def port(self) -> int:
        """The TCP port the socketcand server listens on."""
        return self._server.port

    @property
    def host(self) -> str:
        """The address the socketcand server listens on."""
        return self._server.host

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def stats(self) -> BridgeStats:
        """Counters since construction."""
        return BridgeStats(
            self._rx_commands, self._rx_errors, self._rx_foreign, self._server.rx_malformed, self._tx, self._dropped
        )

    def fault_code(self, arm: Arm) -> int:
        """Latched fault code of ``arm``'s gripper (0 when none)."""
        return self._grippers[arm].fault_code

    def silence(self, duration_s: float | None, arm: Arm | None = None) -> None:
        """Make a gripper node (or both) fall silent: no frames at all, commands ignored.

        Args:
            duration_s: how long from the next tick [s of simulation time]; ``None`` until
                called again with 0; 0 ends a silence.
            arm: one gripper, or both when None.
        """
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise TubeError(f"silence duration {duration_s!r} s is not a finite number >= 0")
        with self._lock:
            for a in [arm] if arm is not None else list(Arm):
                self._pending_silence.append((a, duration_s))

    def mute_from_next(self, opcode: int, duration_s: float, arm: Arm | None = None) -> None:
        """From the next command ``opcode`` that ``arm``'s gripper (None: whichever of the two
        gets one first) accepts on, that gripper's frames are lost for ``duration_s`` [s of
        simulation time] while it still obeys: the command is carried out, but its
        acknowledgement, status and heartbeats never reach the bus (a transmitter or gateway that
        drops frames). One command per call."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise TubeError(f"mute duration {duration_s!r} s is not a finite number >= 0")
        arms = frozenset(Arm) if arm is None else frozenset({arm})
        with self._lock:
            self._pending_mutes.append((arms, int(opcode), float(duration_s)))

    def inject_fault(self, code: int, arm: Arm | None = None, detail: int = 0) -> None:
        """Latch fault ``code`` (1..255, see :class:`~tube_exec.gripper.codec.FaultCode`) on
        one gripper (or both) at the next tick: it sends a fault frame, holds its opening and
        refuses motion until a CLEAR_FAULT command."""
        if isinstance(code, bool) or not isinstance(code, int) or not (1 <= code <= 0xFF):
            raise TubeError(f"fault code {code!r} outside 1..255")
        with self._lock:
            for a in [arm] if arm is not None else list(Arm):
                self._pending_faults.append((a, int(code), int(detail)))

    def tick(self, sim_time_s: float) -> None:
        """One control period: apply received commands, send due frames. Never blocks on I/O.

        Args:
            sim_time_s: simulation time [s], non-decreasing.
        """
        if self._closed:
            raise StateError("CAN gripper bridge is closed")
        now = self._now_s = float(sim_time_s)
        with self._lock:
            silences, self._pending_silence = self._pending_silence, []
            faults, self._pending_faults = self._pending_faults, []
            mutes, self._pending_mutes = self._pending_mutes, []
        self._mute_on += mutes
        for arm, duration in silences:
            self._silenced_until_s[arm] = math.inf if duration is None else now + duration
        for arm, code, detail in faults:
            self._grippers[arm].raise_fault(code, now, self._world, detail)
        for arb_id, data, ext in self._server.take_received():
            frame = decode(arb_id, data, ext)
            if isinstance(frame, FrameError):
                if frame.kind == "foreign_id" or frame.kind == "extended_id":
                    self._rx_foreign += 1
                else:
                    self._rx_errors += 1
                continue
            gripper = self._by_node.get(frame.node)
            if not isinstance(frame, CommandFrame) or gripper is None:
                self._rx_foreign += 1
                continue
            if now < self._silenced_until_s[gripper.arm]:
                self._dropped += 1
                continue
            self._rx_commands += 1
            gripper.accept(frame, now, self._world)
            for k, (arms, opcode, duration) in enumerate(self._mute_on):
                if gripper.arm in arms and int(frame.opcode) == opcode:
                    del self._mute_on[k]
                    self._muted_until_s[gripper.arm] = now + duration
                    break
        for arm, gripper in self._grippers.items():
            frames = gripper.tick(now, self._world)
            if now < self._silenced_until_s[arm] or now < self._muted_until_s[arm]:
                self._dropped += len(frames)
                continue
            for f in frames:
                arb_id, data = encode(f)
                self._server.broadcast(arb_id, data)
                self._tx += 1

    def close(self) -> None:
        """Stop serving; idempotent."""
        if not self._closed:
            self._closed = True
            self._server.close()


def make_component(world: FingerWorld) -> CanGripperBridge:
    """Component factory for ``config/sim.yaml`` (``yumi_sim.can_gripper:make_component``):
    the bridge on ``world``, configured and bound as ``config/gripper.yaml`` says.

    Raises:
        ConfigError: ``gripper.yaml`` is invalid.
        StateError: its host/port cannot be bound.
    """
    from tube_exec.gripper.config import load_gripper_config

    return CanGripperBridge(world, load_gripper_config())
