"""The real-time loop in its own process, behind the same API as :class:`~tube_exec.rt_loop.RtLoop`.

Why a process: measured on this project's 2-core machine (docs/executive.md), a loop thread
that shares the interpreter with rospy-like threads and TOPP-RA waits for the GIL: even at
SCHED_FIFO priority and a 0.5 ms switch interval, its wake-up is delayed by up to 10 ms
(a GIL holder of normal priority preempted by other processes), and under load it missed
EgmRobot messages for 50-200 ms. In its own process it has the interpreter to itself.

:class:`RtLoopProcess` starts a child process that owns the EGM sockets and runs an
:class:`RtLoop` in its main thread (SCHED_FIFO when allowed). The slow path talks to it through
a bounded command queue (callers never wait: a full queue raises), a bounded event queue, and a
shared-memory snapshot per arm. :class:`~tube_exec.executor.MoveExecutor` drives either.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import queue
import threading
import time
from typing import Mapping

import numpy as np

from tube_common.errors import StateError
from tube_common.plan import Arm
from tube_exec.exec_config import ExecutiveConfig
from tube_exec.faults import Fault, FaultName
from tube_exec.rt_loop import ArmSnapshot, LoopEvent, RtLoop
from tube_exec.streamer import StreamMode
from tube_exec.trajectory import TimedTrajectory

__all__ = ["RtLoopProcess", "open_loop"]

_FAULTS = tuple(FaultName)
# [s] default of the child loop's busy wait around each due EgmRobot (RtLoop's spin_s): off, as
# on this project's VM it did not reduce the stale cycles (docs/executive.md, bench --spin compare)
SPIN_S = 0.0
_SLOT = 21  # doubles per arm: fb(7) ref(7) mode token ok have cycle rx mask


class _Sink:
    """``append`` for the child's events: into the bounded inter-process queue."""

    def __init__(self, q) -> None:
        self._q = q
        self.dropped = 0

    def append(self, ev: LoopEvent) -> None:
        try:
            self._q.put_nowait(ev)
        except queue.Full:
            self.dropped += 1


class _ChildLoop(RtLoop):
    """The RtLoop of the child process: commands from, events to, the parent."""

    def __init__(self, channels, limits, config, cmdq, evq, shm, spin_s: float = SPIN_S) -> None:
        super().__init__(channels, limits, config, spin_s=spin_s)
        self._commands = cmdq
        sink = _Sink(evq)
        self._events = {arm: sink for arm in channels}
        self._shm = shm
        self._index = {arm: i for i, arm in enumerate(Arm)}

    def _publish(self, a) -> None:
        mask = 0
        for f in self.monitor.latched(a.arm):
            mask |= 1 << _FAULTS.index(f.name)
        o = self._index[a.arm] * _SLOT
        with self._shm.get_lock():
            buf = self._shm.get_obj()
            buf[o:o + 7] = a.feedback.tolist()
            buf[o + 7:o + 14] = a.streamer.q_ref_rad.tolist()
            buf[o + 14] = float(a.streamer.mode)
            buf[o + 15] = float(a.token)
            buf[o + 16] = 1.0 if a.states_ok else 0.0
            buf[o + 17] = 1.0 if a.have_feedback else 0.0
            buf[o + 18] = float(self.monitor.cycle(a.arm))
            buf[o + 19] = a.rx_s
            buf[o + 20] = float(mask)


def _child_main(ports, host, config, cmdq, evq, shm, ready, stop, spin_s=SPIN_S) -> None:
    from tube_exec.egm_client import EgmChannel
    from tube_exec.limits import load_arm_limits

    channels = {}
    try:
        for arm, port in ports.items():
            channels[arm] = EgmChannel(arm, (host, int(port)))
        limits = {arm: load_arm_limits(arm) for arm in ports}
        loop = _ChildLoop(channels, limits, config, cmdq, evq, shm, spin_s)
    except Exception as exc:  # reported to the parent, which raises it
        for ch in channels.values():
            ch.close()
        evq.put(("error", f"{type(exc).__name__}: {exc}"))
        return
    ready.set()
    try:
        loop.run(stop, wait_s=0.02)
    finally:
        evq.put(("stats", loop.latencies(), loop.reply_latencies(), loop.realtime, loop.missed_messages()))
        loop.close()


