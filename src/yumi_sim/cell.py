"""The simulated cell: the world plus the components that emulate hardware, stepped in real time.

A component (EGM controller emulation, CAN gripper bridge, PhoXi, ...) is any object with
``tick(sim_time_s)`` and ``close()``. Every tick, :meth:`SimCell.tick` lets each component act
(read the world, apply references) and then advances the physics one time step. The cell
serialises access to the (not thread-safe) world with :attr:`SimCell.lock`: other threads (ROS
service callbacks) must hold it while they touch the world.

:func:`run_realtime` steps a cell in real time without drift: absolute deadlines on a
monotonic clock, catching up late ticks back-to-back, and resynchronising (counting the
dropped time) only when it falls more than ``max_catch_up_s`` behind. Clock and sleep are
injectable so the loop is tested with a fake clock.
"""

from __future__ import annotations

import resource
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from tube_common.errors import StateError, TubeError

__all__ = ["Component", "SimCell", "JointSnapshot", "RealtimeStats", "RealtimeMonitor", "StallReport", "StallLog",
           "run_realtime"]


class Component(Protocol):
    """Something that runs inside the cell's tick."""

    def tick(self, sim_time_s: float) -> None:
        """Act for the tick that starts at ``sim_time_s`` [s] (must not block)."""

    def close(self) -> None:
        """Release resources; idempotent."""


class _World(Protocol):
    time_step_s: float

    @property
    def sim_time_s(self) -> float: ...

    def step(self, n: int = 1) -> None: ...

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class JointSnapshot:
    """Joint state after a tick: sim time [s] and (18,) read-only arrays in ``JOINT_STATE_NAMES`` order."""

    sim_time_s: float
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class SimCell:
    """The world and its components.

    Args:
        world: a ``yumi_sim.world.SimWorld`` (or anything with ``step``, ``sim_time_s``,
            ``time_step_s``, ``joint_state`` and ``close``).
        components: run in this order every tick, before the physics step.
        names: the components' names for :meth:`last_tick_profile` (default: their class names).
        clock: times the parts of a tick [s].
    """

    def __init__(self, world: _World, components: Sequence[Component] = (), *,
                 names: Sequence[str] | None = None, clock: Callable[[], float] = time.perf_counter) -> None:
        self.world = world
        self._clock = clock
        self._components: list[Component] = list(components)
        self._names: list[str] = list(names) if names is not None else [type(c).__name__ for c in self._components]
        if len(self._names) != len(self._components):
            raise TubeError(f"{len(self._names)} names for {len(self._components)} components")
        #: the latest tick's durations [s]: waiting for the lock, each component, the physics step
        #: (overwritten in place every tick; read through :meth:`last_tick_profile`).
        self._profile: list[float] = [0.0] * (len(self._components) + 2)
        self.lock = threading.RLock()
        self._snapshot_lock = threading.Lock()
        self._snapshot: JointSnapshot | None = None
        self._closed = False
        self._record_snapshot()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    @property
    def components(self) -> tuple[Component, ...]:
        """The components, in tick order."""
        return tuple(self._components)

    def tick(self) -> None:
        """One control period: every component acts, then the physics advances one time step."""
        clock = self._clock
        profile = self._profile
        t = clock()
        with self.lock:
            if self._closed:
                raise StateError("the cell is closed")
            t1 = clock()
            profile[0] = t1 - t
            now = self.world.sim_time_s
            for i, component in enumerate(self._components, 1):
                component.tick(now)
                t, t1 = t1, clock()
                profile[i] = t1 - t
            self.world.step()
            self._record_snapshot()
            profile[-1] = clock() - t1

    def last_tick_profile(self) -> tuple[tuple[str, float], ...]:
        """Where the latest tick's time went [s]: ``lock`` (waiting for :attr:`lock`), each
        component by name, ``physics`` (the step and the joint snapshot)."""
        names = ["lock", *self._names, "physics"]
        return tuple(zip(names, self._profile))

    def _record_snapshot(self) -> None:
        q, dq, tau = self.world.joint_state()
        for a in (q, dq, tau):
            a.setflags(write=False)
        snap = JointSnapshot(self.world.sim_time_s, q, dq, tau)
        with self._snapshot_lock:
            self._snapshot = snap

    def joint_snapshot(self) -> JointSnapshot:
        """The joint state after the latest tick (cheap; safe from any thread, never blocks on physics)."""
        with self._snapshot_lock:
            assert self._snapshot is not None
            return self._snapshot

    def close(self) -> None:
        """Close every component (in reverse order), then the world; idempotent."""
        with self.lock:
            if self._closed:
                return
            self._closed = True
            errors = []
            for component in reversed(self._components):
                try:
                    component.close()
                except Exception as exc:  # close the rest regardless
                    errors.append(exc)
            self.world.close()
        if errors:
            raise errors[0]


