"""Tests of tube_planner_daemon.task.sat: bounded plans by SAT, against brute force."""

from __future__ import annotations

import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.task.test_task_search import bfs_optimum, problem, replay, small_problems
from tube_common.errors import TubeError
from tube_planner_daemon.task import TaskMove, TaskState, TaskStatus, plan_lower_bound, plan_task
from tube_planner_daemon.task.sat import HoldGoal, SatPlanner


def moves_of(state: TaskState, pairs) -> list[TaskMove]:
    lay, cells, out = state.layout, bytearray(state.cells), []
    for s, d in pairs:
        out.append(TaskMove(chr(cells[s]), lay.holes[s], lay.holes[d]))
        cells[d], cells[s] = cells[s], ord(".")
    return out


def far() -> float:
    return time.monotonic() + 60


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems())
def test_bounded_answers_equal_brute_force(p):
    start = TaskState.from_problem(p)
    best = bfs_optimum(start)
    horizon = 6 if best is None else max(best, 1)
    with SatPlanner(start, horizon) as sat:
        if best is None:
            # no plan at all, so none within the horizon either
            assert sat.plan_within(horizon, deadline=far()).exhausted
            return
        found = sat.plan_within(best, deadline=far())
        assert found.pairs is not None and not found.exhausted
        assert len(found.pairs) == best  # nothing shorter exists
        assert replay(start, moves_of(start, found.pairs)).is_solved()  # every move legal, goal reached
        if best > 0:
            # the same solver, asked for one move less, proves there is no such plan
            below = sat.plan_within(best - 1, deadline=far())
            assert below.pairs is None and below.exhausted


def test_walled_in_tube_needs_its_neighbours_moved():
    # the 1 in the middle can only leave once a 2 next to it has stepped aside
    p = problem(("main", "222/212/222/...", "***/*.*/***/1.."))
    start = TaskState.from_problem(p)
    best = bfs_optimum(start)
    assert best is not None and best > start.misplaced()
    with SatPlanner(start, best + 2) as sat:
        assert sat.plan_within(best - 1, deadline=far()).exhausted
        found = sat.plan_within(best + 2, deadline=far())  # a looser bound finds a plan, maybe longer
        assert found.pairs is not None and best <= len(found.pairs) <= best + 2
        assert replay(start, moves_of(start, found.pairs)).is_solved()


def test_moves_across_racks_use_each_racks_filters():
    p = problem(("source", "12/21/12", "11/11/11"), ("target", "../../..", "22/22/22"))
    start = TaskState.from_problem(p)
    best = bfs_optimum(start)
    with SatPlanner(start, best) as sat:
        found = sat.plan_within(best, deadline=far())
        assert found.pairs is not None and len(found.pairs) == best
        moves = moves_of(start, found.pairs)
        assert replay(start, moves).is_solved()
        assert any(m.src.rack == "source" and m.dst.rack == "target" for m in moves)
        assert sat.plan_within(best - 1, deadline=far()).exhausted


# 25 tubes on a 5x10 rack (bench/task_planner.py, seed 3, instance 6): 7 misplaced, the strong
# bound is 8, the shortest plan has 10 moves
RACK_25 = (
    "main",
    "21.11....1/1...2...2./.2....2.1./.1.2222.22/2.2.21122.",
    "1111111111/1111111111/2222222222/2222222222/2222222222",
)


def test_optimal_mode_proves_a_25_tube_plan_shortest():
    p = problem(RACK_25)
    start = TaskState.from_problem(p)
    res = plan_task(p, optimal=True, timeout_s=60)
    assert res.status is TaskStatus.SOLVED and res.optimal
    assert replay(start, res.moves).is_solved()
    assert res.n_moves > plan_lower_bound(start)
    with SatPlanner(start, res.n_moves) as sat:
        assert sat.plan_within(res.n_moves - 1, deadline=far()).exhausted  # the proof, again


def test_budget_spent_answers_nothing():
    start = TaskState.from_problem(problem(RACK_25))
    with SatPlanner(start, 12) as sat:
        spent = sat.plan_within(12, deadline=time.monotonic() - 1)
        assert spent.pairs is None and not spent.exhausted and spent.conflicts == 0
        # refuting 9 moves takes some hundreds of conflicts; one is not enough, and it stops there
        few = sat.plan_within(9, deadline=far(), max_conflicts=1)
        assert few.pairs is None and not few.exhausted and few.conflicts <= 10
        full = sat.plan_within(9, deadline=far())
        assert full.exhausted and full.conflicts > 10


