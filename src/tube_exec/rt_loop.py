"""The executive's 250 Hz loop: answer every EgmRobot with the next reference (ROS-free).

One loop serves both arms. It is paced by the controller (as in abb_robot_driver): it waits
in ``select`` for the next ``EgmRobot``, and for each one, within the same cycle: judges it
(fault monitor), steps that arm's streamer, answers with one ``EgmSensor``, checks tracking,
and records the reply latency. Every new fault stops the arm safely (ruckig stop, or a hold
at the feedback when the controller has already stopped) and is queued as an event.

Loop discipline: ``time.monotonic`` clock (injectable for tests), preallocated buffers,
no logging and no blocking per tick; the only hand-over with other threads is a bounded
command queue (callers never wait: a full queue raises) and a bounded event deque per arm,
plus a per-arm snapshot copied under an uncontended lock.

Use :meth:`RtLoop.poll_once` to drive it step by step (tests, lock-step with a simulator) or
:meth:`RtLoop.start` to run it in its own thread with a short GIL switch interval.

Waiting (``spin_s``, off by default): with ``spin_s > 0`` the loop sleeps in ``select`` only
until ``spin_s`` before the next ``EgmRobot`` is due (one EGM cycle after the first message of
the current cycle) and polls the sockets without sleeping from then until ``3 spin_s`` after it
(a late controller), and for up to ``spin_s`` for the other arm's message of the same cycle;
then it sleeps again (about ``spin_s / cycle`` of one core while the controller is punctual).
Meant for a machine whose idle CPUs wake slowly; on this project's VM it made no measurable
difference to the stale cycles (``bench/executive.py --spin compare``, docs/executive.md). Only
for a loop in its own process: a loop thread that spins holds the GIL.
"""

from __future__ import annotations

import collections
import os
import queue
import select
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from tube_common.errors import StateError
from tube_common.plan import Arm
from tube_exec.egm.codec import MciState, MotorState, RapidState
from tube_exec.egm_client import EgmChannel
from tube_exec.exec_config import ExecutiveConfig
from tube_exec.faults import ROBOT_STOPPED_FAULTS, Fault, FaultMonitor, FaultName
from tube_exec.limits import ArmLimits
from tube_exec.streamer import ArmStreamer, StreamMode
from tube_exec.trajectory import TimedTrajectory

__all__ = ["ArmSnapshot", "LoopEvent", "RtLoop"]


@dataclass(frozen=True)
class ArmSnapshot:
    """A consistent copy of one arm's state, for the slow path.

    Attributes:
        arm: which arm.
        have_feedback: at least one EgmRobot was received.
        feedback_q_rad: (7,) measured joints [rad].
        reference_q_rad: (7,) last reference sent [rad].
        mode: the streamer's mode.
        token: the trajectory the streamer runs or ran last (0: none).
        states_ok: motors on, MCI and RAPID running in the last EgmRobot.
        faults: faults latched on this arm.
        cycle: EgmRobot messages received.
        rx_monotonic_s: when the last one arrived [s].
    """

    arm: Arm
    have_feedback: bool
    feedback_q_rad: tuple[float, ...]
    reference_q_rad: tuple[float, ...]
    mode: StreamMode
    token: int
    states_ok: bool
    faults: tuple[Fault, ...]
    cycle: int
    rx_monotonic_s: float


@dataclass(frozen=True)
class LoopEvent:
    """Something the loop tells the slow path.

    Attributes:
        kind: ``done`` (trajectory finished), ``rejected`` (a start was refused), ``fault``.
        arm: which arm.
        token: the trajectory concerned (0: none).
        fault: the fault, for ``fault`` (and ``rejected`` when a fault refused it).
        reason: one line.
    """

    kind: str
    arm: Arm
    token: int
    fault: Fault | None = None
    reason: str = ""