@dataclass(frozen=True)
class RealtimeStats:
    """What the real-time loop measured.

    Attributes:
        ticks: ticks run.
        wall_s: wall-clock time since the loop started [s].
        sim_s: simulated time advanced by the loop [s].
        rtf: real-time factor sim_s / wall_s (1.0 = keeping up).
        late_ticks: ticks that started more than one period after their deadline (overruns).
        resyncs: times the loop fell more than max_catch_up_s behind and skipped ahead.
        dropped_s: simulated time given up by those resyncs [s].
        max_lateness_s: the worst start delay of a tick [s].
        mean_tick_s: mean compute time of a tick [s].
    """

    ticks: int
    wall_s: float
    sim_s: float
    rtf: float
    late_ticks: int
    resyncs: int
    dropped_s: float
    max_lateness_s: float
    mean_tick_s: float


class RealtimeMonitor:
    """Counters the loop updates; :meth:`stats` gives a consistent snapshot from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._t0 = 0.0
        self._now = 0.0
        self.ticks = 0
        self.late = 0
        self.resyncs = 0
        self.dropped_s = 0.0
        self.max_lateness_s = 0.0
        self.busy_s = 0.0
        self.period_s = 0.0

    def _update(self, now: float, lateness: float, busy: float, *, late: bool) -> None:
        with self._lock:
            self._now = now
            self.ticks += 1
            self.busy_s += busy
            self.late += int(late)
            self.max_lateness_s = max(self.max_lateness_s, lateness)

    def stats(self) -> RealtimeStats:
        """A snapshot of the counters."""
        with self._lock:
            wall = max(self._now - self._t0, 0.0)
            sim = self.ticks * self.period_s
            return RealtimeStats(
                ticks=self.ticks, wall_s=wall, sim_s=sim, rtf=(sim / wall) if wall > 0 else 0.0,
                late_ticks=self.late, resyncs=self.resyncs, dropped_s=self.dropped_s,
                max_lateness_s=self.max_lateness_s, mean_tick_s=self.busy_s / self.ticks if self.ticks else 0.0,
            )


@dataclass(frozen=True)
class StallReport:
    """Why the loop fell more than ``max_catch_up_s`` behind (one resync): for finding the cause.

    Attributes:
        tick: index of the tick about to run.
        late_s: how far behind the deadline grid the loop was [s].
        previous_tick_s: how long the tick before took [s], and ``previous_profile`` where
            that time went (:meth:`SimCell.last_tick_profile`).
        gap_s: from the end of the tick before to now [s] (the sleep and whatever held the thread).
        gap_cpu_s: CPU time this thread used in the gap [s]; much less than ``gap_s`` past the
            sleep means the thread waited (for the interpreter lock, the cell lock or a core).
        gap_major_faults: page faults that read the disk in the gap; ``gap_preemptions``:
            involuntary context switches (a higher-priority thread took the core);
            ``gap_waits``: voluntary ones (sleeping, waiting for a lock).
    """

    tick: int
    late_s: float
    previous_tick_s: float
    previous_profile: tuple[tuple[str, float], ...]
    gap_s: float
    gap_cpu_s: float
    gap_major_faults: int
    gap_preemptions: int
    gap_waits: int

    def message(self) -> str:
        """One line: where the time went."""
        slow = sorted(self.previous_profile, key=lambda kv: -kv[1])[:3]
        parts = ", ".join(f"{name} {t * 1e3:.1f} ms" for name, t in slow)
        return (f"physics loop {self.late_s * 1e3:.0f} ms behind at tick {self.tick}: the tick before took "
                f"{self.previous_tick_s * 1e3:.1f} ms ({parts}); then {self.gap_s * 1e3:.1f} ms until this one "
                f"with {self.gap_cpu_s * 1e3:.1f} ms of CPU, {self.gap_major_faults} major page faults, "
                f"{self.gap_preemptions} preemptions, {self.gap_waits} waits")


class StallLog:
    """An ``on_stall`` for :func:`run_realtime` that writes at most one line per ``period_s``:
    the first report of a burst, with the number held back since the line before (a scene whose
    physics steps take about a whole tick resyncs every few seconds).

    Args:
        write: takes one line.
        period_s: least time between two lines [s].
        clock: monotonic clock [s].
    """

    def __init__(self, write: Callable[[str], None], period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._write, self._period, self._clock = write, float(period_s), clock
        self._last = -float("inf")
        self.held = 0

    def __call__(self, report: StallReport) -> None:
        now = self._clock()
        if now - self._last < self._period:
            self.held += 1
            return
        more = f" ({self.held} more resyncs since the last line)" if self.held else ""
        self._write(report.message() + more)
        self._last, self.held = now, 0


def _thread_usage() -> tuple[float, int, int, int]:
    """This thread's (CPU s, major faults, involuntary, voluntary context switches)."""
    ru = resource.getrusage(_RUSAGE_THREAD)
    return ru.ru_utime + ru.ru_stime, ru.ru_majflt, ru.ru_nivcsw, ru.ru_nvcsw