def test_misuse_raises_with_the_reason():
    start = TaskState.from_problem(problem(("main", "1.", ".1")))
    with pytest.raises(TubeError, match="horizon 0 must be at least 1"):
        SatPlanner(start, 0)
    sat = SatPlanner(start, 2)
    with pytest.raises(TubeError, match="3 moves is outside 0..2"):
        sat.plan_within(3, deadline=far())
    sat.close()
    with pytest.raises(TubeError, match="used after close"):
        sat.plan_within(1, deadline=far())


def holds(state: TaskState, goal: HoldGoal) -> bool:
    c, lay = state.cells, state.layout
    rest_ok = not goal.admitted or all(
        c[i] == ord(".") or lay.admit[c[i]] >> i & 1
        for i, hole in enumerate(lay.holes) if hole is not None and i not in goal.keep and i not in goal.empty)
    return all(c[i] == t for i, t in goal.keep.items()) and all(c[i] == ord(".") for i in goal.empty) and (
        not goal.any_of or any(c[i] == t for i, t in goal.any_of)) and rest_ok


def bfs_hold(state: TaskState, goal: HoldGoal) -> int | None:
    """Fewest legal moves to a state that holds ``goal``, by breadth-first search; None if none."""
    return bfs_optimum(state, done=lambda s: holds(s, goal))


@st.composite
def hold_goals(draw):
    """A small rack and a goal of held holes: holes of a state a random walk reaches (so most
    goals are reachable), sometimes with a type that stands elsewhere (maybe unreachable)."""
    p = draw(small_problems())
    start = TaskState.from_problem(p)
    s = start
    for _ in range(draw(st.integers(0, 6))):
        moves = s.legal_moves()
        if not moves:
            break
        s = s.apply(draw(st.sampled_from(moves)))
    full = [i for i, b in enumerate(s.cells) if b != ord(".") and s.layout.holes[i] is not None]
    if not full:
        return start, HoldGoal({})
    keep = draw(st.lists(st.sampled_from(full), max_size=3, unique=True))
    any_of = draw(st.lists(st.sampled_from(full), max_size=2, unique=True))
    types = sorted({b for b in s.cells if b != ord(".")})
    swap = draw(st.booleans())
    pairs = tuple((i, draw(st.sampled_from(types)) if swap else s.cells[i]) for i in any_of)
    holes = [i for i, hole in enumerate(s.layout.holes) if hole is not None and i not in keep]
    empty = [i for i in holes if s.cells[i] == ord(".")]
    pool = holes if draw(st.booleans()) else empty  # any holes (maybe unreachable), or holes empty there
    empty = draw(st.lists(st.sampled_from(pool), max_size=2, unique=True)) if pool else []
    # empty holes and the problem's goal elsewhere: as polish.py's windows ask
    return start, HoldGoal({i: s.cells[i] for i in keep}, pairs, empty=frozenset(empty), admitted=draw(st.booleans()))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(hold_goals())
def test_hold_goals_equal_brute_force(case):
    start, goal = case
    best = bfs_hold(start, goal)
    horizon = 6 if best is None else max(best, 1)
    with SatPlanner(start, horizon, goal=goal) as sat:
        if best is None:
            assert sat.plan_within(horizon, deadline=far()).exhausted
            return
        found = sat.plan_within(best, deadline=far())
        assert found.pairs is not None and len(found.pairs) == best
        assert holds(replay(start, moves_of(start, found.pairs)), goal)  # legal moves, goal held
        if best > 0:
            assert sat.plan_within(best - 1, deadline=far()).exhausted


def test_hold_goal_keeps_filled_holes_and_fills_one_more():
    # 1 2 . / 2 1 .: the 2 at (0,1) must end at (0,0), while a 1 ends at (1,2)
    start = TaskState.from_problem(problem(("main", "12./21.", "***/***")))
    lay = start.layout
    hole = lambda r, c: (r + 1) * lay.stride + c + 1  # noqa: E731
    goal = HoldGoal({hole(0, 0): ord("2")}, ((hole(1, 2), ord("1")),))
    assert bfs_hold(start, goal) == 2
    with SatPlanner(start, 4, goal=goal) as sat:
        assert sat.plan_within(1, deadline=far()).exhausted
        assert 2 <= len(sat.plan_within(4, deadline=far()).pairs) <= 4  # at most 4
        found = sat.plan_within(2, deadline=far())
        assert found.pairs is not None and len(found.pairs) == 2
        assert holds(replay(start, moves_of(start, found.pairs)), goal)


def test_hold_goal_misuse_and_absent_types():
    start = TaskState.from_problem(problem(("main", "1.", ".1")))
    with pytest.raises(TubeError, match="goal hole 0 is not a hole of the racks"):
        SatPlanner(start, 2, goal=HoldGoal({0: ord("1")}))
    lay = start.layout
    with SatPlanner(start, 2, goal=HoldGoal({lay.stride + 1: ord("7")})) as sat:  # no tube of type 7
        assert sat.plan_within(2, deadline=far()).exhausted
