"""The planner's private collision world."""

from __future__ import annotations

import numpy as np
import pytest

from tube_common.errors import SceneError
from tube_common.plan import Arm, HoleRef
from tube_planner_daemon.planning_world import PlanningWorld
from tube_planner_daemon.transforms import make_transform, rot_x

from planner_scenes import rack_at


@pytest.fixture(scope="module")
def world(cell):
    w = PlanningWorld(cell, [rack_at("main", 0.40)])
    yield w
    w.close()


def test_home_is_free_and_holes_lie_on_the_rack_floor(world):
    assert world.contacts(first_only=False) == []
    T = world.hole_pose(HoleRef("main", 0, 0))
    assert T[2, 3] == pytest.approx(world.racks["main"].rack_type.base_m)
    with pytest.raises(SceneError, match="no rack 'other'"):
        world.hole_pose(HoleRef("other", 0, 0))


def test_gripper_inside_the_rack_wall_collides_and_saved_restores(world, kin, cfg, tube_types):
    hole = HoleRef("main", 2, 4)
    rng = np.random.default_rng(0)
    # TCP pointing down, 5 mm above the rack floor: the fingers are inside the rack's walls.
    T = world.hole_pose(hole) @ make_transform(rot_x(np.pi), (0.0, 0.0, 0.005))
    res = kin[Arm.LEFT].ik(T, world.q[Arm.LEFT], cfg.ik, rng)
    assert res.success
    before = world.q[Arm.LEFT].copy()
    with world.saved():
        world.set_arm(Arm.LEFT, res.q_rad)
        world.set_gripper(Arm.LEFT, 0.04)
        hits = world.contacts(first_only=False)
        assert any("rack main" in (c.a, c.b) for c in hits)
    assert np.allclose(world.q[Arm.LEFT], before)
    assert not world.in_collision()


def test_tubes_are_added_and_removed(world, tube_types):
    holes = {HoleRef("main", 0, c): tube_types["1"] for c in range(3)}
    world.set_tubes(holes)
    assert set(world.tubes) == set(holes)
    world.set_tubes({})
    assert world.tubes == {}
