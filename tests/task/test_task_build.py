"""Tests of tube_planner_daemon.task.build: a chosen final state filled hole by hole."""

from __future__ import annotations

import random
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tube_planner_daemon.task.search as search
from tests.task.test_task_sat import moves_of
from tests.task.test_task_search import problem, replay, small_problems
from tube_planner_daemon.task import TaskState, TaskStatus, accessible_mask, plan_task
from tube_planner_daemon.task.build import (SWEEPS, build_attempt, build_order, final_occupancy, plan_by_building,
                                            sweep_key)
from tube_common.plan import HoleRef
from tube_planner_daemon.task.state import _bits

# bench/task_planner.py, seed 3, 40 tubes, instance 5 (alternating columns, 4 types, 39 tubes):
# the climbs get stuck; building finds a plan in its third attempt with 20000 SAT conflicts per sub-goal
RACK_40 = (
    "main",
    "133312443./411.12.31./2..2.22434/.434431323/22422.14..",
    "1234123412/1234123412/1234123412/1234123412/1234123412",
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems(max_rows=4, max_cols=5), st.integers(0, 3), st.sampled_from(SWEEPS))
def test_final_occupancy_fits_the_goal_and_its_order_fills_it(p, seed, sweep):
    start = TaskState.from_problem(p)
    lay = start.layout
    final, ftype = final_occupancy(lay, start.cells, random.Random(seed))
    assert final == sum(1 << h for h in ftype) and final & ~lay.real_mask == 0
    have = sorted(b for b in start.cells if b != ord("."))
    assert sorted(ftype.values()) == have  # one final hole per tube
    assert all(lay.admit[t] >> h & 1 for h, t in ftype.items())  # every final hole admits its type
    order = build_order(lay, final, sweep_key(lay, sweep))
    if order is None:
        return
    assert sorted(order) == sorted(_bits(final))
    occ = 0
    for h in order:  # each hole can be filled when only the ones before it are full
        assert accessible_mask(lay, occ) >> h & 1
        occ |= 1 << h


def test_a_full_rack_that_does_not_peel_has_no_order():
    start = TaskState.from_problem(problem(("main", "1111/1111/1111/1111", "1111/1111/1111/1111")))
    lay = start.layout
    final, _ = final_occupancy(lay, start.cells, random.Random(0))
    assert final == lay.real_mask
    assert build_order(lay, final, sweep_key(lay, "down")) is None  # only the corners ever open
    pairs, outcome = build_attempt(start, 0, "down", deadline=time.monotonic() + 10)
    assert pairs == [] and outcome == "no final occupancy can be filled in any order"


def test_unknown_sweep_is_misuse():
    lay = TaskState.from_problem(problem(("main", "1.", ".."))).layout
    with pytest.raises(ValueError, match="unknown sweep 'sideways'"):
        sweep_key(lay, "sideways")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems(max_rows=3, max_cols=4), st.integers(0, 2), st.sampled_from(SWEEPS),
       st.sampled_from([None, 0, 1, 1000]))
def test_an_attempt_that_says_solved_reaches_the_goal_by_legal_moves(p, seed, sweep, hold_width):
    # hold_width: sub-goals by SAT alone (0), the beam first (1, 1000), or as the seed says (None)
    start = TaskState.from_problem(p)
    pairs, outcome = build_attempt(start, seed, sweep, deadline=time.monotonic() + 20, hold_width=hold_width)
    end = replay(start, moves_of(start, pairs))  # every move legal, solved or not
    assert end.is_solved() == (outcome == "solved")


