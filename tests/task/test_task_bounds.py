"""Tests of tube_planner_daemon.task.bounds: the right tubes every plan must move, against brute force."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tube_planner_daemon.task import TaskState, TaskStatus, plan_task
from tube_planner_daemon.task.bounds import blocker_bound, blocker_constraints, plan_lower_bound
from tests.task.test_task_search import bfs_optimum, problem, small_problems


def test_sparse_rack_bound_is_the_misplaced_count():
    s = TaskState.from_problem(problem(("main", "1..2/..../2..1", "2**1/****/1**2")))
    assert blocker_constraints(s) == []
    assert blocker_bound(s) == 0
    assert plan_lower_bound(s) == s.misplaced() == 4


def test_walled_in_tube_needs_two_right_tubes_moved():
    # the '1' in the centre stands where nothing may end; its cheapest patterns (vertical,
    # horizontal) each hold two right '2's: any plan moves at least two of them
    s = TaskState.from_problem(problem(("main", "222./212./222.", "222*/2.2*/222*")))
    assert len(blocker_constraints(s)) == 1
    assert blocker_bound(s) == 2
    assert plan_lower_bound(s) == 3
    best = bfs_optimum(s)
    assert best is not None and best >= 3
    res = plan_task(s)
    assert res.status is TaskStatus.SOLVED and res.n_moves >= 3
    if res.optimal:
        assert res.n_moves == best  # claimed only where proved


def test_shared_blocker_counts_once():
    # two walled-in misplaced tubes share the right tube between them: one move can open both
    s = TaskState.from_problem(problem(("main", "222./121./222.", "222*/.2.*/222*")))
    cons = blocker_constraints(s)
    assert len(cons) == 2
    assert blocker_bound(s) == 1


def test_solved_state_bound_is_zero():
    s = TaskState.from_problem(problem(("main", "12", "12")))
    assert plan_lower_bound(s) == 0


def test_node_budget_still_gives_a_valid_bound():
    s = TaskState.from_problem(problem(("main", "222./212./222.", "222*/2.2*/222*")))
    # with a budget of one node the search cannot close; what it proved is still a bound
    assert 1 <= blocker_bound(s, max_nodes=1) <= blocker_bound(s)


@st.composite
def crowded_problems(draw):
    """3x4 racks with one to three empty holes, two types, goals with '*' and '.'."""
    rows, cols = 3, 4
    n = rows * cols
    empties = set(draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=3)))
    cells = [("." if i in empties else draw(st.sampled_from("12"))) for i in range(n)]
    goal = [draw(st.sampled_from("12**.")) for _ in range(n)]
    g = "/".join("".join(goal[r * cols : (r + 1) * cols]) for r in range(rows))
    s = "/".join("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))
    return problem(("main", s, g))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(st.one_of(small_problems(), crowded_problems()))
def test_bound_never_exceeds_the_brute_force_optimum(p):
    s = TaskState.from_problem(p)
    lb = plan_lower_bound(s)
    assert lb >= s.misplaced()
    best = bfs_optimum(s, limit=400_000)
    if best is not None:
        assert lb <= best


def test_walled_in_home_hole_needs_right_tubes_moved():
    # the '1' can be picked, but its only home (the centre) is walled in by right '2's:
    # filling it needs the two '2's of one of its patterns moved first
    from tube_planner_daemon.task.bounds import home_constraints

    s = TaskState.from_problem(problem(("main", "222./2.21/222.", "222./212./222.")))
    assert blocker_constraints(s) == []
    assert len(home_constraints(s)) == 1
    assert blocker_bound(s) == 2 and plan_lower_bound(s) == 3
    best = bfs_optimum(s)
    assert best is not None and best >= 3
