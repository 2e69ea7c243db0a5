"""Grasp reasoning on crafted scenes: boxed-in tubes have no grasp, open ones have some."""

from __future__ import annotations

import numpy as np
import pytest

from tube_common.plan import Arm, HoleRef
from tube_planner_daemon.grasp_reasoning import Outcome, check_pose, reason_grasps
from tube_planner_daemon.grasps import load_grasp_table
from tube_planner_daemon.planning_world import PlanningWorld

from planner_scenes import rack_at


@pytest.fixture(scope="module")
def world(cell):
    w = PlanningWorld(cell, [rack_at("main", 0.40)])
    yield w
    w.close()


def _ready(kin, cfg, world, arm):
    """A downward configuration above the rack, as the combined planner seeds its IK."""
    from tube_planner_daemon.transforms import make_transform, rot_x

    T = world.racks["main"].T_world_rack @ make_transform(rot_x(np.pi), (0.0, 0.0, 0.12))
    res = kin[arm].ik(T, np.asarray(world.q[arm]), cfg.ik, np.random.default_rng(1))
    assert res.success
    return res.q_rad


# (description, tube type at the centre, neighbours' type or None, expected: some feasible?)
CASES = [
    ("short tube boxed in by tall ones on all 8 sides", "2", "1", False),
    ("tall tube boxed in by tall ones on all 8 sides", "1", "1", False),
    ("short tube with all neighbours empty", "2", None, True),
    ("tall tube with all neighbours empty", "1", None, True),
]


@pytest.mark.parametrize("what, centre, neighbour, expect", CASES, ids=[c[0] for c in CASES])
def test_boxed_in_tube_has_no_grasp_open_one_has_some(world, kin, cfg, tube_types, what, centre, neighbour, expect):
    hole = HoleRef("main", 2, 4)
    occ = {hole: tube_types[centre]}
    if neighbour is not None:
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    occ[HoleRef("main", 2 + dr, 4 + dc)] = tube_types[neighbour]
    cands = load_grasp_table(tube_types[centre].name)
    rng = np.random.default_rng(2)
    for arm in Arm:
        check = check_pose(world, kin[arm], cands, hole, occ, _ready(kin, cfg, world, arm), cfg.ik, rng)
        assert len(check.outcomes) == len(cands)
        assert bool(check.feasible_ids()) is expect, (arm, check.counts())
        for q, o in zip(check.q_rad, check.outcomes):
            assert (q is None) == (o is Outcome.IK_INFEASIBLE)


def test_common_grasps_share_a_ring_and_failure_stage_is_named(world, kin, cfg, tube_types):
    src, dst = HoleRef("main", 4, 0), HoleRef("main", 4, 9)
    tube = tube_types["1"]
    cands = load_grasp_table(tube.name)
    rng = np.random.default_rng(3)
    gr = reason_grasps(world, kin[Arm.LEFT], cands, tube, src, dst, {src: tube}, _ready(kin, cfg, world, Arm.LEFT),
                       cfg.ik, rng, max_pairs=3)
    assert gr.ok and gr.failure_stage == "" and 1 <= len(gr.pairs) <= 3
    for p in gr.pairs:
        assert cands[p.pick_id].ring == cands[p.place_id].ring
        assert gr.pick.outcomes[p.pick_id] is Outcome.FEASIBLE and gr.place.outcomes[p.place_id] is Outcome.FEASIBLE
    # Destination boxed in by tall tubes: nothing feasible at place.
    occ = {HoleRef("main", 3, 4 + dc): tube_types["1"] for dc in (-1, 0, 1)}
    occ.update({HoleRef("main", 4, 4 + dc): tube_types["1"] for dc in (-1, 1)})
    gr = reason_grasps(world, kin[Arm.LEFT], cands, tube_types["2"], src, HoleRef("main", 4, 4),
                       {**occ, src: tube_types["2"]}, _ready(kin, cfg, world, Arm.LEFT), cfg.ik, rng, max_pairs=3)
    assert not gr.ok and gr.failure_stage == "place"
