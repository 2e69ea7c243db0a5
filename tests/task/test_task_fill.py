"""Tests of tube_planner_daemon.task.fill: must-fill goal holes and whether some order fills them."""

from __future__ import annotations

from collections import deque

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tube_common.plan import HoleRef
from tube_planner_daemon.task import TaskState, TaskStatus, capacity_problem, plan_task
from tube_planner_daemon.task.fill import fill_shortfall, must_fill_mask, unfillable_mask
from tests.task.test_task_search import bfs_optimum, problem, small_problems
from tests.task.test_task_frozen import dense_problems


def bit(state: TaskState, r: int, c: int) -> int:
    return 1 << state.layout.index(HoleRef("main", r, c))


def parts(state: TaskState) -> tuple[int, int, dict[int, int]]:
    """(occupancy, misplaced, misplaced by type byte) of a state."""
    occ = mis = 0
    by_type: dict[int, int] = {}
    for i, b in enumerate(state.cells):
        if b != ord("."):
            occ |= 1 << i
            if not state.layout.admit[b] >> i & 1:
                mis |= 1 << i
                by_type[b] = by_type.get(b, 0) | 1 << i
    return occ, mis, by_type


def test_walled_in_last_hole_is_unfillable_and_a_corner_is_not():
    # goal columns 0-1 take all six 1s; one 1 still stands in column 2
    goal = "11./11./11."
    walled = TaskState.from_problem(problem(("main", "111/1.1/11.", goal)))
    occ, mis, by_type = parts(walled)
    fill = must_fill_mask(walled.layout, occ, by_type)
    assert fill == bit(walled, 1, 1)
    # in the final occupancy (1,1) has a filled neighbour in every pattern
    assert unfillable_mask(walled.layout, occ & ~mis, fill) == fill
    corner = TaskState.from_problem(problem(("main", ".11/111/111", goal)))
    occ, mis, by_type = parts(corner)
    fill = must_fill_mask(corner.layout, occ, by_type)
    assert fill == bit(corner, 0, 0)
    assert unfillable_mask(corner.layout, occ & ~mis, fill) == 0


def test_edge_row_is_fillable_but_a_row_between_full_rows_is_not():
    # a goal row along the rack's top edge: every hole keeps its vertical pattern open
    s = TaskState.from_problem(problem(("main", ".../111/...", "111/.../...")))
    occ, mis, by_type = parts(s)
    fill = must_fill_mask(s.layout, occ, by_type)
    assert fill == bit(s, 0, 0) | bit(s, 0, 1) | bit(s, 0, 2)
    assert unfillable_mask(s.layout, occ & ~mis, fill) == 0
    # a goal row between two rows that stay full, its two ends standing right already: at
    # the end each of its three empty holes has a tube in every pattern, however ordered
    s2 = TaskState.from_problem(problem(("main", "22222/1...1/22222/..111", "22222/11111/22222/.....")))
    occ, mis, by_type = parts(s2)
    fill = must_fill_mask(s2.layout, occ, by_type)
    assert fill == bit(s2, 1, 1) | bit(s2, 1, 2) | bit(s2, 1, 3)
    assert unfillable_mask(s2.layout, occ & ~mis, fill) == fill


def test_slack_means_nothing_must_be_filled():
    s = TaskState.from_problem(problem(("main", ".../1..", "111/...")))
    occ, _, by_type = parts(s)
    assert must_fill_mask(s.layout, occ, by_type) == 0
    assert fill_shortfall(s.layout, occ, by_type) == 0


def test_shortfall_counts_walled_in_holes_of_a_type_with_slack():
    # two free holes admit the misplaced 1 at (3,4), but tubes standing right wall both in
    goal = "1111../1111../1111../......"
    s = TaskState.from_problem(problem(("main", "1111../1.1.../1111../....1.", goal)))
    occ, mis, by_type = parts(s)
    assert must_fill_mask(s.layout, occ, by_type) == 0  # two holes for one tube: not tight
    assert fill_shortfall(s.layout, occ, by_type) == 1
    assert not _plan_keeping(s, occ & ~mis)
    # without the tube at (1,2), the hole (1,3) opens sideways
    s2 = TaskState.from_problem(problem(("main", "1111../1...../1111../....1.", goal)))
    occ, mis, by_type = parts(s2)
    assert fill_shortfall(s2.layout, occ, by_type) == 0
    assert _plan_keeping(s2, occ & ~mis)


