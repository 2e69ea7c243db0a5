"""Tests of tube_planner_daemon.task.frozen: peeling, frozen tubes, dead holes, proofs of infeasibility."""

from __future__ import annotations

import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tube_common.plan import HoleRef
from tube_planner_daemon.task import TaskState, TaskStatus, accessible_mask, capacity_problem, plan_task
from tube_planner_daemon.task.frozen import dead_mask, frozen_mask, frozen_problem, peel_layers
from tests.task.test_task_search import bfs_optimum, problem, small_problems


def bit(state: TaskState, r: int, c: int) -> int:
    return 1 << state.layout.index(HoleRef("main", r, c))


def test_sparse_rack_has_no_frozen_tubes():
    s = TaskState.from_problem(problem(("main", "1.2/.../2.1", "***/***/***")))
    layers, frozen = peel_layers(s.layout, s.occupancy)
    assert frozen == 0 and len(layers) == 1 and layers[0] == s.occupancy
    assert frozen_problem(s) == ""


def test_full_rack_peels_from_the_corners():
    # a full 3x3 rack: the corners are pickable (their outer L is off the rack), then the edges, then the centre
    s = TaskState.from_problem(problem(("main", "111/111/111", "***/***/***")))
    layers, frozen = peel_layers(s.layout, s.occupancy)
    assert frozen == 0
    corners = bit(s, 0, 0) | bit(s, 0, 2) | bit(s, 2, 0) | bit(s, 2, 2)
    assert layers[0] == corners
    assert layers[1] == bit(s, 0, 1) | bit(s, 1, 0) | bit(s, 1, 2) | bit(s, 2, 1)
    assert layers[2] == bit(s, 1, 1)


def test_full_rack_interior_is_frozen_and_misplaced_frozen_tube_is_infeasible():
    # a full 4x5 rack: only the corners can ever move (their outer L is off the rack); once
    # they are out, no other tube has a pattern free of the 16 others
    state = "11111/11211/11111/11111"
    s = TaskState.from_problem(problem(("main", state, "*****/*****/*****/*****")))
    frozen = frozen_mask(s.layout, s.occupancy)
    corners = bit(s, 0, 0) | bit(s, 0, 4) | bit(s, 3, 0) | bit(s, 3, 4)
    assert frozen == s.occupancy & ~corners
    assert frozen_problem(s) == ""  # frozen, but every tube is admitted where it stands
    s2 = TaskState.from_problem(problem(("main", state, "*****/**1**/*****/*****")))
    why = frozen_problem(s2)
    assert why.startswith("tube '2' at main[1,2] can never be picked")
    for optimal in (False, True):
        res = plan_task(s2, optimal=optimal)
        assert res.status is TaskStatus.INFEASIBLE and res.reason == why and res.expanded == 0


def test_dead_hole_and_movable_capacity():
    # a full 5x5 rack around an empty centre: the 20 non-corner tubes are frozen and the centre
    # can never receive a tube, so the '2' in a corner can never reach the only hole admitting it
    s = TaskState.from_problem(problem(("main", "21111/11111/11.11/11111/11111", "11111/11111/11211/11111/11111")))
    frozen = frozen_mask(s.layout, s.occupancy)
    assert frozen.bit_count() == 20
    assert dead_mask(s.layout, s.occupancy, frozen) == bit(s, 2, 2)
    why = frozen_problem(s)
    assert why == "type '2': 1 movable tubes but only 0 holes admitting it can ever be reached (20 tubes can never move)"
    assert plan_task(s).status is TaskStatus.INFEASIBLE
    assert bfs_optimum(s) is None


def walk(state: TaskState, rng: random.Random, steps: int):
    for _ in range(steps):
        moves = state.legal_moves()
        if not moves:
            return
        state = state.apply(rng.choice(moves))
        yield state


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems(max_rows=4, max_cols=5), st.integers(0, 10**6))
def test_frozen_tubes_never_move_on_random_walks(p, seed):
    s = TaskState.from_problem(p)
    frozen = frozen_mask(s.layout, s.occupancy)
    dead = dead_mask(s.layout, s.occupancy, frozen)
    for t in walk(s, random.Random(seed), 40):
        occ = t.occupancy
        assert occ & frozen == frozen  # every frozen tube still stands ...
        assert all(t.cells[i] == s.cells[i] for i in range(len(s.cells)) if frozen >> i & 1)  # ... unmoved
        assert not occ & dead  # dead holes stay empty
        assert not accessible_mask(t.layout, occ) & frozen  # and none is pickable


@st.composite
def dense_problems(draw):
    """Crowded 4x4 / 4x5 racks (at most three empty holes), two types, goals with '*' and '.'."""
    rows, cols = 4, draw(st.integers(4, 5))
    n = rows * cols
    empties = set(draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=3)))
    cells = [("." if i in empties else draw(st.sampled_from("12"))) for i in range(n)]
    goal = [draw(st.sampled_from("12**")) for _ in range(n)]
    g = "/".join("".join(goal[r * cols : (r + 1) * cols]) for r in range(rows))
    s = "/".join("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))
    return problem(("main", s, g))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(st.one_of(small_problems(), dense_problems()))
def test_frozen_proof_agrees_with_brute_force(p):
    s = TaskState.from_problem(p)
    if frozen_problem(s) and not capacity_problem(s):
        assert bfs_optimum(s, limit=400_000) is None
