"""The footprint task planner: legal moves only, plans that arrange, digging, proofs, records."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from planner_scenes import rack_at, state_of

from tube_common.plan import HoleRef
from tube_planner_daemon.combined import CombinedPlanner
from tube_planner_daemon.footprint import FootprintFilter, footprint_for, frozen_tubes
from tube_planner_daemon.footprint_task import frozen_misplaced, plan_footprint_task
from tube_planner_daemon.grasps import load_grasp_table
from tube_planner_daemon.task import TaskStatus, WeightMap, is_legal

GOAL = "\n".join(["111.222.33"] * 5)
# A red and a purple tube, each next to the other type, in the red region's corner: each of the
# four has every grasp blocked by the other three (found in a random benchmark scene).
CLUSTER = "1......3..\n1.3.....23\n.3.23.....\n...322.3..\n23....2..."


@pytest.fixture(scope="module")
def footprint(cell, cfg, tube_types):
    grasps = {ch: load_grasp_table(t.name) for ch, t in tube_types.items()}
    rack = rack_at("main", 0.40)
    return footprint_for(cell.urdf_path, rack.rack_type, tube_types, grasps, cfg.motion.penetration_tolerance_m)


def _filt(state, footprint):
    return FootprintFilter(state.layout, {"main": footprint})


def _random_rows(rng: np.random.Generator, n: int) -> str:
    grid = ["."] * 50
    counts = {"1": 0, "2": 0, "3": 0}
    cap = {"1": 15, "2": 15, "3": 7}
    for h in rng.choice(50, size=n, replace=False):
        ch = str(int(rng.integers(1, 4)))
        if counts[ch] >= cap[ch]:
            ch = "1" if counts["1"] < cap["1"] else "2"
        counts[ch] += 1
        grid[int(h)] = ch
    return "\n".join("".join(grid[r * 10:(r + 1) * 10]) for r in range(5))


def _replay(state, filt, moves, records=None, simple_filters=False):
    """Replay ``moves`` checking each against the footprint, the records and (``simple_filters``)
    the spec's six filters; the end state."""
    s = state
    for move in moves:
        i, j = s.layout.index(move.src), s.layout.index(move.dst)
        assert not simple_filters or is_legal(s, move), move
        assert filt.move_ok(s.cells, i, j), move
        if records is not None:
            assert records.allows(s, move), move
        s = s.apply(move)
    return s


@settings(max_examples=30, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.integers(min_value=3, max_value=22))
def test_every_move_passes_the_footprint_and_a_solved_plan_arranges(footprint, seed, n):
    rng = np.random.default_rng(seed)
    state = state_of({"main": (_random_rows(rng, n), GOAL)})
    filt = _filt(state, footprint)
    result = plan_footprint_task(state, filt, timeout_s=20.0)
    assert result.status in (TaskStatus.SOLVED, TaskStatus.INFEASIBLE, TaskStatus.TIMEOUT), result.reason
    end = _replay(state, filt, result.moves)
    if result.solved:
        assert end.is_solved()
        assert result.n_moves == len(result.moves) >= result.lower_bound == state.misplaced()
    else:
        assert not result.moves and result.reason
    if frozen_misplaced(filt, state):
        assert result.status is TaskStatus.INFEASIBLE


def test_a_boxed_in_tube_is_dug_out_first(footprint):
    """A red tube in the blue region, boxed in by placed blue tubes: blues must step aside first."""
    rows = ".1........\n111.......\n121.......\n111.......\n.........."
    state = state_of({"main": (rows, GOAL)})
    filt = _filt(state, footprint)
    red = state.layout.index(HoleRef("main", 2, 1))
    assert not filt.pick_ok(state.cells, red)
    result = plan_footprint_task(state, filt, timeout_s=20.0)
    assert result.solved, result.reason
    assert result.n_moves > result.lower_bound == 1  # blues moved away (and back) first
    assert any(m.src == HoleRef("main", 2, 1) for m in result.moves)
    assert _replay(state, filt, result.moves).is_solved()


