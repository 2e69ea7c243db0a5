"""The combined planner end to end: valid paths, backward updates, the exploration record."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from tube_common.plan import Arm, GripperStep, HoleRef, JointPathStep, move_plan_from_dict
from tube_planner_daemon.combined import CombinedPlanner
from tube_planner_daemon.grasps import T_tube_tcp
from tube_planner_daemon.motion import ArmMotion, interpolate_path, tilt_of
from tube_planner_daemon.planning_world import PlanningWorld
from tube_planner_daemon.task import TaskMove

from planner_scenes import rack_at, state_of

ORDER = ["open", "approach", "descend_pick", "grip", "lift", "transit", "descend_place", "release", "retreat"]
HELD = {"lift", "transit", "descend_place"}


def test_default_scene_is_fully_planned(default_planned):
    planner, result, state = default_planned
    assert result.status == "solved", result.reason
    assert len(result.moves) >= state.misplaced()
    s = state
    for m in result.moves:
        s = s.apply(TaskMove(m.tube_type, m.from_hole, m.to_hole))
    assert s.is_solved()
    ids = [a["id"] for a in result.exploration["attempts"]]
    assert ids[0] == "TP1" and "GR1.0" in ids
    assert sum(1 for a in result.exploration["attempts"] if a["kind"] == "MP" and a["outcome"] == "success") == len(result.moves)


def test_steps_come_in_the_executive_order(default_planned):
    _, result, _ = default_planned
    for i, m in enumerate(result.moves):
        names = [s.name for s in m.steps]
        while names and names[0] == "home":
            names.pop(0)
        tail = names[len(ORDER):]
        assert names[:len(ORDER)] == ORDER
        assert all(n == "home" for n in tail) and (not tail or i == len(result.moves) - 1)
        grip = next(s for s in m.steps if s.name == "grip")
        assert isinstance(grip, GripperStep) and grip.expect_object and grip.command == "grip"


def test_every_path_is_within_limits_collision_free_and_upright(default_planned, cell, cfg, kin, tube_types):
    """Re-check every returned path in a fresh world, at the fine resolution, per step condition."""
    planner, result, state = default_planned
    world = PlanningWorld(cell, list(planner.world.racks.values()))
    motion = ArmMotion(world, kin, cfg, seed=99)
    q = {arm: np.asarray(cell.home_rad[arm]) for arm in Arm}
    occ = planner.occupancy(state)
    try:
        for m in result.moves:
            tube = tube_types[m.tube_type]
            T_tcp_tube = np.linalg.inv(T_tube_tcp(m.grasp))
            axis = T_tcp_tube[:3, 2].copy()
            for step in m.steps:
                if isinstance(step, GripperStep):
                    if step.name == "grip":
                        occ.pop(m.from_hole)
                    if step.name == "release":
                        occ[m.to_hole] = tube
                    continue
                wp = np.asarray(step.waypoints_rad)
                assert np.allclose(wp[0], q[step.arm], atol=1e-9), f"{step.name} does not start where the arm is"
                assert np.all(kin[step.arm].within_limits(wp))
                held = step.name in HELD and step.arm is m.arm
                world.detach()
                world.set_tubes(occ)
                for arm in Arm:
                    world.set_arm(arm, q[arm])
                world.set_gripper(m.arm, max(tube.diameter_m, tube.cap_diameter_m) if held else m.grasp.width_m)
                if held:
                    world.attach(m.arm, tube, T_tcp_tube)
                why = motion.check_path(step.arm, wp, axis if held else None)
                assert why == "", f"{m.from_hole}->{m.to_hole} {step.name}: {why}"
                if held:
                    dense = interpolate_path(wp, cfg.motion.check_step_rad)
                    assert np.max(tilt_of(kin[step.arm], dense, axis)) <= cfg.motion.max_tilt_rad + 1e-9
                if step.linear:
                    T = kin[step.arm].fk_batch(wp)
                    xy = T[:, :2, 3] - T[0, :2, 3]
                    assert np.max(np.hypot(xy[:, 0], xy[:, 1])) < 1e-3
                    assert abs(abs(T[-1, 2, 3] - T[0, 2, 3]) - planner.linear_m) < 1e-3
                    # the held tube's bottom clears the tallest cap before (after) any sideways motion
                    tallest = max(t.height_m for t in tube_types.values())
                    assert planner.linear_m >= max(cfg.motion.linear_length_m, tallest + cfg.motion.lift_clearance_m) - 1e-12
                q[step.arm] = wp[-1]
        assert all(np.allclose(q[a], cell.home_rad[a]) for a in Arm), "the plan ends at home"
    finally:
        world.close()


def test_json_is_the_plan_format_extended(default_planned):
    _, result, _ = default_planned
    d = json.loads(json.dumps(result.to_dict()))
    for key in ("status", "reason", "moves", "n_moves", "lower_bound", "optimal", "expanded", "time_s", "exploration"):
        assert key in d
    for mj, m in zip(d["moves"], result.moves):
        assert {"type", "from", "to", "arm", "grasp", "steps"} <= set(mj)
        back = move_plan_from_dict(mj)
        assert back.arm is m.arm and back.from_hole == m.from_hole and len(back.steps) == len(m.steps)


@pytest.fixture(scope="module")
def far_scene(cell, cfg, tube_types):
    """The first logical move goes to a rack out of the robot's reach; a reachable hole exists too."""
    racks = [rack_at("far", 0.95), rack_at("main", 0.40)]
    state = state_of({
        "far": (".........." * 1 + "\n" + "\n".join(["." * 10] * 4), "1........." + "\n" + "\n".join(["." * 10] * 4)),
        "main": ("\n".join(["." * 10] * 2 + ["....1....."] + ["." * 10] * 2),
                 "\n".join(["." * 10] * 4 + [".........1"])),
    })
    planner = CombinedPlanner(racks, tube_types, cell, cfg)
    yield planner, state
    planner.close()


