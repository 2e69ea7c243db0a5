"""Tests of tube_planner_daemon.task.search: plan_task in both modes, against brute force."""

from __future__ import annotations

import json
from collections import deque

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tube_common.plan import HoleRef
from tube_common.problem import Problem, RackProblem, parse_problem
from tube_planner_daemon.task import TaskState, TaskStatus, capacity_problem, is_legal, plan_task


def problem(*racks: tuple[str, str, str]) -> Problem:
    return Problem(racks=tuple(RackProblem(n, None, tuple(s.split("/")), tuple(g.split("/"))) for n, s, g in racks))


def bfs_optimum(state: TaskState, limit: int = 200_000, done=None) -> int | None:
    """Shortest plan length by breadth-first search over legal moves; None if unreachable.
    ``done(state)`` is the goal test (default: solved)."""
    done = done or TaskState.is_solved
    if done(state):
        return 0
    seen = {state}
    queue = deque([(state, 0)])
    while queue:
        s, g = queue.popleft()
        for m in s.legal_moves():
            c = s.apply(m)
            if c in seen:
                continue
            if done(c):
                return g + 1
            seen.add(c)
            queue.append((c, g + 1))
        assert len(seen) < limit, "brute force too large for a test"
    return None


def replay(state: TaskState, moves) -> TaskState:
    for m in moves:
        assert is_legal(state, m), f"illegal move {m} in {state}"
        state = state.apply(m)
    return state


@st.composite
def small_problems(draw, max_rows: int = 3, max_cols: int = 4):
    rows = draw(st.integers(1, max_rows))
    cols = draw(st.integers(2, max_cols))
    n_types = draw(st.integers(1, 3))
    types = "123"[:n_types]
    goal = draw(st.lists(st.sampled_from(types + "*."), min_size=rows * cols, max_size=rows * cols))
    cells = draw(st.lists(st.sampled_from(types + ".."), min_size=rows * cols, max_size=rows * cols))
    g = "/".join("".join(goal[r * cols : (r + 1) * cols]) for r in range(rows))
    s = "/".join("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))
    p = problem(("main", s, g))
    assume(not capacity_problem(TaskState.from_problem(p)))
    return p


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems())
def test_optimal_equals_brute_force_and_fast_is_sound(p):
    start = TaskState.from_problem(p)
    best = bfs_optimum(start)
    opt = plan_task(p, optimal=True, timeout_s=60)
    fast = plan_task(p, timeout_s=60)
    if best is None:
        assert opt.status is TaskStatus.INFEASIBLE and fast.status is TaskStatus.INFEASIBLE
        assert opt.moves == () and fast.moves == ()
        return
    assert opt.status is TaskStatus.SOLVED and opt.n_moves == best and opt.optimal
    assert fast.status is TaskStatus.SOLVED
    for res in (opt, fast):
        assert replay(start, res.moves).is_solved()
        assert res.n_moves == len(res.moves) >= res.lower_bound == start.misplaced()
        if res.optimal:
            assert res.n_moves == best  # "optimal" is only claimed where it is true


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems(max_rows=4, max_cols=5))
def test_fast_plans_on_larger_racks_are_legal(p):
    start = TaskState.from_problem(p)
    res = plan_task(p, timeout_s=60)
    assert res.status in (TaskStatus.SOLVED, TaskStatus.INFEASIBLE)
    if res.solved:
        assert replay(start, res.moves).is_solved() and res.n_moves >= res.lower_bound


SPEC_EXAMPLE = problem(
    (
        "main",
        "1..2....../..2....1../........../.1...2..../........2.",
        "1111..2222/1111..2222/1111..2222/111....222/111....222",
    )
)


def test_spec_example_is_solved_at_the_lower_bound():
    for optimal in (False, True):
        res = plan_task(SPEC_EXAMPLE, optimal=optimal)
        assert res.status is TaskStatus.SOLVED and res.n_moves == res.lower_bound == 4 and res.optimal


def test_exact_fit_is_not_invalid():
    # two 1s, one '1' hole and one '*' hole: fits exactly
    res = plan_task(problem(("main", "11/..", "1*/..")))
    assert res.status is TaskStatus.SOLVED and res.n_moves == 0