def test_a_fill_order_that_works_is_found_for_a_packed_region(footprint):
    """Eight purple tubes into the ten holes of columns 8-9: at most eight fit, in the right order."""
    rows = "3.3.3.3...\n..........\n3.3.3.3...\n..........\n.........."
    state = state_of({"main": (rows, GOAL)})
    filt = _filt(state, footprint)
    assert not frozen_tubes(filt, state.cells)
    result = plan_footprint_task(state, filt, timeout_s=30.0)
    assert result.solved, result.reason
    assert _replay(state, filt, result.moves).is_solved()


def test_a_frozen_cluster_is_proved_infeasible_and_named(footprint):
    state = state_of({"main": (CLUSTER, GOAL)})
    filt = _filt(state, footprint)
    frozen = {str(state.layout.holes[i]) for i in frozen_tubes(filt, state.cells)}
    assert frozen == {"main[2,3]", "main[2,4]", "main[3,3]", "main[3,4]"}
    for i in frozen_tubes(filt, state.cells):
        assert not filt.pick_ok(state.cells, i)
    result = plan_footprint_task(state, filt, timeout_s=5.0)
    assert result.status is TaskStatus.INFEASIBLE and result.expanded == 0
    assert "main[2,3]" in result.reason and "can never be picked" in result.reason
    # without the red tube at [3,4] the rest of the cluster comes apart
    loose = state_of({"main": (CLUSTER[:37] + "." + CLUSTER[38:], GOAL)})
    assert loose.tube_at(HoleRef("main", 3, 4)) is None
    assert not frozen_misplaced(_filt(loose, footprint), loose)


def test_records_are_honoured(footprint):
    rows = "2.........\n..........\n....1.....\n..........\n.........3"
    state = state_of({"main": (rows, GOAL)})
    filt = _filt(state, footprint)
    first = plan_footprint_task(state, filt, timeout_s=5.0)
    assert first.solved
    records = WeightMap()
    records.record_move_failure(state, first.moves[0], "place")
    again = plan_footprint_task(state, filt, weight_map=records, timeout_s=5.0)
    assert again.solved
    assert again.moves[0] != first.moves[0]
    assert _replay(state, filt, again.moves, records).is_solved()
    # a tube that can never be picked where it stands (a recorded pick failure, empty surroundings)
    records.record_move_failure(state, first.moves[0], "pick")
    stuck = plan_footprint_task(state, filt, weight_map=records, timeout_s=5.0)
    assert stuck.status is TaskStatus.INFEASIBLE and not stuck.moves


def test_bad_input_is_a_value(footprint):
    over = state_of({"main": ("3333333333\n3.........\n..........\n..........\n..........", GOAL)})
    res = plan_footprint_task(over, _filt(over, footprint), timeout_s=5.0)
    assert res.status is TaskStatus.INVALID and "type '3': 11 tubes but only 10 holes admit it" in res.reason
    ok = state_of({"main": ("1.........\n..........\n..........\n..........\n..........", GOAL)})
    res = plan_footprint_task(ok, _filt(ok, footprint), timeout_s=0.0)
    assert res.status is TaskStatus.INVALID and "must be positive" in res.reason


def test_the_combined_planner_reports_a_frozen_cluster_at_once(cell, cfg, tube_types):
    state = state_of({"main": (CLUSTER, GOAL)})
    with CombinedPlanner([rack_at("main", 0.40)], tube_types, cell, cfg) as planner:
        result = planner.plan(state)
    assert result.status == "infeasible" and not result.moves
    assert "can never pick the tubes at" in result.reason and "main[3,4]" in result.reason
    assert result.exploration["task_plans"] == 0


@settings(max_examples=15, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.integers(min_value=3, max_value=20))
def test_task_planner_with_a_footprint_weight_map_and_no_records_honours_the_footprint(footprint, seed, n):
    # the combined planner's fallback: plan_task with the footprint as a weight map. Its first
    # stage (the focused search with the simple filters) must consult that map even with no
    # records in it, or it plans moves the gripper cannot make.
    from tube_planner_daemon.footprint import FootprintWeightMap
    from tube_planner_daemon.task import plan_task

    rng = np.random.default_rng(seed)
    state = state_of({"main": (_random_rows(rng, n), GOAL)})
    filt = _filt(state, footprint)
    wm = FootprintWeightMap({"main": footprint})
    assert len(wm) == 0
    result = plan_task(state, weight_map=wm, timeout_s=10.0)
    end = _replay(state, filt, result.moves, simple_filters=True)
    if result.solved:
        assert end.is_solved()
