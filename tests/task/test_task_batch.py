"""Tests of task.batch (many boards in one int): the packed filter is the one-board filter, and
the expander's guides computed for all children at once are those of its one-child code."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from tube_planner_daemon.task import TaskState, WeightMap, accessible_mask
from tube_planner_daemon.task import search
from tube_planner_daemon.task.batch import BoardBatch

from test_task_search import problem


@st.composite
def rack_states(draw):
    """One or two racks up to 5x10, 2-3 tube types, goals with all of '.', '*' and types."""
    racks = []
    for r in range(draw(st.integers(1, 2))):
        rows, cols = draw(st.integers(1, 5)), draw(st.integers(1, 10))
        fill = draw(st.sampled_from(["12..", "123.", "1233..", "12", "1122."]))
        cells = "/".join("".join(draw(st.lists(st.sampled_from(fill), min_size=cols, max_size=cols)))
                         for _ in range(rows))
        goal = "/".join("".join(draw(st.lists(st.sampled_from("123*."), min_size=cols, max_size=cols)))
                        for _ in range(rows))
        racks.append((f"r{r}", cells, goal))
    return TaskState.from_problem(problem(*racks))


@settings(max_examples=200, deadline=None)
@given(st.lists(rack_states(), min_size=1, max_size=1).flatmap(
    lambda s: st.tuples(st.just(s[0]), st.lists(st.integers(0, 2**200), min_size=1, max_size=40))))
def test_packed_filter_equals_the_one_board_filter(args):
    state, seeds = args
    lay = state.layout
    batch = BoardBatch(lay)
    occs = [x & lay.real_mask for x in seeds]
    packed = batch.pack([o.to_bytes(batch.nbytes, "little") for o in occs])
    real = batch.replicate(lay.real_mask, len(occs))
    a0 = batch.accessible(packed, real)
    a1 = batch.accessible(packed & ~a0, real)
    low = (1 << batch.width) - 1
    for k, o in enumerate(occs):
        want0 = accessible_mask(lay, o)
        assert a0 >> (k * batch.width) & low == want0
        assert a1 >> (k * batch.width) & low == accessible_mask(lay, o & ~want0)
    # per-slot counts and the board of slot k
    counts = batch.popcounts(packed, len(occs))
    assert list(counts) == [o.bit_count() for o in occs]


@settings(max_examples=250, deadline=None)
@given(rack_states(), st.booleans(), st.sampled_from(["plain", "dig", "dig_dest", "dig_fill", "fill", "records"]),
       st.randoms(use_true_random=False))
def test_batched_guides_equal_the_one_child_guides(state, direct_only, mode, rnd):
    wm = WeightMap()
    if mode == "records":
        # failed picks, places and pairs of some legal moves (their 3x3 patterns also match
        # other children), with the fill term, as the combined planner's re-plans climb
        lay = state.layout
        moves = [mv for mv in state.legal_moves() if not lay.admits(lay.index(mv.src), mv.tube_type)]
        home = [mv for mv in moves if lay.admits(lay.index(mv.dst), mv.tube_type)]
        for move in rnd.sample(moves, min(len(moves), 3)):
            wm.record_move_failure(state, move, rnd.choice(["pick", "pair"]))
        for move in rnd.sample(home, min(len(home), 4)):  # failed places into goal holes
            wm.record_move_failure(state, move, "place")
    exp = search._Expander(state, wm)
    # the guides of the hill-climb (plain), of its digging steps (with or without destination
    # holes) and with the fill term of stuck climbs
    exp.dig = mode.startswith("dig")
    exp.dig_dest = mode == "dig_dest"
    exp.fill_weight = search._UNFILLABLE if mode.endswith("fill") or mode == "records" else 0
    cells = state.cells
    saved = search._BATCH_MIN
    try:
        search._BATCH_MIN = 1  # every state's children together
        batched = exp.children(cells, direct_only)
        search._BATCH_MIN = 10**9  # one child at a time
        single = exp.children(cells, direct_only)
    finally:
        search._BATCH_MIN = saved
    assert batched == single
    m = state.misplaced()
    if not direct_only and not exp.dig and not len(wm):  # one child per legal move (digging moves only
        # tubes near misplaced ones; records forbid some)
        assert len(single[1]) == len(state.legal_moves())
    for _s, _d, child, m1, guide in single[1]:
        assert m1 == TaskState(state.layout, child).misplaced() and guide >= m1
        if direct_only:  # a misplaced tube went home
            assert m1 == m - 1


def test_batched_guides_honour_a_place_record_on_the_only_open_goal_hole():
    # the '1' may end only in column 0, and a place there failed with this pattern: in every
    # child that leaves column 0's pattern as it was, its type counts as having no open hole
    state = TaskState.from_problem(problem(("r0", ".1..../......", "1...../......")))
    lay = state.layout
    move = next(m for m in state.legal_moves() if m.dst.col == 0 and m.dst.row == 0)
    wm = WeightMap()
    wm.record_move_failure(state, move, "place")
    exp = search._Expander(state, wm)
    saved = search._BATCH_MIN
    try:
        search._BATCH_MIN = 1
        batched = exp.children(state.cells)
        search._BATCH_MIN = 10**9
        single = exp.children(state.cells)
    finally:
        search._BATCH_MIN = saved
    assert batched == single
    home = lay.index(move.dst)
    # the recorded move itself is not proposed, and some child pays for the blocked goal hole
    assert all(d != home or s != lay.index(move.src) for s, d, *_ in single[1])
    plain = search._Expander(state, WeightMap()).children(state.cells)[1]
    assert any(g != pg for (*_, g), (*_, pg) in zip(single[1], [k for k in plain if k[1] != home]))