def test_crowded_rack_needs_temporary_placements():
    # the 1 in the middle is walled in; the 2s must step aside first
    p = problem(("main", "222/212/222/...", "***/*.*/***/1.."))
    res = plan_task(p)
    assert res.solved and res.lower_bound == 1 and res.n_moves > 1
    assert replay(TaskState.from_problem(p), res.moves).is_solved()
    opt = plan_task(p, optimal=True)
    assert opt.solved and opt.optimal and opt.n_moves == bfs_optimum(TaskState.from_problem(p))
    assert opt.n_moves <= res.n_moves


def test_separation_into_a_new_rack():
    p = problem(("source", "1.2/2.1/1.2", "111/111/111"), ("target", "../../..", "22/22/22"))
    res = plan_task(p)
    assert res.solved and res.n_moves == res.lower_bound == 3 and res.optimal
    assert all(m.src.rack == "source" and m.dst.rack == "target" and m.tube_type == "2" for m in res.moves)
    end = replay(TaskState.from_problem(p), res.moves)
    assert end.to_rows()["source"] == ("1..", "..1", "1..")
    # walled in: the 2 in the middle row needs a neighbour moved first; optimal agrees with brute force
    crowded = problem(("source", "12/21/12", "11/11/11"), ("target", "../../..", "22/22/22"))
    opt = plan_task(crowded, optimal=True)
    assert opt.solved and opt.n_moves == bfs_optimum(TaskState.from_problem(crowded))
    fast = plan_task(crowded)
    assert fast.solved and replay(TaskState.from_problem(crowded), fast.moves).is_solved()


def test_already_solved_needs_no_moves():
    res = plan_task(problem(("main", "1./..", "1*/..")))
    assert res.solved and res.moves == () and res.n_moves == 0 and res.optimal and res.lower_bound == 0


def test_infeasible_when_nothing_can_move():
    # the only empty hole is walled in: no legal move exists
    p = problem(("main", "122/2.2/222", ".**/*1*/***"))
    for optimal in (False, True):
        res = plan_task(p, optimal=optimal)
        assert res.status is TaskStatus.INFEASIBLE and res.moves == () and not res.optimal
        assert res.reason.startswith("no sequence of legal moves reaches the goal")


@pytest.mark.parametrize(
    "racks, reason",
    [
        # more tubes of a type than holes admitting it
        ((("main", "11/1.", "1./.."),), "type '1': 3 tubes but only 1 holes admit it"),
        # together the overflowing types need more '*' holes than there are
        ((("main", "11/22", "1*/2."),), "types '1', '2' need 2 of the 1 '*' holes"),
        # a type the goal never admits
        ((("main", "3./..", "11/22"),), "type '3': 1 tubes but only 0 holes admit it"),
    ],
)
def test_over_capacity_is_invalid_before_any_search(racks, reason):
    res = plan_task(problem(*racks))
    assert res.status is TaskStatus.INVALID and res.reason == reason and res.expanded == 0


def test_unknown_holes_and_missing_goal_are_invalid():
    p = parse_problem("racks:\n- name: main\n  state: '1 ?'\n  goal: '* *'\n", allow_unknown=True)
    res = plan_task(p)
    assert res.status is TaskStatus.INVALID and "'?' is not a known hole" in res.reason
    p = parse_problem("racks:\n- name: main\n  state: '1 .'\n", require_goal=False)
    assert plan_task(p).reason == "rack 'main': missing 'goal'"


def test_budget_in_expanded_states_gives_timeout():
    p = problem(("main", "222/212/222/...", "***/*.*/***/1.."))
    for optimal in (False, True):
        res = plan_task(p, optimal=optimal, max_expanded=1)
        assert res.status is TaskStatus.TIMEOUT and res.moves == () and not res.optimal
        assert res.reason.startswith("no plan within 1 expanded states")


def test_bad_arguments_are_invalid():
    p = problem(("main", "1.", ".1"))
    assert plan_task(p, timeout_s=0).status is TaskStatus.INVALID
    assert plan_task(p, weight=0.5).status is TaskStatus.INVALID


