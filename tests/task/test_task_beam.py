"""The compiled beam search (beam.py): its filters equal the package's, its plans are legal and
reach the goal, it finds none where none exists, and what the fast mode makes of it."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.task.bench_racks import single_racks
from tests.task.test_task_sat import bfs_hold, hold_goals, holds, moves_of
from tests.task.test_task_search import bfs_optimum, problem, replay, small_problems
from tube_common.errors import StateError
from tube_planner_daemon.task import TaskState, plan_task
from tube_planner_daemon.task.beam import (acc, beam_plan, beam_search, beam_supported, deep_guide, expand, guide,
                                           hold_plan, insert_all, masks)
from tube_planner_daemon.task.sat import HoldGoal
from tube_planner_daemon.task.search import _beam_wanted
from tube_planner_daemon.task.state import accessible_mask


@settings(max_examples=200, deadline=None)
@given(rows=st.integers(1, 8), cols=st.integers(2, 8), data=st.data())
def test_the_compiled_filter_equals_the_packages_on_every_hole(rows, cols, data):
    full = data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))
    s = "/".join("".join("1" if full[r * cols + c] else "." for c in range(cols)) for r in range(rows))
    state = TaskState.from_problem(problem(("main", s, s.replace("1", "*"))))
    lay = state.layout
    occ = sum(1 << (r * cols + c) for r in range(rows) for c in range(cols) if full[r * cols + c])
    got = int(acc(np.uint64(occ), *masks(rows, cols)))
    want = accessible_mask(lay, state.occupancy)
    for r in range(rows):
        for c in range(cols):
            padded = lay.bases[0] + (r + 1) * lay.stride + c + 1
            assert (got >> (r * cols + c) & 1) == (want >> padded & 1), (r, c, s)


@settings(max_examples=100, deadline=None)
@given(rows=st.integers(2, 6), cols=st.integers(2, 8), data=st.data())
def test_one_layer_gives_every_new_child_once_and_leaves_the_layer_table_empty(rows, cols, data):
    # the per-layer table is emptied entry by entry (forget_all), not cleared: check that it is empty
    # after every layer and that the children are exactly the distinct states one legal move away
    n = rows * cols
    kinds = data.draw(st.lists(st.sampled_from(".12"), min_size=n, max_size=n))
    K = 2
    beam = np.zeros((1, K), np.uint64)
    for i, ch in enumerate(kinds):
        if ch != ".":
            beam[0, int(ch) - 1] |= np.uint64(1 << i)
    A = np.zeros(K, np.uint64)  # no goal holes: every tube misplaced
    table = np.zeros(1 << 12, np.uint64)
    layer = np.zeros(1 << 12, np.uint64)
    board = masks(rows, cols)
    ch, hs, par, mv, score, mis = expand(beam, A, *board, table, layer, 1 << 10)
    assert not layer.any()
    occ = int(beam[0, 0] | beam[0, 1])
    want = set()
    for s in range(n):
        if occ >> s & 1 and int(acc(np.uint64(occ), *board)) >> s & 1:
            after = occ & ~(1 << s)
            for d in range(n):
                if not after >> d & 1 and d != s and int(acc(np.uint64(after), *board)) >> d & 1:
                    want.add((s, d))
    got = {(int(a), int(b)) for a, b in mv}
    assert got == want and len(got) == len(mv)
    assert len(set(hs.tolist())) == len(hs) and (mis == bin(occ).count("1")).all()
    # seen states are not children again
    ch2, *_ = expand(beam, A, *board, table, layer, 1 << 10)
    insert_all(table, hs)
    ch3, *_ = expand(beam, A, *board, table, layer, 1 << 10)
    assert len(ch2) == len(ch) and len(ch3) == 0 and not layer.any()


@settings(max_examples=200, deadline=None)
@given(rows=st.integers(2, 7), cols=st.integers(2, 9), data=st.data())
def test_the_deep_guide_with_two_layers_is_the_fast_modes_and_grows_with_more(rows, cols, data):
    n, K = rows * cols, 3
    kinds = data.draw(st.lists(st.sampled_from(".123"), min_size=n, max_size=n))
    goal = data.draw(st.lists(st.sampled_from(".123*"), min_size=n, max_size=n))
    ch = np.zeros((1, K), np.uint64)
    A = np.zeros(K, np.uint64)
    for i in range(n):
        if kinds[i] != ".":
            ch[0, int(kinds[i]) - 1] |= np.uint64(1 << i)
        for k in range(K):
            if goal[i] in ("*", str(k + 1)):
                A[k] |= np.uint64(1 << i)
    occ = np.uint64(int(ch[0, 0] | ch[0, 1] | ch[0, 2]))
    buf = np.zeros(8, np.uint64)
    board = masks(rows, cols)
    mis, g2 = guide(ch, 0, A, occ, *board)
    assert (mis, g2) == deep_guide(ch, 0, A, occ, *board, 2, buf)
    assert mis == sum(1 for i in range(n) if kinds[i] != "." and goal[i] not in ("*", kinds[i]))
    last = mis
    for levels in range(1, 9):  # every misplaced tube and type costs at most one more per layer
        m, g = deep_guide(ch, 0, A, occ, *board, levels, buf)
        assert (m == mis and last <= g <= last + 2 * mis) if levels > 1 else g >= mis
        last = g
    if not mis:
        assert last == 0  # solved states score 0 at every depth, so the beam stops at them


def test_beam_levels_outside_one_to_eight_are_refused():
    start = TaskState.from_problem(problem(("main", "12./21./...", "21./12./...")))
    with pytest.raises(StateError, match="levels 9 outside 1..8"):
        beam_search(start, width=10, timeout_s=1.0, levels=9)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(p=small_problems(max_rows=3, max_cols=4), width=st.sampled_from([1, 4, 50]), levels=st.sampled_from([2, 3, 5]))
def test_beam_plans_are_legal_reach_the_goal_and_exist_only_where_bfs_finds_one(p, width, levels):
    start = TaskState.from_problem(p)
    pairs = beam_search(start, width=width, timeout_s=5.0, levels=levels).plan
    optimum = bfs_optimum(start)
    if start.is_solved():
        assert pairs == []
        return
    if pairs is None:
        return  # incomplete: proves nothing
    assert optimum is not None, "a plan for an unreachable goal"
    assert replay(start, moves_of(start, pairs)).is_solved()
    assert len(pairs) >= optimum


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(p=small_problems(max_rows=3, max_cols=4), width=st.sampled_from([1, 2]), keep=st.sampled_from([1, 3]))
def test_without_a_plan_the_beam_gives_legal_moves_to_its_nearest_states(p, width, keep):
    start = TaskState.from_problem(p)
    found = beam_search(start, width=width, timeout_s=5.0, keep=keep)
    assert found.plan == beam_plan(start, width=width, timeout_s=5.0)  # the same search
    if found.plan is not None:
        assert found.near == () and found.near_misplaced is None
        return
    assert len(found.near) <= keep
    if not found.near:
        # no state beyond the start: the start has no move at all
        assert found.near_misplaced is None and not replay(start, ()).legal_moves()
        return
    for moves in found.near:
        assert moves, "a nearest state is a state after at least one move"
        assert replay(start, moves_of(start, moves)).misplaced() == found.near_misplaced > 0


def test_a_wide_beam_finds_the_shortest_plan_of_a_small_rack():
    p = problem(("main", "12./21./...", "21./12./..."))
    start = TaskState.from_problem(p)
    pairs = beam_plan(start, width=1000, timeout_s=5.0)
    assert pairs is not None and len(pairs) == bfs_optimum(start)


def test_beam_only_for_one_rack_of_at_most_64_holes():
    two = TaskState.from_problem(problem(("a", "1.", "*."), ("b", "..", "..")))
    big = TaskState.from_problem(problem(("main", "/".join(["1" + "." * 8] * 8), "/".join(["*" * 9] * 8))))
    assert not beam_supported(two) and not beam_supported(big)
    assert not _beam_wanted(two) and not _beam_wanted(big)  # the fast mode's gate agrees
    with pytest.raises(StateError, match="one rack of at most 64 holes"):
        beam_plan(big, width=10, timeout_s=1.0)


def test_the_fast_mode_takes_the_beams_plan_on_a_35_tube_rack():
    """Instance 4 of the benchmark's 35-tube racks: the fast mode alone made 45 moves (round 11);
    with the beam's plan to beat, at most 36 (beam.py alone: 30-32, `bench/probe_beam.py`)."""
    p = single_racks(35)[4]
    res = plan_task(p, timeout_s=10.0)
    assert res.status.value == "solved"
    assert replay(TaskState.from_problem(p), res.moves).is_solved()
    assert res.n_moves <= 36, res.n_moves


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(hold_goals(), st.sampled_from([1, 3, 100000]))
def test_held_goals_by_the_beam_are_legal_and_as_short_as_bfs_when_it_is_wide(case, width):
    # build.py asks for held holes and one (hole, type) of any_of; a beam wider than any layer is BFS
    start, drawn = case
    if not drawn.any_of:
        return
    goal = HoldGoal(drawn.keep, drawn.any_of)
    best = bfs_hold(start, goal)
    pairs = hold_plan(start, goal.keep, goal.any_of, width=width, max_depth=8, timeout_s=5.0)
    if pairs is not None:
        assert best is not None, "a plan for an unreachable held goal"
        assert holds(replay(start, moves_of(start, pairs)), goal)  # legal moves, goal held
        assert len(pairs) >= best
    if width == 100000 and best is not None and best <= 8:
        assert pairs is not None and len(pairs) == best