def _plan_keeping(state: TaskState, fixed: int, limit: int = 60_000) -> bool:
    """True if breadth-first search finds a plan that never picks a tube of ``fixed``."""
    if state.is_solved():
        return True
    lay = state.layout
    seen = {state.cells}
    queue = deque([state])
    while queue and len(seen) < limit:
        s = queue.popleft()
        for m in s.legal_moves():
            if fixed >> lay.index(m.src) & 1:
                continue
            c = s.apply(m)
            if c.cells in seen:
                continue
            if c.is_solved():
                return True
            seen.add(c.cells)
            queue.append(c)
    return False


@st.composite
def tight_problems(draw):
    """Small racks whose tubes are the goal's own holes shuffled (every type exactly fills
    its region), some holes emptied: must-fill holes are common."""
    rows = draw(st.integers(2, 3))
    cols = draw(st.integers(2, 4))
    goal = draw(st.lists(st.sampled_from("112.*"), min_size=rows * cols, max_size=rows * cols))
    tubes = [g if g != "*" else draw(st.sampled_from("12")) for g in goal]
    tubes = [t if draw(st.integers(0, 5)) else "." for t in tubes]
    cells = draw(st.permutations(tubes))
    g = "/".join("".join(goal[r * cols : (r + 1) * cols]) for r in range(rows))
    c = "/".join("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))
    return problem(("main", c, g))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(st.one_of(small_problems(max_rows=3, max_cols=4), tight_problems()))
def test_unfillable_holes_force_a_right_tube_to_move(p):
    """Soundness: whenever must-fill holes are left unfillable or a type lacks live goal
    holes (a positive fill shortfall), no plan leaves every tube that stands right where it
    is (breadth-first search over the moves of the others)."""
    s = TaskState.from_problem(p)
    if capacity_problem(s):
        return
    occ, mis, by_type = parts(s)
    fill = must_fill_mask(s.layout, occ, by_type)
    assert fill & occ & ~mis == 0  # never a hole whose tube stands right
    short = fill_shortfall(s.layout, occ, by_type)
    if fill:
        assert short >= unfillable_mask(s.layout, occ & ~mis, fill).bit_count()
    if short:
        assert not _plan_keeping(s, occ & ~mis)


def test_goal_region_filled_in_order_on_a_crowded_rack():
    # a 24-tube rack whose type-3 region (columns 8-9) must end completely full: before the
    # must-fill guide, hill-climbing walled in the region's last holes and the search ran
    # past 60 s (59568 states); now it is solved within a few thousand expansions
    rows = (".3.123211.", "1..221.32.", "....233...", ".32....2.3", "..3.3...31")
    s = TaskState.from_problem(problem(("main", "/".join(rows), "/".join(["111.222.33"] * 5))))
    res = plan_task(s, max_expanded=5000, timeout_s=120)
    assert res.status is TaskStatus.SOLVED
    cur = s
    for m in res.moves:
        cur = cur.apply(m)
    assert cur.is_solved() and res.n_moves >= res.lower_bound


def test_end_fill_proof_names_the_hole_that_can_never_be_filled():
    from tube_planner_daemon.task import frozen_mask, frozen_problem, plan_task, TaskStatus
    from tube_planner_daemon.task.fill import end_fill_problem, forced_full_mask

    # 21 tubes for the 20 holes of rack 'a': it must end full, and a full 4x5 rack peels only
    # at its corners, so its empty interior hole can never be the last one filled
    p = problem(("a", "11111/1.111/11111/11111", "11111/11111/11111/11111"), ("b", "1", "."))
    s = TaskState.from_problem(p)
    assert forced_full_mask(s).bit_count() == 20
    assert frozen_problem(s) == ""  # not frozen: tubes next to the hole can move
    why = end_fill_problem(s, frozen_mask(s.layout, s.occupancy))
    assert why.startswith("goal hole a[1,1] must end holding a tube but can never be filled")
    res = plan_task(s)
    assert res.status is TaskStatus.INFEASIBLE and res.reason == why and res.expanded == 0
    assert bfs_optimum(s) is None
    # with the hole at a corner it is no proof (and a plan exists)
    q = TaskState.from_problem(problem(("a", ".1111/11111/11111/11111", "11111/11111/11111/11111"), ("b", "1", ".")))
    assert end_fill_problem(q, frozen_mask(q.layout, q.occupancy)) == ""
    assert plan_task(q).solved


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(st.one_of(small_problems(), dense_problems()))
def test_end_fill_proof_agrees_with_brute_force(p):
    from tube_planner_daemon.task import frozen_mask
    from tube_planner_daemon.task.fill import end_fill_problem

    s = TaskState.from_problem(p)
    if capacity_problem(s):
        return
    if end_fill_problem(s, frozen_mask(s.layout, s.occupancy)):
        assert bfs_optimum(s, limit=400_000) is None
