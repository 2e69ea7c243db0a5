"""SimCell and the real-time loop, with a fake world and a fake clock (no timing thresholds)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import StateError, TubeError
from yumi_sim.cell import RealtimeMonitor, SimCell, StallLog, StallReport, run_realtime


class FakeWorld:
    """Counts steps; optional cost per step advances the fake clock."""

    def __init__(self, clock=None, cost_s=0.0, time_step_s=0.004):
        self.time_step_s = time_step_s
        self.steps = 0
        self.closed = False
        self.clock = clock
        self.cost_s = cost_s
        self.log = []

    @property
    def sim_time_s(self):
        return self.steps * self.time_step_s

    def step(self, n=1):
        self.steps += n
        self.log.append("step")
        if self.clock is not None:
            self.clock.t += self.cost_s

    def joint_state(self):
        v = np.full(18, float(self.steps))
        return v.copy(), v.copy(), v.copy()

    def close(self):
        self.closed = True
        self.log.append("world.close")


class FakeClock:
    def __init__(self):
        self.t = 100.0
        self.sleeps = []

    def __call__(self):
        return self.t

    def sleep(self, dt):
        assert dt > 0
        self.sleeps.append(dt)
        self.t += dt


class Recorder:
    def __init__(self, name, log):
        self.name, self.log, self.times = name, log, []

    def tick(self, sim_time_s):
        self.times.append(sim_time_s)
        self.log.append(self.name)

    def close(self):
        self.log.append(f"{self.name}.close")


def test_components_tick_in_order_before_the_physics_step():
    world = FakeWorld()
    a, b = Recorder("a", world.log), Recorder("b", world.log)
    cell = SimCell(world, [a, b])
    cell.tick()
    cell.tick()
    assert world.log == ["a", "b", "step", "a", "b", "step"]
    assert a.times == pytest.approx([0.0, 0.004])  # each sees the time at the start of its tick
    snap = cell.joint_snapshot()
    assert snap.sim_time_s == pytest.approx(0.008) and snap.position[0] == 2.0
    with pytest.raises(ValueError):
        snap.position[0] = 5.0  # read-only: shared between threads
    cell.close()
    assert world.log[-3:] == ["b.close", "a.close", "world.close"]
    cell.close()  # idempotent
    with pytest.raises(StateError):
        cell.tick()


def test_a_fast_loop_keeps_absolute_deadlines_without_drift():
    clock = FakeClock()
    world = FakeWorld(clock, cost_s=0.001)
    stats = run_realtime(SimCell(world), 250.0, max_ticks=1000, clock=clock, sleep=clock.sleep)
    assert world.steps == 1000
    # tick k started at t0 + k * 4 ms exactly: the last one at 999 * 4 ms, plus its 1 ms of work
    assert clock.t - 100.0 == pytest.approx(999 * 0.004 + 0.001, abs=1e-9)
    assert stats.late_ticks == 0 and stats.resyncs == 0
    assert stats.rtf == pytest.approx(1000 * 0.004 / (999 * 0.004 + 0.001), rel=1e-9)
    assert stats.mean_tick_s == pytest.approx(0.001)


def test_a_short_stall_is_caught_up_back_to_back():
    clock = FakeClock()
    world = FakeWorld(clock, cost_s=0.001)
    stalled = {"done": False}
    original = world.step

    def step_with_one_stall(n=1):
        original(n)
        if world.steps == 10 and not stalled["done"]:
            stalled["done"] = True
            clock.t += 0.02  # 20 ms hiccup: five ticks behind, less than max_catch_up_s
    world.step = step_with_one_stall
    stats = run_realtime(SimCell(world), 250.0, max_ticks=100, clock=clock, sleep=clock.sleep, max_catch_up_s=0.1)
    assert stats.resyncs == 0 and stats.dropped_s == 0.0
    assert stats.late_ticks >= 4  # the ticks after the stall ran late, back to back
    assert clock.t - 100.0 == pytest.approx(99 * 0.004 + 0.001, abs=1e-9)  # and caught up: no drift


def test_a_long_stall_resynchronises_and_counts_the_lost_time():
    clock = FakeClock()
    world = FakeWorld(clock, cost_s=0.001)
    original = world.step

    def step_with_stall(n=1):
        original(n)
        if world.steps == 10:
            clock.t += 0.5
    world.step = step_with_stall
    stats = run_realtime(SimCell(world), 250.0, max_ticks=50, clock=clock, sleep=clock.sleep, max_catch_up_s=0.1)
    assert stats.resyncs == 1
    assert stats.dropped_s == pytest.approx(0.5, abs=0.005)
    assert stats.rtf < 0.5  # 0.2 s simulated in about 0.7 s


def test_a_resync_reports_which_part_of_the_tick_before_took_the_time():
    clock = FakeClock()

    class Fast:
        def tick(self, t):
            clock.t += 0.0005

        def close(self):
            pass

    class SlowOnce:
        def __init__(self):
            self.n = 0

        def tick(self, t):
            self.n += 1
            if self.n == 10:
                clock.t += 0.3

        def close(self):
            pass

    reports = []
    cell = SimCell(FakeWorld(clock, cost_s=0.001), [Fast(), SlowOnce()], names=["egm", "phoxi"], clock=clock)
    stats = run_realtime(cell, 250.0, max_ticks=30, clock=clock, sleep=clock.sleep, max_catch_up_s=0.1,
                         on_stall=reports.append)
    assert stats.resyncs == 1 and len(reports) == 1
    r = reports[0]
    assert r.tick == 10 and r.late_s == pytest.approx(0.3 + 0.0015 - 0.004, abs=1e-6)
    assert r.gap_s == pytest.approx(0.0, abs=1e-9)  # the time went inside the tick, not after it
    assert [name for name, _ in r.previous_profile] == ["lock", "egm", "phoxi", "physics"]
    assert r.message().startswith("physics loop 297 ms behind at tick 10: the tick before took 301.5 ms (phoxi 300.0 ms, ")


def test_a_cell_refuses_names_that_do_not_match_its_components():
    with pytest.raises(TubeError, match="1 names for 2 components"):
        SimCell(FakeWorld(), [object(), object()], names=["a"])


def test_stop_event_and_monitor():
    world = FakeWorld()
    stop = threading.Event()
    monitor = RealtimeMonitor()
    seen = []

    class Stopper:
        def tick(self, t):
            seen.append(t)
            if len(seen) == 25:
                stop.set()

        def close(self):
            pass

    stats = run_realtime(SimCell(world, [Stopper()]), 1000.0, stop, monitor=monitor)
    assert stats.ticks == 25 == monitor.stats().ticks


def test_misuse_raises():
    with pytest.raises(TubeError, match="never returns"):
        run_realtime(SimCell(FakeWorld()), 250.0)
    with pytest.raises(TubeError, match="positive"):
        run_realtime(SimCell(FakeWorld()), 0.0, max_ticks=1)


def test_node_publishes_the_world_joint_names():
    from yumi_sim import node, world

    assert node.JOINT_STATE_NAMES == world.JOINT_STATE_NAMES


@settings(max_examples=60, deadline=None, derandomize=True)
@given(costs=st.lists(st.floats(0.0, 0.0039), min_size=5, max_size=60),
       stalls=st.dictionaries(st.integers(0, 59), st.floats(0.0, 0.09), max_size=3))
def test_ticks_always_start_on_the_deadline_grid_once_caught_up(costs, stalls):
    """Whatever each tick costs (below one period) and short stalls (below max_catch_up_s), tick k
    never starts before t0 + k * period, and the loop ends on the grid: no drift."""
    clock = FakeClock()
    starts = []

    class Costly:
        def tick(self, t):
            k = len(starts)
            starts.append(clock.t)
            clock.t += costs[k % len(costs)] + stalls.get(k, 0.0)

        def close(self):
            pass

    n = len(costs)
    stats = run_realtime(SimCell(FakeWorld(), [Costly()]), 250.0, max_ticks=n, clock=clock, sleep=clock.sleep,
                         max_catch_up_s=0.1)
    t0 = 100.0
    assert all(s >= t0 + k * 0.004 - 1e-9 for k, s in enumerate(starts))
    assert stats.resyncs == 0 and stats.ticks == n
    if not stalls:
        assert starts == pytest.approx([t0 + k * 0.004 for k in range(n)], abs=1e-9)


def test_the_stall_log_writes_one_line_per_period_and_counts_the_rest():
    clock = FakeClock()
    lines = []
    log = StallLog(lines.append, period_s=5.0, clock=clock)
    report = StallReport(tick=1, late_s=0.12, previous_tick_s=0.005, previous_profile=(("physics", 0.004),),
                         gap_s=0.0, gap_cpu_s=0.0, gap_major_faults=0, gap_preemptions=0, gap_waits=0)
    for dt in (0.0, 1.0, 1.0, 1.0, 3.0, 0.5):  # at 0, 1, 2, 3, 6, 6.5 s
        clock.t += dt
        log(report)
    assert len(lines) == 2 and log.held == 1
    assert lines[0] == report.message()
    assert lines[1] == report.message() + " (3 more resyncs since the last line)"