_RUSAGE_THREAD = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)


def run_realtime(
    cell: SimCell,
    rate_hz: float = 250.0,
    stop_event: threading.Event | None = None,
    *,
    max_catch_up_s: float = 0.1,
    max_ticks: int | None = None,
    monitor: RealtimeMonitor | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    on_stall: Callable[[StallReport], None] | None = None,
) -> RealtimeStats:
    """Tick ``cell`` at ``rate_hz`` in real time until ``stop_event`` is set (or ``max_ticks``).

    Tick k is due at ``t0 + k / rate_hz`` (absolute deadlines: no drift). A late loop runs
    due ticks back-to-back; more than ``max_catch_up_s`` behind, it skips ahead to now and
    counts a resync (the simulation then runs slower than real time for that moment).

    Args:
        cell: the cell to tick.
        rate_hz: tick rate [Hz]; the world's ``time_step_s`` should be ``1 / rate_hz``.
        stop_event: set it (from another thread or a signal handler) to stop the loop.
        max_catch_up_s: how far behind [s] the loop may run before it resynchronises.
        max_ticks: stop after this many ticks (tests, benchmarks).
        monitor: counters to update live (e.g. for a node that logs the real-time factor).
        clock: monotonic clock [s].
        sleep: sleeps for a duration [s].
        on_stall: called (in the loop's thread, before it skips ahead) with a
            :class:`StallReport` at every resync.

    Returns:
        The final statistics.
    """
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise TubeError(f"rate_hz {rate_hz!r} must be a positive number")
    if stop_event is None and max_ticks is None:
        raise TubeError("run_realtime needs a stop_event or max_ticks, or it never returns")
    period = 1.0 / rate_hz
    mon = monitor if monitor is not None else RealtimeMonitor()
    stop = stop_event if stop_event is not None else threading.Event()
    t0 = clock()
    mon._t0, mon._now, mon.period_s = t0, t0, period
    k = 0  # index of the next tick on the deadline grid
    base = t0
    prev_end, prev_busy, prev_usage = t0, 0.0, _thread_usage()
    while not stop.is_set() and (max_ticks is None or mon.ticks < max_ticks):
        due = base + k * period
        now = clock()
        if now < due:
            sleep(due - now)
            now = clock()
            if now < due:  # woke early (coarse sleep): wait again
                continue
        lateness = now - due
        if lateness > max_catch_up_s:
            if on_stall is not None:
                usage = _thread_usage()
                on_stall(StallReport(
                    tick=mon.ticks, late_s=lateness, previous_tick_s=prev_busy,
                    previous_profile=cell.last_tick_profile(), gap_s=now - prev_end,
                    gap_cpu_s=usage[0] - prev_usage[0], gap_major_faults=usage[1] - prev_usage[1],
                    gap_preemptions=usage[2] - prev_usage[2], gap_waits=usage[3] - prev_usage[3]))
            skipped = int(lateness / period)
            with mon._lock:
                mon.resyncs += 1
                mon.dropped_s += skipped * period
            k += skipped
            lateness -= skipped * period
        start = clock()
        cell.tick()
        end = clock()
        if on_stall is not None:
            prev_end, prev_busy, prev_usage = end, end - start, _thread_usage()
        mon._update(end, lateness, end - start, late=lateness > period)
        k += 1
    with mon._lock:
        mon._now = clock()
    return mon.stats()