def test_kinematically_impossible_first_move_forces_a_replan(far_scene):
    planner, state = far_scene
    result = planner.plan(state)
    attempts = {a["id"]: a for a in result.exploration["attempts"]}
    assert attempts["GR1.0"]["outcome"] == "failed"
    assert "far" in attempts["GR1.0"]["move"]
    for arm in attempts["GR1.0"]["detail"]["arms"]:
        assert arm["place"]["feasible"] == 0 and arm["place"]["ik_infeasible"] > 0
    assert "TP2" in attempts and result.exploration["reexplorations"] >= 1
    assert result.status == "solved", result.reason
    assert [str(m.to_hole) for m in result.moves] == ["main[4,9]"]
    assert result.moves[0].info["exploration"][0].startswith("GR2.")


def test_effort_is_bounded_and_the_failure_says_why(far_scene, cfg):
    planner, state = far_scene
    tight = dataclasses.replace(cfg, effort=dataclasses.replace(cfg.effort, max_task_plans=1))
    saved = planner.cfg
    planner.cfg = tight
    try:
        result = planner.plan(state)
    finally:
        planner.cfg = saved
    assert result.status == "failed"
    assert "gave up after 1 task plans" in result.reason and "far[0,0]" in result.reason


def test_incremental_mode_returns_the_first_move_first(default_planned):
    planner, full, state = default_planned
    seen = []
    result = planner.plan(state, max_moves=1, go_home=False, on_move=seen.append)
    assert result.status == "solved" and "incremental" in result.reason
    assert len(result.moves) == 1 and seen == list(result.moves)
    assert len(result.remaining) >= 1
    first = result.moves[0]
    assert (first.from_hole, first.to_hole) == (full.moves[0].from_hole, full.moves[0].to_hole)
    assert result.final_state == state.apply(TaskMove(first.tube_type, first.from_hole, first.to_hole))


def test_single_arm_policy_uses_only_that_arm(default_planned):
    planner, _, _ = default_planned
    state = state_of({"main": ("\n".join(["." * 10] * 4 + ["1........."]), "\n".join(["." * 10] * 4 + ["..1......."]))})
    for policy, arm in (("left", Arm.LEFT), ("right", Arm.RIGHT)):
        result = planner.plan(state, arm_policy=policy)
        assert result.status == "solved", result.reason
        assert all(m.arm is arm for m in result.moves)
        assert all(s.arm is arm for m in result.moves for s in m.steps if isinstance(s, JointPathStep) and s.name != "home")


BOXED_IN = {"main": ("....1.....\n..........\n..1.2.1...\n..........\n....1.....",
                     "1...1....1\n..........\n..1...1...\n..........\n1...1....2")}