class _Arm:
    """Per-arm state owned by the loop thread."""

    def __init__(self, arm: Arm, channel: EgmChannel, limits: ArmLimits, dt_s: float, lag: int) -> None:
        self.arm = arm
        self.channel = channel
        self.streamer = ArmStreamer(limits, dt_s)
        self.history = np.zeros((lag, 7))
        self.hist_i = 0
        self.hist_n = 0
        self.last_seqno = -1
        self.missed = 0  # EgmRobot messages never answered: the loop woke after a newer one arrived
        self.have_feedback = False
        self.token = 0
        self.pending_start: tuple[int, TimedTrajectory] | None = None
        self.feedback = np.zeros(7)
        self.states_ok = False
        self.rx_s = float("nan")
        # snapshot buffers, written under the lock
        self.snap_fb = np.zeros(7)
        self.snap_ref = np.zeros(7)
        self.snap_cycle = 0  # the monitor's cycle count of snap_fb (published with it)


class RtLoop:
    """The real-time loop over one EGM channel per arm.

    Args:
        channels: the EGM endpoint of each arm to drive.
        limits: each arm's limits (for its streamer).
        config: the executive configuration (fault thresholds, queue sizes, switch interval).
        dt_s: EGM cycle [s].
        clock: monotonic clock [s] (injectable for tests).
        spin_s: poll without sleeping from this long before the next EgmRobot is due until three
            times this long after it [s] (0: always sleep in ``select``; see the module docstring). The
            spin is timed on ``time.monotonic`` whatever ``clock`` is.
    """

    def __init__(
        self,
        channels: Mapping[Arm, EgmChannel],
        limits: Mapping[Arm, ArmLimits],
        config: ExecutiveConfig,
        *,
        dt_s: float = 0.004,
        clock: Callable[[], float] = time.monotonic,
        spin_s: float = 0.0,
    ) -> None:
        if not 0.0 <= spin_s < dt_s / 2:
            raise ValueError(f"spin_s must be in [0, {dt_s / 2}) s, got {spin_s}")
        self.config = config
        self.clock = clock
        self._dt_s = float(dt_s)
        self._spin_s = float(spin_s)
        self._cycle_start_s = float("-inf")  # time.monotonic of the current cycle's first EgmRobot
        self._served = 0  # arms answered in the current cycle
        self.spin_polls = 0  # non-sleeping polls (statistics)
        self.monitor = FaultMonitor(config.faults, channels.keys())
        lag = config.faults.tracking_lag_cycles
        self._arms = {arm: _Arm(arm, ch, limits[arm], dt_s, lag) for arm, ch in channels.items()}
        self._fds = [a.channel.fileno() for a in self._arms.values()]
        self._by_fd = {a.channel.fileno(): a for a in self._arms.values()}
        self._commands: queue.Queue = queue.Queue(maxsize=config.loop.command_queue)
        self._events: dict[Arm, collections.deque[LoopEvent]] = {
            arm: collections.deque(maxlen=256) for arm in channels}
        self._lock = threading.Lock()
        n = config.loop.latency_samples
        self.latency_s = np.zeros(n)  # ring buffer: EgmRobot decoded -> EgmSensor sent [s]
        self.reply_latency_s = np.zeros(n)  # ring buffer: kernel received EgmRobot -> EgmSensor sent [s]
        self.latency_count = 0
        self._next_token = 1
        self._token_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.ticks = 0
        self.realtime = False

    # -- slow path API (any thread) ---------------------------------------------------------
    def _submit(self, cmd: tuple) -> None:
        try:
            self._commands.put_nowait(cmd)
        except queue.Full:
            raise StateError("the real-time loop's command queue is full") from None

    def start_trajectory(self, arm: Arm, traj: TimedTrajectory) -> int:
        """Queue a trajectory for ``arm``; returns its token (see events ``done``/``rejected``).

        The loop refuses it (a ``rejected`` event) while a fault is latched, while the arm
        moves, or when the feedback is more than the start tolerance from its first sample
        (the ``start_state_mismatch`` fault).
        """
        with self._token_lock:
            token = self._next_token
            self._next_token += 1
        self._submit(("start", arm, token, traj))
        return token

    def stop(self, arm: Arm) -> None:
        """Queue a safe stop of ``arm``."""
        self._submit(("stop", arm))

    def clear_faults(self, arm: Arm) -> None:
        """Explicit recovery: unlatch ``arm``'s faults and hold at its feedback."""
        self._submit(("clear", arm))

    def report_gripper(self, arm: Arm, *, object_expected: bool, object_held: bool, object_lost: bool,
                       fault: str | None, fault_code: int, cause: str = "") -> None:
        """Queue a gripper status for the fault monitor (judged at the next tick)."""
        self._submit(("gripper", arm, object_expected, object_held, object_lost, fault, fault_code, cause))

    def raise_fault(self, arm: Arm, name: FaultName, cause: str) -> None:
        """Queue a fault found by the slow path (stops the arm like any other)."""
        self._submit(("fault", arm, name, cause))

    def pop_event(self, arm: Arm) -> LoopEvent | None:
        """The oldest unread event of ``arm`` (None when there is none); one reader per arm."""
        try:
            return self._events[arm].popleft()
        except IndexError:
            return None

    def peek_events(self) -> list[LoopEvent]:
        """A copy of every unread event of every arm (diagnostics and tests)."""
        return [e for arm in self._events for e in list(self._events[arm])]

    def snapshot(self, arm: Arm) -> ArmSnapshot:
        """A consistent copy of ``arm``'s state."""
        a = self._arms[arm]
        with self._lock:
            fb = tuple(float(v) for v in a.snap_fb)
            ref = tuple(float(v) for v in a.snap_ref)
            mode, token, ok, have, rx = a.streamer.mode, a.token, a.states_ok, a.have_feedback, a.rx_s
            cycle = a.snap_cycle
        for _ in range(100):  # the loop thread may latch a fault meanwhile: retry the copy
            try:
                faults = self.monitor.latched(arm)
                break
            except RuntimeError:
                continue
        else:
            faults = ()
        return ArmSnapshot(arm, have, fb, ref, mode, token, ok, faults, cycle, rx)

    def latencies(self) -> np.ndarray:
        """Copy of the recorded processing latencies, EgmRobot decoded -> answer sent [s]."""
        n = min(self.latency_count, self.latency_s.size)
        return self.latency_s[:n].copy()

    def reply_latencies(self) -> np.ndarray:
        """Copy of the recorded reply latencies, kernel receive -> answer sent [s]: includes the
        loop's wake-up and any wait for the GIL (nan without kernel timestamps)."""
        n = min(self.latency_count, self.reply_latency_s.size)
        return self.reply_latency_s[:n].copy()

    def missed_messages(self) -> dict[Arm, int]:
        """Per arm, EgmRobot messages that were never answered: a newer one had arrived by the
        time the loop read its socket (it answers the newest only), or a datagram was lost."""
        return {arm: a.missed for arm, a in self._arms.items()}

    @property
    def arms(self) -> tuple[Arm, ...]:
        """The arms this loop drives."""
        return tuple(self._arms)

    def channel(self, arm: Arm) -> EgmChannel:
        """The EGM endpoint of ``arm``."""
        return self._arms[arm].channel

    # -- the loop ---------------------------------------------------------------------------
    def _on_fault(self, a: _Arm, fault: Fault | None) -> None:
        if fault is None:
            return
        if fault.name in ROBOT_STOPPED_FAULTS:
            a.streamer.reset(a.feedback)  # the controller stopped: hold where it is
        elif fault.name is FaultName.EGM_TIMEOUT:
            a.streamer.reset(a.streamer.q_ref_rad)  # the controller holds our last reference
        else:
            a.streamer.stop()
        a.pending_start = None
        self._events[a.arm].append(LoopEvent("fault", a.arm, a.token, fault, str(fault)))
        self._publish(a)

    def _publish(self, a: _Arm) -> None:
        """Make the arm's state visible to the slow path (a subclass may publish elsewhere)."""
        with self._lock:
            a.snap_fb[:] = a.feedback
            a.snap_ref[:] = a.streamer.q_ref_rad
            a.snap_cycle = self.monitor.cycle(a.arm)

    def _apply_commands(self, now: float) -> None:
        while True:
            try:
                cmd = self._commands.get_nowait()
            except queue.Empty:
                return
            kind, arm = cmd[0], cmd[1]
            a = self._arms.get(arm)
            if a is None:
                continue
            if kind == "start":
                if self.monitor.is_faulted(arm):  # refuse at once: the robot may be silent
                    f = self.monitor.latched(arm)[0]
                    self._events[arm].append(LoopEvent("rejected", arm, cmd[2], f, f"fault latched: {f}"))
                else:
                    a.pending_start = (cmd[2], cmd[3])
            elif kind == "stop":
                a.pending_start = None
                a.streamer.stop()
            elif kind == "clear":
                self.monitor.clear(arm)
                if a.have_feedback:
                    a.streamer.reset(a.feedback)
                a.hist_n = 0
                self._publish(a)
            elif kind == "gripper":
                f = self.monitor.check_gripper(arm, object_expected=cmd[2], object_held=cmd[3], object_lost=cmd[4],
                                               fault=cmd[5], fault_code=cmd[6], now_s=now, cause=cmd[7])
                self._on_fault(a, f)
            elif kind == "fault":
                self._on_fault(a, self.monitor.raise_fault(arm, cmd[2], cmd[3], now))

    def _try_start(self, a: _Arm, now: float) -> None:
        token, traj = a.pending_start
        a.pending_start = None
        if self.monitor.is_faulted(a.arm):
            f = self.monitor.latched(a.arm)[0]
            self._events[a.arm].append(LoopEvent("rejected", a.arm, token, f, f"fault latched: {f}"))
            return
        if a.streamer.mode is not StreamMode.HOLD:
            self._events[a.arm].append(LoopEvent("rejected", a.arm, token, None, f"arm busy ({a.streamer.mode.name})"))
            return
        f = self.monitor.check_start_state(a.arm, a.feedback, traj.q_rad[0], now)
        if f is not None:
            self._on_fault(a, f)
            self._events[a.arm].append(LoopEvent("rejected", a.arm, token, f, str(f)))
            return
        if np.max(np.abs(a.streamer.q_ref_rad - traj.q_rad[0])) > 1e-12:
            a.streamer.reset(traj.q_rad[0])  # within the start tolerance of the feedback
        a.streamer.start(traj)
        a.token = token

    def _tick(self, a: _Arm) -> None:
        t_rx = self.clock()
        robot = a.channel.robot
        a.feedback[:] = robot.feedback_q_rad
        a.rx_s = t_rx
        first = not a.have_feedback
        if first or robot.seqno == 0:
            a.streamer.reset(a.feedback)  # a (new) session: hold where the robot is
            a.hist_n = 0
        elif robot.seqno > a.last_seqno + 1 >= 1:
            a.missed += robot.seqno - a.last_seqno - 1  # (or lost on the way: UDP)
        a.last_seqno = robot.seqno
        a.have_feedback = True
        fault = self.monitor.on_robot_message(a.arm, robot, t_rx)
        a.states_ok = bool(robot.motor == MotorState.ON and robot.mci == MciState.RUNNING
                           and robot.rapid == RapidState.RUNNING)
        self._on_fault(a, fault)
        if a.pending_start is not None:
            self._try_start(a, t_rx)
        s = a.streamer
        before = s.mode
        mode = s.step()
        a.channel.reply(s.q_ref_rad, s.dq_ref_rad_s)
        if before is StreamMode.TRACK and mode is StreamMode.HOLD:
            self._events[a.arm].append(LoopEvent("done", a.arm, a.token))
        # tracking: judged against the references of the last cycles (the controller lags)
        if a.states_ok and a.hist_n >= a.history.shape[0]:
            self._on_fault(a, self.monitor.check_tracking(a.arm, a.feedback, a.history, t_rx))
        a.history[a.hist_i] = s.q_ref_rad
        a.hist_i = (a.hist_i + 1) % a.history.shape[0]
        a.hist_n += 1
        self._publish(a)
        if self._spin_s > 0.0:
            t = time.monotonic()
            if t - self._cycle_start_s > self._dt_s / 2:
                self._cycle_start_s, self._served = t, 1
            else:
                self._served += 1
        i = self.latency_count % self.latency_s.size
        self.latency_s[i] = self.clock() - t_rx
        self.reply_latency_s[i] = time.time() - a.channel.rx_kernel_time_s
        self.latency_count += 1
        self.ticks += 1

    def poll_once(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for EgmRobot messages and answer each arm's newest.

        Returns:
            How many arms were answered.
        """
        now = self.clock()
        self._apply_commands(now)
        try:
            readable = self._wait(timeout_s) if self._spin_s > 0.0 else select.select(self._fds, [], [], timeout_s)[0]
        except (OSError, ValueError):
            return 0
        n = 0
        for fd in readable:
            a = self._by_fd[fd]
            if a.channel.receive():
                self._tick(a)
                n += 1
        now = self.clock()
        for a in self._arms.values():
            f = self.monitor.check_timeout(a.arm, now)
            if f is not None:
                self._on_fault(a, f)
        return n

    def _wait(self, timeout_s: float) -> list:
        """``select`` for readable sockets, polling without sleep around the due time."""
        fds, spin = self._fds, self._spin_s
        t = time.monotonic()
        end = t + timeout_s
        start = self._cycle_start_s
        if self._served < len(fds) and t < start + spin:
            spin_end = start + spin  # the other arm's message of this cycle is due now
        else:
            due = start + self._dt_s
            if due + 3.0 * spin < t:  # nothing for longer than a cycle: plain wait
                return select.select(fds, [], [], timeout_s)[0]
            sleep_s = due - spin - t
            if sleep_s > 0.0:
                readable = select.select(fds, [], [], min(sleep_s, timeout_s))[0]
                if readable or sleep_s >= timeout_s:
                    return readable
            spin_end = due + 3.0 * spin
        while True:
            readable = select.select(fds, [], [], 0.0)[0]
            self.spin_polls += 1
            t = time.monotonic()
            if readable or t >= spin_end:
                break
        if readable or t >= end:
            return readable
        return select.select(fds, [], [], end - t)[0]

    def _go_realtime(self) -> None:
        prio = self.config.loop.realtime_priority
        self.realtime = False
        if prio <= 0 or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # this thread only
            self.realtime = True
        except (PermissionError, OSError):
            self.realtime = False  # no privilege: normal scheduling (see docs/executive.md)

    def run(self, stop: threading.Event, wait_s: float = 0.05) -> None:
        """Serve until ``stop`` is set (the body of :meth:`start`'s thread); the calling thread
        takes the configured SCHED_FIFO priority when it may (:attr:`realtime` tells)."""
        self._go_realtime()
        while not stop.is_set():
            self.poll_once(wait_s)

    def start(self) -> None:
        """Run the loop in its own daemon thread with the configured GIL switch interval."""
        if self._thread is not None:
            raise StateError("the loop is already running")
        sys.setswitchinterval(self.config.loop.switch_interval_s)
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, args=(self._stop, 0.02), name="egm-rt-loop", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread (if any) and close the channels."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=2.0)
            self._thread = None
        for a in self._arms.values():
            a.channel.close()
