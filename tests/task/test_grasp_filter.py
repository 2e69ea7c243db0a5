"""Tests of task.grasp_filter (SimpleFilter: the six simple filters as grasps) and of the focused
search (task.focused) with it, the first stage of plan_task's default mode."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tube_planner_daemon.task import (TaskMove, TaskState, TaskStatus, WeightMap, accessible_mask, frozen_mask, is_legal,
                                      plan_task)
from tube_planner_daemon.task.focused import plan_focused
from tube_planner_daemon.task.grasp_filter import GraspFilter, SimpleFilter, frozen_tubes
from tube_planner_daemon.task.state import _bits

from test_task_search import bfs_optimum, problem, replay, small_problems


def _racks(draw, n_racks: int):
    out = []
    for r in range(n_racks):
        rows, cols = draw(st.integers(1, 4)), draw(st.integers(1, 5))
        cells = "/".join("".join(draw(st.lists(st.sampled_from("12.."), min_size=cols, max_size=cols)))
                         for _ in range(rows))
        out.append((f"r{r}", cells, "/".join("*" * cols for _ in range(rows))))
    return out


@st.composite
def states(draw):
    return TaskState.from_problem(problem(*_racks(draw, draw(st.integers(1, 2)))))


@settings(max_examples=150, deadline=None)
@given(states())
def test_simple_filter_allows_exactly_the_legal_moves(state):
    # one or two racks: every pick and every move the filter allows is legal, and back
    filt = SimpleFilter(state.layout)
    lay = state.layout
    tubes = [i for i, h in enumerate(lay.holes) if h is not None and state.cells[i] != ord(".")]
    empties = [i for i, h in enumerate(lay.holes) if h is not None and state.cells[i] == ord(".")]
    for s in tubes:
        ch = chr(state.cells[s])
        mask = filt.place_mask(state.cells, s)
        # the tables (used for blockers) answer as the bitboards (used for the moves)
        k = state.cells[s]
        assert GraspFilter.free(filt, state.cells, s, k) == filt.free(state.cells, s, k)
        for d in empties:
            assert GraspFilter.free(filt, state.cells, d, k, s) == filt.free(state.cells, d, k, skip=s)
            assert GraspFilter.move_ok(filt, state.cells, s, d) == filt.move_ok(state.cells, s, d)
        for d in empties:
            legal = is_legal(state, TaskMove(ch, lay.holes[s], lay.holes[d]))
            assert filt.move_ok(state.cells, s, d) == legal == bool(mask >> d & 1)
        # a pick needs one open pattern, as the spec's table
        acc = accessible_mask(lay, state.occupancy)
        assert filt.pick_ok(state.cells, s) == bool(acc >> s & 1)
        assert mask == 0 or filt.pick_ok(state.cells, s)
        for t in tubes:
            for d in empties:
                if t != s:
                    c = bytearray(state.cells)
                    c[d], c[s] = c[s], ord(".")
                    assert filt.free_after(state.cells, t, s, d) == filt.free(bytes(c), t, state.cells[t])
    # the frozen tubes are frozen.py's
    assert set(frozen_tubes(filt, state.cells)) == set(_bits(frozen_mask(lay, state.occupancy)))
    # ... and the table-driven peel (what the footprint filter uses) agrees
    assert set(GraspFilter.frozen(filt, state.cells)) == set(frozen_tubes(filt, state.cells))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems(max_rows=3, max_cols=4))
def test_focused_search_with_the_simple_filters_plans_legal_moves(p):
    state = TaskState.from_problem(p)
    res = plan_focused(state, SimpleFilter(state.layout), timeout_s=10.0)
    if res.status is TaskStatus.SOLVED:
        assert replay(state, res.moves).is_solved()
        assert res.n_moves >= res.lower_bound
    elif res.status is TaskStatus.INFEASIBLE and "can never be picked" in res.reason:
        assert bfs_optimum(state) is None  # a proof is a proof
    # an exhausted focused search is not a proof: plan_task still decides
    full = plan_task(p, timeout_s=10.0)
    if res.status is TaskStatus.SOLVED:
        assert full.status is TaskStatus.SOLVED and full.n_moves <= res.n_moves


def test_focused_search_honours_recorded_failures():
    p = problem(("main", "1.2./..../....", "2.1./..../...."))
    state = TaskState.from_problem(p)
    first = plan_focused(state, SimpleFilter(state.layout), timeout_s=5.0)
    assert first.status is TaskStatus.SOLVED
    wm = WeightMap()
    wm.record_move_failure(state, first.moves[0], "pair")
    again = plan_focused(state, SimpleFilter(state.layout), weight_map=wm, timeout_s=5.0)
    assert again.status is TaskStatus.SOLVED and replay(state, again.moves).is_solved()
    assert again.moves[0] != first.moves[0]
    # plan_task, whose first stage this is, never proposes it either
    res = plan_task(state, weight_map=wm, timeout_s=5.0)
    assert res.solved and res.moves[0] != first.moves[0]


def test_separation_is_planned_by_the_first_stage():
    p = problem(("source", "12./2.1/.21", "111/111/111"), ("target", ".../.../...", "222/222/222"))
    state = TaskState.from_problem(p)
    res = plan_focused(state, SimpleFilter(state.layout), timeout_s=5.0)
    assert res.status is TaskStatus.SOLVED and res.n_moves >= res.lower_bound == 3
    assert replay(state, res.moves).is_solved()
    best = bfs_optimum(state)
    full = plan_task(p)
    assert full.solved and best <= full.n_moves <= res.n_moves
    if full.optimal:
        assert full.n_moves == best


def test_focused_search_looks_at_the_clock_at_every_expansion(monkeypatch):
    # round 14: on crowded racks one expansion takes up to ~0.1 s, and a check every 32 expansions
    # let a 0.5 s share run 1 s. A clock that advances 10 ms per reading: a 50 ms budget ends
    # after a handful of expansions, never 32
    from tests.task.bench_racks import single_racks
    import tube_planner_daemon.task.focused as focused

    class Clock:
        now = 0.0

        def monotonic(self) -> float:
            self.now += 0.01
            return self.now

    state = TaskState.from_problem(single_racks(40)[2])  # crowded, not solved by the focused search
    monkeypatch.setattr(focused, "time", Clock())
    res = plan_focused(state, SimpleFilter(state.layout), timeout_s=0.05)
    assert res.status is TaskStatus.TIMEOUT
    assert 0 < res.expanded <= 8