def test_a_tube_boxed_in_by_tall_caps_is_planned_around_with_the_footprint(default_planned):
    """A short tube with tall tubes two holes away on four sides: the gripper's body would hit their
    caps. With the footprint filter the task planner moves the tall tubes first: no failed GR."""
    planner, _, _ = default_planned
    state = state_of(BOXED_IN)
    result = planner.plan(state)
    assert result.status == "solved", result.reason
    attempts = result.exploration["attempts"]
    assert all(a["outcome"] in ("success", "solved") for a in attempts), attempts
    assert attempts[0]["detail"]["footprint"] is True
    sources = [str(m.from_hole) for m in result.moves]
    red = sources.index("main[2,4]")
    assert {"main[0,4]", "main[4,4]"} <= set(sources[:red]), sources


def test_a_tube_boxed_in_by_tall_caps_is_freed_by_clearing_moves(default_planned):
    """Without the footprint filter: its pick fails in grasp reasoning; the planner moves a blocker
    away (a clearing move) and re-plans."""
    planner, _, _ = default_planned
    state = state_of(BOXED_IN)
    footprints, planner.footprints = planner.footprints, {}
    cfg = planner.cfg
    planner.cfg = dataclasses.replace(cfg, effort=dataclasses.replace(cfg.effort, keep_arm=False))
    try:
        result = planner.plan(state)
    finally:
        planner.footprints = footprints
        planner.cfg = cfg
    assert result.status == "solved", result.reason
    attempts = result.exploration["attempts"]
    assert attempts[1]["id"] == "GR1.0" and attempts[1]["outcome"] == "failed"
    assert attempts[1]["detail"]["arms"][0]["failure"] == "pick"
    clearing = [m for m in result.moves if m.info.get("clearing_for")]
    assert clearing and clearing[0].info["clearing_for"] == "2: main[2,4] -> main[4,9]"
    s = state
    for m in result.moves:
        s = s.apply(TaskMove(m.tube_type, m.from_hole, m.to_hole))
    assert s.is_solved()


def test_both_arms_keep_the_arm_of_the_last_move(default_planned):
    """Two tubes on opposite sides of the rack: by side, each arm takes one (an arm switch, the
    other arm home first); with ``keep_arm`` the arm of the first move makes the second too."""
    planner, _, _ = default_planned
    state = state_of({"main": ("1........1\n..........\n..........\n..........\n..........",
                               ".1......1.\n..........\n..........\n..........\n..........")})
    cfg = planner.cfg
    try:
        planner.cfg = dataclasses.replace(cfg, effort=dataclasses.replace(cfg.effort, keep_arm=False))
        by_side = planner.plan(state)
        planner.cfg = dataclasses.replace(cfg, effort=dataclasses.replace(cfg.effort, keep_arm=True))
        kept = planner.plan(state)
    finally:
        planner.cfg = cfg
    assert by_side.status == kept.status == "solved"
    assert {m.arm for m in by_side.moves} == {Arm.LEFT, Arm.RIGHT}
    assert len(kept.moves) == 2 and kept.moves[0].arm is kept.moves[1].arm
    assert not any(isinstance(s, JointPathStep) and s.name == "home" for s in kept.moves[1].steps
                   if s.arm is not kept.moves[1].arm)


def test_a_continued_task_plan_is_checked_with_the_filter_that_made_it():
    from tube_common.problem import RackProblem
    from tube_planner_daemon.combined import _continued_plan
    from tube_planner_daemon.task import TaskMove, TaskState, WeightMap

    # the tube at [1,1] is walled in: no simple-filter pattern is free, so only a filter that
    # allows the pick (the footprint's, where the gripper fits) makes this plan legal
    state = TaskState.from_problem((RackProblem("main", None, ("111", "121", "111", "..."), ("111", "1.1", "111", ".2."), {}),))
    plan = (TaskMove("2", HoleRef("main", 1, 1), HoleRef("main", 3, 1)),)

    class Allows:  # stands in for a FootprintFilter that allows every move
        def move_ok(self, cells, s, d):
            return True

    assert _continued_plan(state, plan, WeightMap(), None) is None
    cont = _continued_plan(state, plan, WeightMap(), Allows())
    assert cont is not None and cont.moves == plan and cont.solved
    wm = WeightMap()
    wm.record_move_failure(state, plan[0], "pick")
    assert _continued_plan(state, plan, wm, Allows()) is None  # a recorded failure is never replayed
    wrong = (TaskMove("1", HoleRef("main", 1, 1), HoleRef("main", 3, 1)),)
    assert _continued_plan(state, wrong, WeightMap(), Allows()) is None  # not the tube standing there
