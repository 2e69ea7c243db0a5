"""The sensor side of EGM for one arm: a UDP endpoint that answers every EgmRobot (ROS-free).

The executive plays ABB's "sensor": the controller starts the session and sends ``EgmRobot``
every cycle to this endpoint; :meth:`EgmChannel.receive` takes the newest datagram into a
preallocated :class:`~tube_exec.egm.codec.RobotCodec`, and :meth:`EgmChannel.reply` answers it
with one ``EgmSensor`` to the address it came from. Non-blocking; the loop waits with
``select`` on :meth:`fileno`.
"""

from __future__ import annotations

import socket
import sys

import numpy as np

from tube_common.errors import ProtocolError
from tube_common.plan import Arm
from tube_exec.egm.codec import RobotCodec, SensorCodec

__all__ = ["EgmChannel"]

#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; Python's socket module does not always define it).
_LINUX_SO_TIMESTAMPNS = 35


class EgmChannel:
    """One arm's EGM endpoint.

    Args:
        arm: which arm.
        bind_addr: ``(host, port)`` to listen on (port 0: any free port; see :attr:`address`).
        controller_host: accept EgmRobot only from this host (None: any, learning the sender).
        kernel_timestamps: ask the kernel for receive timestamps (measures the wake-up delay).

    Attributes:
        robot: the last decoded EgmRobot (a :class:`RobotCodec` filled in place).
        rx_kernel_time_s: when the kernel received it (``time.time()`` scale) [s], nan when
            the platform gives no ``SO_TIMESTAMPNS``.
        received: EgmRobot messages decoded.
        decode_errors: datagrams that were not a well-formed EgmRobot.
        foreign: datagrams from another host (ignored).
        superseded: well-formed messages skipped because a newer one was already waiting.
        seqno_gaps: messages missing between consecutive seqnos (loss).
        sent: EgmSensor answers sent.
    """

    def __init__(self, arm: Arm, bind_addr: tuple[str, int], *, controller_host: str | None = "127.0.0.1",
                 kernel_timestamps: bool = True) -> None:
        self.arm = arm
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)
        so_ts = getattr(socket, "SO_TIMESTAMPNS", _LINUX_SO_TIMESTAMPNS if sys.platform.startswith("linux") else None)
        self._timestamps = bool(kernel_timestamps and so_ts is not None)
        if self._timestamps:
            self._sock.setsockopt(socket.SOL_SOCKET, so_ts, 1)
        self.rx_kernel_time_s = float("nan")
        self._sock.bind(bind_addr)
        self._sock.setblocking(False)
        self.address: tuple[str, int] = self._sock.getsockname()
        self._controller_host = socket.gethostbyname(controller_host) if controller_host else None
        self.peer: tuple[str, int] | None = None
        self.robot = RobotCodec()
        self._sensor = SensorCodec()
        self._seq_out = 0
        self.received = 0
        self.decode_errors = 0
        self.foreign = 0
        self.superseded = 0
        self.seqno_gaps = 0
        self.sent = 0
        self._last_seqno = -1
        self._closed = False

    def fileno(self) -> int:
        """The socket's descriptor, for ``select``."""
        return self._sock.fileno()

    def receive(self) -> bool:
        """Drain the socket; decode the newest well-formed EgmRobot.

        Returns:
            True when a message was decoded (then answer it with :meth:`reply`).
        """
        got = False
        while True:
            try:
                if self._timestamps:
                    data, anc, _flags, addr = self._sock.recvmsg(65536, 64)
                else:
                    data, addr = self._sock.recvfrom(65536)
                    anc = ()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if self._controller_host is not None and addr[0] != self._controller_host:
                self.foreign += 1
                continue
            try:
                self.robot.decode_into_self(data)
            except ProtocolError:
                self.decode_errors += 1
                continue
            if got:
                self.superseded += 1
            got = True
            self.peer = addr
            for level, kind, raw in anc:  # the kernel's receive time (CLOCK_REALTIME)
                if level == socket.SOL_SOCKET and len(raw) >= 16:
                    self.rx_kernel_time_s = int.from_bytes(raw[:8], "little", signed=True) + \
                        int.from_bytes(raw[8:16], "little", signed=True) * 1e-9
        if got:
            self.received += 1
            s = self.robot.seqno
            if self._last_seqno >= 0 and s > self._last_seqno + 1:
                self.seqno_gaps += s - self._last_seqno - 1
            self._last_seqno = s
        return got

    def reply(self, q_rad: np.ndarray, dq_rad_s: np.ndarray | None = None) -> None:
        """Send one EgmSensor with the joint reference to the sender of the last EgmRobot.

        Raises:
            ProtocolError: a non-finite reference (it is never sent).
        """
        if self.peer is None:
            return
        data = self._sensor.encode(seqno=self._seq_out, tm_ms=self.robot.tm_ms, q_rad=q_rad, dq_rad_s=dq_rad_s)
        self._seq_out += 1
        try:
            self._sock.sendto(data, self.peer)
            self.sent += 1
        except OSError:
            pass

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sock.close()