def test_held_goal_misuse_and_absent_types():
    start = TaskState.from_problem(problem(("main", "12./21.", "***/***")))
    lay = start.layout
    hole = lambda r, c: (r + 1) * lay.stride + c + 1  # noqa: E731
    with pytest.raises(StateError, match="goal hole 0 is not a hole of the rack"):
        hold_plan(start, {0: ord("1")}, ((hole(0, 2), ord("1")),), width=10, max_depth=4, timeout_s=1.0)
    with pytest.raises(StateError, match="any_of must name"):
        hold_plan(start, {}, (), width=10, max_depth=4, timeout_s=1.0)
    assert hold_plan(start, {}, ((hole(0, 2), ord("7")),), width=10, max_depth=4, timeout_s=1.0) is None
    assert hold_plan(start, {hole(0, 0): ord("7")}, ((hole(0, 2), ord("1")),), width=10, max_depth=4,
                     timeout_s=1.0) is None
    # already held: no moves; the 2 at (0,1) to (0,0) while a 1 ends at (1,2): two moves (as SAT's test)
    assert hold_plan(start, {hole(0, 0): ord("1")}, ((hole(0, 1), ord("2")),), width=10, max_depth=4,
                     timeout_s=1.0) == []
    pairs = hold_plan(start, {hole(0, 0): ord("2")}, ((hole(1, 2), ord("1")),), width=1000, max_depth=4,
                      timeout_s=1.0)
    assert pairs is not None and len(pairs) == 2


