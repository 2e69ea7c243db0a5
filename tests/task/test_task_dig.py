"""Tests of tube_planner_daemon.task.dig: removal sets, refill orders, dig-out macro-moves."""

from __future__ import annotations

from itertools import combinations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tube_common.plan import HoleRef
from tube_planner_daemon.task import TaskMove, TaskState, WeightMap, accessible_mask, is_legal, plan_task
from tube_planner_daemon.task.dig import dig_out, refillable, removal_set
from tests.task.test_task_bounds import crowded_problems
from tests.task.test_task_search import problem, replay

# a 30-tube benchmark state where hill-climbing got stuck: the '2' at [2,8] is walled in by
# the full '3' region (columns 7-9), whose refill order matters
STUCK = ("1112222333/1.1.2..333/.113...323/..1....333/1......333", "1112222333/" * 4 + "1112222333")


def _moves(state: TaskState, seq):
    lay = state.layout
    out = []
    cells = bytearray(state.cells)
    for s, d in seq:
        out.append(TaskMove(chr(cells[s]), lay.holes[s], lay.holes[d]))
        cells[d], cells[s] = cells[s], ord(".")
    return out


def test_pickable_tube_needs_no_removal():
    s = TaskState.from_problem(problem(("main", "1../.../..2", "2**/***/**1")))
    x = s.layout.index(HoleRef("main", 0, 0))
    assert removal_set(s.layout, s.occupancy, x) == []


def test_removal_order_peels_and_opens_the_target():
    s = TaskState.from_problem(problem(("main", *STUCK)))
    lay = s.layout
    x = lay.index(HoleRef("main", 2, 8))
    order = removal_set(lay, s.occupancy, x)
    assert order
    occ = s.occupancy
    for y in order:
        assert accessible_mask(lay, occ) >> y & 1  # each blocker can be picked in turn
        occ &= ~(1 << y)
    assert accessible_mask(lay, occ) >> x & 1


def test_refillable():
    s = TaskState.from_problem(problem(("main", "111/111/111", "***/***/***")))
    lay = s.layout
    full = s.occupancy
    centre = 1 << lay.index(HoleRef("main", 1, 1))
    corner = 1 << lay.index(HoleRef("main", 0, 0))
    assert refillable(lay, full, corner)  # a corner is always open
    assert not refillable(lay, full, centre)  # the centre alone cannot be filled last
    assert refillable(lay, full, full)  # the whole rack fills from the centre outwards


def test_dig_out_frees_the_walled_in_tube_and_the_plan_completes():
    s = TaskState.from_problem(problem(("main", *STUCK)))
    seqs = dig_out(s.layout, s.cells, WeightMap().compiled(s), False)
    assert seqs
    for seq in seqs:
        t = replay(s, _moves(s, seq))  # every move legal in turn
        assert t.misplaced() < s.misplaced() + len(seq)
        last_src, last_dst = seq[-1]
        assert not s.layout.admits(last_src, chr(s.cells[last_src]))
        assert s.layout.admits(last_dst, chr(s.cells[last_src]))
    res = plan_task(s, timeout_s=60)
    assert res.solved and replay(s, res.moves).is_solved()


def test_dig_out_honours_records():
    s = TaskState.from_problem(problem(("main", *STUCK)))
    seq = dig_out(s.layout, s.cells, WeightMap().compiled(s), False)[0]
    first = _moves(s, seq)[0]
    wm = WeightMap()
    wm.record_move_failure(s, first, "pick")
    for seq2 in dig_out(s.layout, s.cells, wm.compiled(s), True):
        state = s
        for m in _moves(s, seq2):
            assert wm.allows(state, m)
            state = state.apply(m)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(crowded_problems())
def test_removal_sets_are_smallest_and_dig_outs_legal(p):
    s = TaskState.from_problem(p)
    lay = s.layout
    occ = s.occupancy
    tubes = [i for i in range(len(s.cells)) if occ >> i & 1]
    for x in tubes:
        order = removal_set(lay, occ, x)
        if order is None:
            continue
        # brute force: no smaller set of other tubes that can be picked one by one opens x
        for k in range(len(order)):
            for combo in combinations([t for t in tubes if t != x], k):
                r = sum(1 << y for y in combo)
                if refillable(lay, occ, r):  # peelable from occ (the same monotone peel)
                    assert not accessible_mask(lay, occ & ~r) >> x & 1
    for seq in dig_out(lay, s.cells, WeightMap().compiled(s), False):
        state = s
        for m in _moves(s, seq):
            assert is_legal(state, m)
            state = state.apply(m)
