"""Plans through an empty buffer rack (buffer.py): legal, complete where the buffer is large
enough, and what the fast mode makes of them on the crowded benchmark racks."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tests.task.bench_racks import single_racks, with_buffer
from tests.task.test_task_sat import moves_of
from tests.task.test_task_search import problem, replay
from tube_common.problem import Problem
from tube_planner_daemon.task import TaskState, TaskStatus, plan_task
from tube_planner_daemon.task.buffer import buffer_slots, plan_with_buffer, plan_with_buffer_best
from tube_planner_daemon.task.frozen import frozen_mask
from tube_planner_daemon.task.search import capacity_problem
from tube_planner_daemon.task.state import pattern_masks


def buffered(main_state: str, main_goal: str, buffer_shape: tuple[int, int]) -> TaskState:
    rows, cols = buffer_shape
    empty = "/".join(["." * cols] * rows)
    return TaskState.from_problem(problem(("main", main_state, main_goal), ("buffer", empty, empty)))


def test_slots_are_the_even_rows_or_columns_and_always_open():
    five_by_ten = buffered("1.", "1.", (5, 10))
    slots = buffer_slots(five_by_ten)
    assert len(slots) == 30
    assert {five_by_ten.layout.holes[s].row for s in slots} == {0, 2, 4}
    tall = buffered("1.", "1.", (4, 3))  # even columns (8 holes) beat even rows (6)
    assert {tall.layout.holes[s].col for s in buffer_slots(tall)} == {0, 2}
    for start in (five_by_ten, tall):
        slots = buffer_slots(start)
        every = sum(1 << s for s in slots)
        for s in slots:  # some pattern of each slot holds no other slot: open whatever they hold
            assert any(not m & every for m in pattern_masks(start.layout, s))


def test_a_rack_is_a_buffer_only_if_empty_and_its_goal_admits_nothing():
    assert buffer_slots(TaskState.from_problem(problem(("main", "1.", "1."), ("buffer", "../..", "../.*")))) == ()
    assert buffer_slots(TaskState.from_problem(problem(("main", "1.", "1."), ("buffer", "1./..", "../..")))) == ()
    pairs, outcome = plan_with_buffer(TaskState.from_problem(problem(("main", "12", "21"))))
    assert (pairs, outcome) == ([], "no empty buffer rack (a rack whose goal is '.' everywhere)")
    assert plan_with_buffer_best(TaskState.from_problem(problem(("main", "12", "21")))) is None


def test_frozen_tubes_are_refused():
    start = buffered("1111/1112/1111/1111", "1111/1111/1111/1112", (4, 4))
    assert frozen_mask(start.layout, start.occupancy)  # a full 4x4 rack: only its corners can move
    assert plan_with_buffer(start)[1] == "some tubes outside the buffer can never move"


@st.composite
def racks_with_buffer(draw, big_buffer: bool):
    rows, cols = draw(st.integers(1, 3)), draw(st.integers(2, 4))
    types = "123"[: draw(st.integers(1, 3))]
    n = rows * cols
    goal = draw(st.lists(st.sampled_from(types + "*."), min_size=n, max_size=n))
    cells = draw(st.lists(st.sampled_from(types * 2 + "."), min_size=n, max_size=n))
    g = "/".join("".join(goal[r * cols:(r + 1) * cols]) for r in range(rows))
    s = "/".join("".join(cells[r * cols:(r + 1) * cols]) for r in range(rows))
    shape = (3, 8) if big_buffer else draw(st.sampled_from([(1, 2), (2, 2), (1, 3), (3, 3)]))
    start = buffered(s, g, shape)
    assume(not capacity_problem(start) and start.misplaced())
    return start


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(racks_with_buffer(big_buffer=True), st.integers(0, 3), st.sampled_from(["down", "up", "right", "left"]))
def test_with_a_slot_per_tube_every_rack_without_frozen_tubes_is_solved(start, seed, sweep):
    pairs, outcome = plan_with_buffer(start, seed=seed, sweep=sweep)
    tubes = start.occupancy.bit_count()
    assert len(buffer_slots(start)) >= tubes
    if frozen_mask(start.layout, start.occupancy):
        assert outcome == "some tubes outside the buffer can never move"
        return
    if outcome == "no final occupancy can be filled in any order":
        return  # the final state is chosen at random (50 tries); nothing was moved
    assert outcome == "solved"
    assert replay(start, moves_of(start, pairs)).is_solved()
    assert len(pairs) <= 2 * tubes  # each tube to the buffer and back at most


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(racks_with_buffer(big_buffer=False), st.integers(0, 3))
def test_with_a_small_buffer_every_move_is_legal_and_solved_means_solved(start, seed):
    pairs, outcome = plan_with_buffer(start, seed=seed)
    end = replay(start, moves_of(start, pairs))  # also the moves before the buffer filled up
    assert end.is_solved() == (outcome == "solved")


def benchmark_racks() -> list[Problem]:
    return [with_buffer(p) for p in single_racks(40)]


def test_every_crowded_benchmark_rack_without_frozen_tubes_is_built_through_the_buffer():
    """The 40-tube racks that the fast mode does not solve alone (2, 4, 5, 8, 10, 11); the other
    six have frozen misplaced tubes."""
    racks = benchmark_racks()
    for i, p in enumerate(racks):
        start = TaskState.from_problem(p)
        pairs = plan_with_buffer_best(start, tries=4)
        if i in (2, 4, 5, 8, 10, 11):
            assert pairs is not None, f"instance {i}"
            assert replay(start, moves_of(start, pairs)).is_solved()
        else:
            assert pairs is None and frozen_mask(start.layout, start.occupancy), f"instance {i}"


@pytest.mark.parametrize("instance", [2, 8])
def test_fast_mode_solves_crowded_racks_with_a_buffer(instance):
    p = benchmark_racks()[instance]
    res = plan_task(p, timeout_s=10.0)
    assert res.status is TaskStatus.SOLVED, res.reason
    start = TaskState.from_problem(p)
    assert replay(start, res.moves).is_solved()
    assert res.n_moves >= res.lower_bound
    buffer_holes = {h for h in start.layout.holes if h is not None and h.rack == "buffer"}
    assert any(m.dst in buffer_holes for m in res.moves)  # 40 tubes in 50 holes: it needs the buffer


def test_a_crowded_timeout_says_a_buffer_would_help():
    crowded = benchmark_racks()[2]
    alone = Problem(racks=crowded.racks[:1])
    res = plan_task(alone, max_expanded=300)
    assert res.status is TaskStatus.TIMEOUT
    assert res.reason.endswith("; 40 of 50 holes are full: an empty buffer rack beside it (goal '.' in every "
                               "hole) gives room for temporary placements"), res.reason
    for quiet in (crowded, problem(("main", "21/..", "12/.."))):  # a buffer already; a loose rack
        res = plan_task(quiet, max_expanded=1)
        assert res.status is TaskStatus.TIMEOUT and "buffer" not in res.reason, res.reason


def test_a_crowded_rack_without_a_plan_says_a_buffer_may_give_one():
    """45-tube instance 6: the racks alone have no plan (the search space is exhausted), with an
    empty buffer rack beside them one is found."""
    alone = single_racks(45, count=7)[6]
    res = plan_task(alone, timeout_s=10.0)
    assert res.status is TaskStatus.INFEASIBLE
    assert res.reason.startswith("no sequence of legal moves reaches the goal")
    assert res.reason.endswith("holes are full: with an empty buffer rack beside it (goal '.' in every hole) "
                               "a plan may exist"), res.reason
    res = plan_task(with_buffer(alone), timeout_s=10.0)
    assert res.status is TaskStatus.SOLVED, res.reason
    assert replay(TaskState.from_problem(with_buffer(alone)), res.moves).is_solved()