class RtLoopProcess:
    """An :class:`RtLoop` in a child process (same slow-path API).

    Args:
        ports: the EGM port of each arm to listen on (127.0.0.1 by default).
        config: the executive configuration.
        host: address to bind.
        start_timeout_s: how long to wait for the child to bind its sockets [s].
        spin_s: the child loop's busy wait around each due EgmRobot (:class:`RtLoop`'s
            ``spin_s``) [s]; 0 sleeps in ``select`` only.

    Raises:
        StateError: the child could not start (e.g. a port in use); the message says why.
    """

    def __init__(self, ports: Mapping[Arm, int], config: ExecutiveConfig, *, host: str = "127.0.0.1",
                 start_timeout_s: float = 20.0, spin_s: float = SPIN_S) -> None:
        self.config = config
        self._arms = tuple(ports)
        ctx = mp.get_context("spawn")
        self._cmdq = ctx.Queue(maxsize=config.loop.command_queue)
        self._evq = ctx.Queue(maxsize=1024)
        self._shm = ctx.Array("d", _SLOT * len(Arm), lock=True)
        self._stop = ctx.Event()
        ready = ctx.Event()
        self._proc = ctx.Process(target=_child_main, name="egm-rt-loop",
                                 args=(dict(ports), host, config, self._cmdq, self._evq, self._shm, ready, self._stop,
                                       float(spin_s)),
                                 daemon=True)
        self._local = {arm: collections.deque() for arm in self._arms}
        self._faults: dict[Arm, dict[FaultName, Fault]] = {arm: {} for arm in self._arms}
        self._lock = threading.Lock()
        self._token = 0
        self.stats: tuple | None = None
        self._proc.start()
        end = time.monotonic() + start_timeout_s
        while not ready.wait(0.05):
            msg = self._poll_error()
            if msg or not self._proc.is_alive() or time.monotonic() > end:
                self._proc.join(1.0)
                raise StateError(f"the real-time loop process did not start: {msg or 'no answer'}")
        self.realtime = None  # known after close (from the child's stats)

    def _poll_error(self) -> str:
        try:
            item = self._evq.get(timeout=0.01)
        except queue.Empty:
            return ""
        if isinstance(item, tuple) and item and item[0] == "error":
            return item[1]
        return ""

    # -- commands -----------------------------------------------------------------------------
    def _submit(self, cmd: tuple) -> None:
        try:
            self._cmdq.put_nowait(cmd)
        except queue.Full:
            raise StateError("the real-time loop's command queue is full") from None

    def start_trajectory(self, arm: Arm, traj: TimedTrajectory) -> int:
        """See :meth:`RtLoop.start_trajectory`."""
        with self._lock:
            self._token += 1
            token = self._token
        self._submit(("start", arm, token, traj))
        return token

    def stop(self, arm: Arm) -> None:
        """See :meth:`RtLoop.stop`."""
        self._submit(("stop", arm))

    def clear_faults(self, arm: Arm) -> None:
        """See :meth:`RtLoop.clear_faults`."""
        self._submit(("clear", arm))

    def report_gripper(self, arm: Arm, *, object_expected: bool, object_held: bool, object_lost: bool,
                       fault: str | None, fault_code: int, cause: str = "") -> None:
        """See :meth:`RtLoop.report_gripper`."""
        self._submit(("gripper", arm, object_expected, object_held, object_lost, fault, fault_code, cause))

    def raise_fault(self, arm: Arm, name: FaultName, cause: str) -> None:
        """See :meth:`RtLoop.raise_fault`."""
        self._submit(("fault", arm, name, cause))

    # -- state --------------------------------------------------------------------------------
    def _drain(self) -> None:
        with self._lock:
            while True:
                try:
                    item = self._evq.get_nowait()
                except queue.Empty:
                    return
                if isinstance(item, LoopEvent):
                    if item.fault is not None:
                        self._faults[item.arm][item.fault.name] = item.fault
                    self._local[item.arm].append(item)
                elif isinstance(item, tuple) and item and item[0] == "stats":
                    self.stats = item[1:]

    def pop_event(self, arm: Arm) -> LoopEvent | None:
        """See :meth:`RtLoop.pop_event`."""
        self._drain()
        try:
            return self._local[arm].popleft()
        except IndexError:
            return None

    def peek_events(self) -> list[LoopEvent]:
        """See :meth:`RtLoop.peek_events`."""
        self._drain()
        return [e for arm in self._arms for e in list(self._local[arm])]

    def snapshot(self, arm: Arm) -> ArmSnapshot:
        """See :meth:`RtLoop.snapshot`."""
        self._drain()
        o = list(Arm).index(arm) * _SLOT
        with self._shm.get_lock():
            v = self._shm.get_obj()[o:o + _SLOT]
        mask = int(v[20])
        faults = []
        for i, name in enumerate(_FAULTS):
            if mask >> i & 1:
                f = self._faults[arm].get(name)
                faults.append(f if f is not None else Fault(name, arm, "(cause still on its way)", int(v[18]), v[19]))
        return ArmSnapshot(arm, bool(v[17]), tuple(v[0:7]), tuple(v[7:14]), StreamMode(int(v[14])), int(v[15]),
                           bool(v[16]), tuple(sorted(faults, key=lambda f: f.stamp_s)), int(v[18]), v[19])

    @property
    def arms(self) -> tuple[Arm, ...]:
        """The arms this loop drives."""
        return self._arms

    def latencies(self) -> np.ndarray:
        """Processing latencies [s] (available after :meth:`close`)."""
        return self.stats[0] if self.stats else np.zeros(0)

    def reply_latencies(self) -> np.ndarray:
        """Reply latencies from the kernel's receive timestamp [s] (available after :meth:`close`)."""
        return self.stats[1] if self.stats else np.zeros(0)

    def missed_messages(self) -> dict[Arm, int]:
        """See :meth:`RtLoop.missed_messages` (available after :meth:`close`; empty before)."""
        return dict(self.stats[3]) if self.stats else {}

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the child, collect its statistics, release the queues (idempotent)."""
        if self._proc is None:
            return
        self._stop.set()
        end = time.monotonic() + timeout_s
        while self.stats is None and time.monotonic() < end and (self._proc.is_alive() or not self._evq.empty()):
            self._drain()
            time.sleep(0.01)
        self._drain()
        self._proc.join(max(0.0, end - time.monotonic()))
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        if self.stats:
            self.realtime = self.stats[2]
        self._proc = None
        for q in (self._cmdq, self._evq):
            q.close()
            q.join_thread()

    def __enter__(self) -> "RtLoopProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_loop(ports: Mapping[Arm, int], config: ExecutiveConfig, *, host: str = "127.0.0.1"):
    """Start the real-time loop as ``config.loop.structure`` says.

    Args:
        ports: the EGM port of each arm (``config/egm.yaml`` ``sensor_ports``).
        config: the executive configuration.
        host: address to bind.

    Returns:
        A running :class:`RtLoopProcess` (``process``) or a started :class:`RtLoop` (``thread``);
        both have the slow-path API :class:`~tube_exec.executor.MoveExecutor` uses. Close it.
    """
    if config.loop.structure == "process":
        return RtLoopProcess(ports, config, host=host)
    from tube_exec.egm_client import EgmChannel
    from tube_exec.limits import load_arm_limits

    channels = {arm: EgmChannel(arm, (host, int(p))) for arm, p in ports.items()}
    loop = RtLoop(channels, {arm: load_arm_limits(arm) for arm in ports}, config)
    loop.start()
    return loop