def test_result_dict_is_the_plan_format():
    res = plan_task(problem(("main", "1./..", ".1/..")))
    d = json.loads(json.dumps(res.to_dict()))
    assert list(d) == ["status", "reason", "moves", "n_moves", "lower_bound", "optimal", "expanded", "time_s"]
    assert d["status"] == "solved" and d["n_moves"] == 1 and d["lower_bound"] == 1 and d["optimal"] is True
    assert d["moves"] == [{"type": "1", "from": {"rack": "main", "row": 0, "col": 0},
                           "to": {"rack": "main", "row": 0, "col": 1}}]


def test_replanning_from_a_mid_plan_state():
    p = problem(("main", "1.2./2.1./....", "11../22../...."))
    res = plan_task(p)
    assert res.solved
    mid = TaskState.from_problem(p).apply(res.moves[0])
    again = plan_task(mid)
    assert again.solved and replay(mid, again.moves).is_solved()
    assert again.n_moves <= res.n_moves - 1 or not res.optimal
    assert again.lower_bound == mid.misplaced()


def test_holes_refs_in_moves_are_real_holes():
    p = problem(("main", "2.1/...", "1.2/..."))
    res = plan_task(p)
    for m in res.moves:
        assert isinstance(m.src, HoleRef) and 0 <= m.src.row < 2 and 0 <= m.dst.col < 3


def test_crowded_rack_where_plain_hill_climbing_gets_stuck_is_solved_by_escapes():
    # 35 tubes on a 5x10 rack, goal in row bands: the deterministic hill-climb gets stuck on
    # a plateau; bounded digging escapes (search._climb_escaping) carry it to the goal
    from tube_planner_daemon.task import WeightMap
    from tube_planner_daemon.task.search import _Expander, _climb_escaping, _hill_climb, _plan_moves

    p = problem((
        "main",
        "1.1.243424/243.2.2.4./332..21.13/342..2.444/311..4.132",
        "1111111111/2222222222/3333333333/3333333333/4444444444",
    ))
    s = TaskState.from_problem(p)
    exp = _Expander(s, WeightMap())
    stuck: list = []
    counts = {"expanded": 0, "best": s.misplaced()}
    assert _hill_climb(s, exp, lambda: None, counts, stuck=stuck) is None and stuck
    pairs = _climb_escaping(s, exp, 2.0, lambda: None, counts, stuck, stuck[-1])
    assert replay(s, _plan_moves(s, pairs)).is_solved()
    assert pairs is not None
    res = plan_task(p, timeout_s=120.0)
    assert res.solved and res.n_moves >= res.lower_bound == 25
    assert replay(s, res.moves).is_solved()



def test_refine_shortens_the_plan_and_keeps_it_valid(monkeypatch):
    # a 30-tube instance of the benchmark (alternating columns): the first plan makes detours
    from tube_planner_daemon.task import search

    p = problem((
        "main",
        "332.1.323./.2.31..31./..3.2..322/.3.23..1.3/.1.1232121",
        "1231231231/1231231231/1231231231/1231231231/1231231231",
    ))
    start = TaskState.from_problem(p)
    monkeypatch.setattr(search, "_FOCUSED_SHARE", 0.0)  # the climbs' plan, not the focused search's ...
    monkeypatch.setattr(search, "_BEAM_RUNS_SPARSE", ())  # ... nor the compiled beam's (round 16)
    monkeypatch.setattr(search, "_REFINE_FACTOR", 2.0)  # the refinement is off by default (round 17)
    refined = plan_task(p, timeout_s=60)
    with monkeypatch.context() as mp:
        mp.setattr(search, "_REFINE_MIN", 0)
        mp.setattr(search, "_REFINE_FACTOR", 0.0)
        first = plan_task(p, timeout_s=60)
    for res in (first, refined):
        assert res.status is TaskStatus.SOLVED
        assert replay(start, res.moves).is_solved()
    assert start.misplaced() <= refined.n_moves < first.n_moves
    assert refined.expanded > first.expanded
