"""The gripper's footprint table: agreement with the planning world, the filter, the weight map, the proof."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from planner_scenes import rack_at, state_of

from tube_common.errors import ConfigError
from tube_common.plan import Arm
from tube_planner_daemon.combined import CombinedPlanner
from tube_planner_daemon.footprint import (
    WINDOW,
    FootprintFilter,
    FootprintWeightMap,
    footprint_for,
    gripper_urdf,
    packing_limit,
)
from tube_planner_daemon.grasp_reasoning import Outcome, check_pose
from tube_planner_daemon.grasps import load_grasp_table
from tube_planner_daemon.planning_world import PlanningWorld
from tube_planner_daemon.task import TaskMove, TaskState, WeightMap, plan_task

GOAL = "\n".join(["111.222.33"] * 5)


@pytest.fixture(scope="module")
def footprint(cell, cfg, tube_types):
    grasps = {ch: load_grasp_table(t.name) for ch, t in tube_types.items()}
    rack = rack_at("main", 0.40)
    return footprint_for(cell.urdf_path, rack.rack_type, tube_types, grasps, cfg.motion.penetration_tolerance_m)


def _random_rows(rng: np.random.Generator, n: int) -> str:
    grid = ["."] * 50
    for h in rng.choice(50, size=n, replace=False):
        grid[int(h)] = str(int(rng.integers(1, 4)))
    return "\n".join("".join(grid[r * 10:(r + 1) * 10]) for r in range(5))


def test_the_table_agrees_with_the_planning_world(cell, cfg, kin, tube_types, footprint):
    """Every candidate grasp reasoning finds feasible is free in the table, and every candidate the
    table blocks collides in the planning world (tubes placed at random, both arms)."""
    rack = rack_at("main", 0.40)
    grasps = {ch: load_grasp_table(t.name) for ch, t in tube_types.items()}
    rng = np.random.default_rng(11)
    compared = blocked_seen = 0
    with PlanningWorld(cell, [rack], cfg.motion.penetration_tolerance_m) as world:
        for _ in range(3):
            state = state_of({"main": (_random_rows(rng, 22), GOAL)})
            filt = FootprintFilter(state.layout, {"main": footprint})
            occ = {h: tube_types[ch] for h, ch in state.tubes()}
            for hole, ch in list(state.tubes())[:5]:
                free = filt.free(state.cells, state.layout.index(hole), ord(ch))
                for arm in Arm:
                    pc = check_pose(world, kin[arm], grasps[ch], hole, occ, np.asarray(cell.home_rad[arm]), cfg.ik, rng)
                    for g, outcome in enumerate(pc.outcomes):
                        in_table = bool(free >> g & 1)
                        if outcome is Outcome.FEASIBLE:
                            assert in_table, (hole, ch, g, arm)
                        if not in_table:
                            blocked_seen += 1
                            assert outcome is not Outcome.FEASIBLE
                        compared += 1
    assert compared > 1000 and blocked_seen > 100


def test_a_short_tube_between_tall_ones_has_no_free_grasp_until_a_blocker_goes(footprint):
    boxed = "....1.....\n..........\n..1.2.1...\n..........\n....1....."
    state = state_of({"main": (boxed, GOAL)})
    filt = FootprintFilter(state.layout, {"main": footprint})
    lay = state.layout
    red = lay.index(_h("main", 2, 4))
    assert not filt.pick_ok(state.cells, red)
    names = {str(lay.holes[j]) for j in filt.blockers(state.cells, red)}
    assert names == {"main[0,4]", "main[2,2]", "main[2,6]", "main[4,4]"}
    # one blocker gone is not enough; with the two in its column gone, grasps across the row are free
    one = state.apply(TaskMove("1", _h("main", 0, 4), _h("main", 0, 0)))
    assert not filt.pick_ok(one.cells, red)
    both = one.apply(TaskMove("1", _h("main", 4, 4), _h("main", 0, 9)))
    assert filt.pick_ok(both.cells, red)
    # alone in the rack, every grasp that clears the rack is free
    alone = state_of({"main": ("..........\n..........\n....2.....\n..........\n..........", GOAL)})
    assert filt.free(alone.cells, red, ord("2")) == footprint.tables["2"].valid


def _h(rack: str, r: int, c: int):
    from tube_common.plan import HoleRef

    return HoleRef(rack, r, c)


def test_the_window_covers_every_blocking_offset(footprint):
    for table in footprint.tables.values():
        for dr, dc in table.blocked:
            assert max(abs(dr), abs(dc)) < WINDOW, "a blocking neighbour at the window's edge: widen WINDOW"


@settings(max_examples=25, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.integers(min_value=4, max_value=16))
def test_the_task_planner_never_returns_a_move_the_footprint_forbids(footprint, seed, n):
    rng = np.random.default_rng(seed)
    state = state_of({"main": (_random_rows(rng, n), GOAL)})
    wm = FootprintWeightMap({"main": footprint})
    result = plan_task(state, weight_map=wm, timeout_s=5.0)
    filt = FootprintFilter(state.layout, {"main": footprint})
    s = state
    for move in result.moves:
        assert filt.move_ok(s.cells, s.layout.index(move.src), s.layout.index(move.dst)), move
        assert wm.allows(s, move)
        s = s.apply(move)
    if result.solved:
        assert s.is_solved()


def test_the_footprint_weight_map_keeps_records_and_copies(footprint):
    state = state_of({"main": ("1.........\n..........\n..........\n..........\n.........2", GOAL)})
    move = TaskMove("1", _h("main", 0, 0), _h("main", 0, 1))
    records = WeightMap()
    records.record_move_failure(state, move, "pick")
    wm = FootprintWeightMap({"main": footprint}, records)
    assert len(wm) == 1 and not wm.allows(state, move)
    assert wm.copy().to_dict() == records.to_dict() and wm.records() == records
    other = TaskMove("2", _h("main", 4, 9), _h("main", 4, 5))
    assert wm.allows(state, other)


def test_packing_limit_proves_a_full_block_cannot_be_built(footprint):
    """Ten purple tubes for the ten holes of columns 8-9: the last ones would go between
    neighbours that block every grasp."""
    rows = "3333333333\n..........\n..........\n..........\n.........."
    state = state_of({"main": (rows, GOAL)})
    limit = packing_limit(FootprintFilter(state.layout, {"main": footprint}), state)
    assert limit is not None
    ch, n, holes, most = limit
    assert (ch, n, holes) == ("3", 10, 10) and most < 10
    few = state_of({"main": ("333.......\n..........\n..........\n..........\n..........", GOAL)})
    assert packing_limit(FootprintFilter(few.layout, {"main": footprint}), few) is None


def test_the_combined_planner_reports_an_unbuildable_goal_at_once(cell, cfg, tube_types):
    rows = "3333333333\n..........\n..........\n..........\n.........."
    state = state_of({"main": (rows, GOAL)})
    with CombinedPlanner([rack_at("main", 0.40)], tube_types, cell, cfg) as planner:
        result = planner.plan(state)
    assert result.status == "infeasible"
    assert "cannot arrange 10 tubes of type 3 (purple_cap_15x90) in the 10 holes" in result.reason
    assert result.exploration["task_plans"] == 0 and not result.moves


def test_gripper_urdf_is_rooted_at_the_tcp_and_names_missing_parts(cell, tmp_path):
    text = gripper_urdf(cell.urdf_path)
    assert '<link name="tcp">' in text and "gripper_r_finger_r" in text and "gripper_r_finger_l" in text
    assert "<mimic" not in text
    broken = tmp_path / "broken.urdf"
    broken.write_text('<robot name="x"><link name="yumi_link_7_r"/></robot>')
    with pytest.raises(ConfigError, match="gripper_r_base"):
        gripper_urdf(broken)