def test_building_plans_a_crowded_rack_the_climbs_cannot():
    start = TaskState.from_problem(problem(RACK_40))
    assert start.occupancy.bit_count() == 39 and start.misplaced() == 25
    log = []
    # sub-goals by a conflict budget, not 1.5 s each: under load every attempt stopped undecided
    # (27 attempts in 120 s beside an end-to-end test, 2026-12-22); with it 22 s there
    pairs = plan_by_building(start, deadline=time.monotonic() + 120, attempt_s=30, query_conflicts=20000,
                             log=lambda *entry: log.append(entry))
    assert pairs is not None
    assert replay(start, moves_of(start, pairs)).is_solved()
    # attempts take the sweeps in turn, then the next seed; this rack needs more than the first
    assert [(k, sweep, seed) for k, sweep, seed, *_ in log] == [(k, SWEEPS[k % 4], k // 4) for k in range(len(log))]
    assert len(log) >= 2 and log[-1][4] == "solved" and all(entry[4] != "solved" for entry in log[:-1])


def test_an_attempt_stops_at_a_sub_goal_it_cannot_decide_in_time():
    start = TaskState.from_problem(problem(RACK_40))
    pairs, outcome = build_attempt(start, 0, "down", deadline=time.monotonic() + 20, query_s=0.0)
    assert outcome.startswith("a sub-goal undecided within 0 s, 25 misplaced")  # no SAT answer in 0 s: stops
    replay(start, moves_of(start, pairs))  # what it did before that is legal
    # the same with a budget in solver conflicts instead of seconds
    pairs, outcome = build_attempt(start, 0, "down", deadline=time.monotonic() + 20, query_conflicts=0)
    assert outcome.startswith("a sub-goal undecided within 0 conflicts, 25 misplaced")
    replay(start, moves_of(start, pairs))
    # round 12's way (the fewest moves within every horizon, no cap) gets past that sub-goal
    pairs, outcome = build_attempt(start, 0, "down", deadline=time.monotonic() + 20,
                                   horizons=(6, 9, 12, 14), fewest_within=14, query_s=float("inf"))
    assert "undecided" not in outcome and len(pairs) > 0
    replay(start, moves_of(start, pairs))


def test_fast_mode_plans_the_crowded_rack_by_building(monkeypatch):
    # generous attempts and budget, sub-goals by SAT conflicts: the machine's load does not decide
    monkeypatch.setattr(search, "_BUILD_ATTEMPT_S", 30.0)
    monkeypatch.setattr(search, "_BUILD_ATTEMPT_KW", {"query_conflicts": 20000})
    p = problem(RACK_40)
    start = TaskState.from_problem(p)
    events = []  # which ran first: a hill-climb or stage 2a (climbs may run later, e.g. in escapes)
    climb, built = search._hill_climb, search._built_plan
    monkeypatch.setattr(search, "_hill_climb", lambda *a, **k: events.append("climb") or climb(*a, **k))
    monkeypatch.setattr(search, "_built_plan", lambda *a, **k: events.append("build") or built(*a, **k))
    res = plan_task(p, timeout_s=40)
    assert res.status is TaskStatus.SOLVED
    assert events[:1] == ["build"]  # 39 of 40 holes full, no plan from the beam: stage 2a at once (round 17)
    assert replay(start, res.moves).is_solved()
    assert res.n_moves > 2 * res.lower_bound  # long, as building plans are
    # without the stage 10 s end in a timeout (300 s did too, docs/task_planner.md round 8)
    monkeypatch.setattr(search, "_BUILD_DENSITY", 1.1)
    monkeypatch.setattr(search, "_STUCK_BUILD_DENSITY", 1.1)  # the gate of stage 2a itself (round 13)
    short = plan_task(p, timeout_s=10)
    assert short.status is TaskStatus.TIMEOUT


def _workers_alive() -> list[int]:
    """Pids of this process's children that run building attempts (build._Worker)."""
    import os
    import pathlib

    out = []
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and b"tube_planner_daemon.task.build" in cmd:
            out.append(int(stat.parent.name))
    return out


def test_attempts_in_worker_processes_plan_the_crowded_rack_and_stop_the_workers():
    start = TaskState.from_problem(problem(RACK_40))
    log = []
    pairs = plan_by_building(start, deadline=time.monotonic() + 120, attempt_s=30, workers=2, query_conflicts=20000,
                             log=lambda *entry: log.append(entry))
    assert pairs is not None
    assert replay(start, moves_of(start, pairs)).is_solved()
    # each attempt ran once, with its sweep and seed; the last to end solved it
    ks = [k for k, *_ in log]
    # handed out in order: only the attempt still running when another solved is missing
    assert len(set(ks)) == len(ks) and len(set(range(max(ks) + 1)) - set(ks)) <= 1
    assert all((sweep, seed) == (SWEEPS[k % 4], k // 4) for k, sweep, seed, *_ in log)
    assert log[-1][4] == "solved" and all(entry[4] != "solved" for entry in log[:-1])
    assert _workers_alive() == []


def test_workers_that_cannot_run_leave_the_attempts_to_this_process(monkeypatch):
    import tube_planner_daemon.task.build as build

    monkeypatch.setattr(build, "_WORKER_ARGS", ("-c", "import sys; sys.exit(3)"))  # dies at once
    start = TaskState.from_problem(problem(RACK_40))
    log = []
    pairs = plan_by_building(start, deadline=time.monotonic() + 120, attempt_s=30, workers=2, query_conflicts=20000,
                             log=lambda *entry: log.append(entry))
    assert pairs is not None and replay(start, moves_of(start, pairs)).is_solved()
    # in this process, one after another from the first attempt on, as without workers
    assert [(k, sweep, seed) for k, sweep, seed, *_ in log] == [(k, SWEEPS[k % 4], k // 4) for k in range(len(log))]
    assert _workers_alive() == []


def test_workers_past_the_deadline_are_stopped():
    start = TaskState.from_problem(problem(RACK_40))
    t = time.monotonic()
    pairs = plan_by_building(start, deadline=t + 0.5, attempt_s=30, workers=2)
    assert time.monotonic() - t < 10.0  # not the attempts' 30 s: they end at the deadline (margin for a loaded machine)
    assert pairs is None or replay(start, moves_of(start, pairs)).is_solved()
    assert _workers_alive() == []


def test_the_attempt_of_a_worker_that_dies_goes_to_another(monkeypatch):
    import tube_planner_daemon.task.build as build

    made = []
    real_init, real_args = build._Worker.__init__, build._WORKER_ARGS

    def first_one_dies(self):  # type: ignore[no-untyped-def]
        # the first worker exits without answering; the second is a real one
        build._WORKER_ARGS = ("-c", "import sys; sys.stdin.buffer.read(1); sys.exit(3)") if not made else real_args
        made.append(build._WORKER_ARGS)
        try:
            real_init(self)
        finally:
            build._WORKER_ARGS = real_args

    monkeypatch.setattr(build._Worker, "__init__", first_one_dies)
    start = TaskState.from_problem(problem(RACK_40))
    log = []
    pairs = plan_by_building(start, deadline=time.monotonic() + 120, attempt_s=30, workers=2, query_conflicts=20000,
                             log=lambda *entry: log.append(entry))
    assert len(made) == 2
    assert pairs is not None and replay(start, moves_of(start, pairs)).is_solved()
    ks = [k for k, *_ in log]
    assert ks[0] in (0, 1) and 0 in ks and len(set(ks)) == len(ks)  # attempt 0 ran, once, on the survivor
    assert _workers_alive() == []


def test_attempts_from_origins_take_every_third_turn_and_keep_their_moves():
    """Round 15: attempts 0, 3, 6, ... build from the origins in turn, the others from the start,
    each state with its own sweeps and seeds; a plan from an origin begins with its moves."""
    from tube_planner_daemon.task.build import _Jobs

    start = TaskState.from_problem(problem(("main", "1./..", "../.1")))
    lay = start.layout
    a, b = lay.index(HoleRef("main", 0, 0)), lay.index(HoleRef("main", 0, 1))
    jobs = _Jobs(start, [[(a, b)], []])
    origin_state = jobs.bases[0]
    assert origin_state.cells[b] == ord("1") and origin_state.cells[a] == ord(".")
    got = [(jobs.spec(k)[0] is start, *jobs.spec(k)[1:]) for k in range(10)]
    assert got == [
        (False, "down", 0), (False, "down", 0), (True, "down", 0),  # origin 0, origin 1, the start
        (False, "up", 0), (False, "up", 0), (True, "up", 0),  # the origins' second sweeps, the start's
        (False, "right", 0), (False, "right", 0), (True, "right", 0),
        (False, "left", 0),
    ]
    assert jobs.spec(0)[0] is origin_state and jobs.spec(1)[0].cells == start.cells  # origin 1: no moves
    assert jobs.plan(0, [(b, a)]) == [(a, b), (b, a)] and jobs.plan(2, [(b, a)]) == [(b, a)]
    assert jobs.plan(1, [(b, a)]) == [(b, a)]
    # without origins the schedule is the start's alone
    plain = _Jobs(start, [])
    assert [plain.spec(k)[1:] for k in range(5)] == [(SWEEPS[k % 4], k // 4) for k in range(5)]
    # origins added later take two of three of the attempts not yet decided, from then on
    late = _Jobs(start)
    assert [late.spec(k)[0] is start for k in range(2)] == [True, True]
    late.add_origins([[(a, b)]])
    assert [late.spec(k)[0] is start for k in range(2, 8)] == [False, False, True, False, False, True]
    assert [late.spec(k)[1] for k in range(2, 8)] == ["down", "up", "right", "right", "left", "left"]


def test_building_from_the_beams_nearest_state_plans_the_rack_the_beam_cannot_finish():
    """The benchmark's 40-tube rack 2: the beam at width 2000 ends with one tube misplaced and
    no plan (it cannot finish: 400 layers, docs/task_planner.md round 14); building from its
    nearest state reaches the goal (round 15), and the plan starts with the beam's moves."""
    from tests.task.bench_racks import single_racks
    from tube_planner_daemon.task.beam import beam_search, warm_up
    from tube_planner_daemon.task.state import replay_cells

    warm_up()
    start = TaskState.from_problem(single_racks(40)[2])
    found = beam_search(start, width=2000, timeout_s=60.0, keep=2, stall=15)
    assert found.plan is None and found.near and found.near_misplaced is not None
    for moves in found.near:
        near = replay(start, moves_of(start, moves))  # legal, and as near as the beam says
        assert near.misplaced() == found.near_misplaced
    log = []
    pairs = plan_by_building(start, deadline=time.monotonic() + 120, attempt_s=30, origins=found.near,
                             query_conflicts=20000, log=lambda *entry: log.append(entry))
    assert pairs is not None and replay(start, moves_of(start, pairs)).is_solved()
    solved_by = log[-1][0]
    assert log[-1][4] == "solved" and solved_by % 3 != 2  # an attempt from an origin ...
    origin = found.near[(solved_by - solved_by // 3) % len(found.near)]
    assert pairs[: len(origin)] == origin  # ... whose plan begins with the beam's moves
    assert replay_cells(start, origin)[-1] != start.cells


def test_a_pool_polled_from_this_process_takes_origins_and_grows():
    """Round 15: the fast mode starts the attempts early, polls them while it runs the beam,
    adds origins and more workers later, then waits; closing stops every worker, also twice."""
    from tube_planner_daemon.task.build import BuildPool

    start = TaskState.from_problem(problem(RACK_40))
    log = []
    pool = BuildPool(start, deadline=time.monotonic() + 120, attempt_s=30, workers=1, query_conflicts=20000,
                     log=lambda *entry: log.append(entry))
    try:
        assert len(_workers_alive()) == 1
        t = time.monotonic()
        while time.monotonic() - t < 0.5:
            assert pool.poll() in (False, True)
            time.sleep(0.05)
        # an origin: one legal move from the start (any tube that can move, to any hole it may enter)
        move = start.legal_moves()[0]
        lay = start.layout
        origin = [(lay.index(move.src), lay.index(move.dst))]
        pool.add_origins([origin])
        pool.grow(2)
        pool.run()
    finally:
        pool.close()
        pool.close()
    assert pool.finished and pool.plan is not None and pool.resume_at is None
    assert replay(start, moves_of(start, pool.plan)).is_solved()
    ks = [k for k, *_ in log]
    assert len(set(ks)) == len(ks)
    assert _workers_alive() == []


@pytest.mark.parametrize("instance", [2, 8])
def test_the_fast_mode_plans_crowded_benchmark_racks_and_leaves_no_worker(monkeypatch, instance):
    """40-tube benchmark racks: 2 is planned by building from the beam's nearest state (round 15;
    before it, not within 10 s, and building from the start alone fails on it), 8 by the beam;
    the attempts begun early are stopped either way. A generous budget: the machine's load must
    not decide the outcome (the 10 s figures are the benchmark's)."""
    from tests.task.bench_racks import single_racks

    monkeypatch.setattr(search, "_BUILD_ATTEMPT_KW", {"query_conflicts": 20000})  # SAT sub-goals by conflicts
    p = single_racks(40)[instance]
    res = plan_task(p, timeout_s=60.0)  # 30 s: instance 2 timed out beside two CPU hogs (1 tube left)
    assert res.status is TaskStatus.SOLVED, res.reason
    assert replay(TaskState.from_problem(p), res.moves).is_solved()
    assert _workers_alive() == []


def test_workers_that_cannot_run_do_not_stop_the_beam(monkeypatch):
    """The early pool finishes at once when its workers die; the beam, polled with it, must go
    on (it stops early only for the pool's plan): rack 8 is the beam's (round 12)."""
    import tube_planner_daemon.task.build as build
    from tests.task.bench_racks import single_racks

    monkeypatch.setattr(build, "_WORKER_ARGS", ("-c", "import sys; sys.exit(3)"))  # dies at once
    p = single_racks(40)[8]
    res = plan_task(p, timeout_s=15.0)
    assert res.status is TaskStatus.SOLVED, res.reason
    assert replay(TaskState.from_problem(p), res.moves).is_solved()
    assert _workers_alive() == []