def _traced_beam_first(monkeypatch, p, runs):
    """search._beam_first on ``p`` with ``runs``, and (levels, plan found, fewest misplaced) of
    every beam search it ran."""
    import tube_planner_daemon.task.beam as beam_module
    from tube_planner_daemon.task.search import _admissible_bound, _beam_first, _Expander
    from tube_planner_daemon.task.weights import WeightMap

    real, ran = beam_module.beam_search, []

    def traced(*args, **kw):
        out = real(*args, **kw)
        ran.append((kw["levels"], out.plan is not None, out.near_misplaced))
        return out

    monkeypatch.setattr(beam_module, "beam_search", traced)
    start = TaskState.from_problem(p)
    exp = _Expander(start, WeightMap())
    near: list = []
    plan = _beam_first(start, exp, _admissible_bound(start, exp), runs, deadline=time.monotonic() + 60.0,
                       timeout_s=60.0, near=near)
    return start, plan, ran, near


def test_the_deep_beam_run_follows_only_runs_that_stayed_over_two_tubes_away(monkeypatch):
    """Round 19: probe rack 4-11 (40 tubes, never planned by the two-layer runs; those end 10 and
    more tubes away) is planned by the three-layer run; on rack 3-2 (benchmark instance 2) the
    two-layer run comes within 1 tube, so the deep run is not tried (its nearest states there do
    not build, round 18)."""
    runs = ((2000, 0.1), (2000, 0.25, 3, 2))  # 6 s and 15 s: the deep run plans 4-11 in about 2 s
    start, plan, ran, near = _traced_beam_first(monkeypatch, single_racks(40, seed=4)[11], runs)
    assert [r[0] for r in ran] == [2, 3] and not ran[0][1] and ran[0][2] > 2
    assert ran[1][1] and plan is not None
    assert replay(start, moves_of(start, plan)).is_solved()
    start, plan, ran, near = _traced_beam_first(monkeypatch, single_racks(40, seed=3)[2], runs)
    assert [r[0] for r in ran] == [2] and ran[0][2] <= 2 and plan is None
    assert near and replay(start, moves_of(start, near[0])).misplaced() == ran[0][2]
