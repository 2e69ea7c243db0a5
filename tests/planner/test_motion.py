"""Linear segments, OMPL constrained transits with the tube upright, and the fine re-check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.plan import Arm, HoleRef
from tube_planner_daemon.grasps import T_tube_tcp, load_grasp_table
from tube_planner_daemon.motion import ArmMotion, TiltConstraint, interpolate_path, tilt_of
from tube_planner_daemon.planning_world import PlanningWorld

from planner_scenes import rack_at


@settings(max_examples=50, deadline=None)
@given(st.lists(st.lists(st.floats(-3, 3), min_size=7, max_size=7), min_size=2, max_size=5), st.floats(0.005, 0.5))
def test_interpolation_keeps_waypoints_and_bounds_the_step(wps, step):
    wp = np.array(wps)
    dense = interpolate_path(wp, step)
    assert np.all(np.max(np.abs(np.diff(dense, axis=0)), axis=1) <= step + 1e-9)
    for q in wp:
        assert np.min(np.max(np.abs(dense - q), axis=1)) < 1e-12


def test_tilt_constraint_jacobian_matches_finite_differences(kin):
    k = kin[Arm.LEFT]
    rng = np.random.default_rng(0)
    c = TiltConstraint(k, np.array([0.0, 0.0, -1.0]), math.radians(5.0))
    found = 0
    while found < 3:
        q = rng.uniform(k.lower_rad, k.upper_rad)
        f = np.zeros(1)
        c.function(q, f)
        if f[0] <= 0.05:
            continue
        found += 1
        J = np.zeros((1, 7))
        c.jacobian(q, J)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = 1e-6
            f2 = np.zeros(1)
            c.function(q + dq, f2)
            assert (f2[0] - f[0]) / 1e-6 == pytest.approx(J[0, i], abs=1e-4)


@pytest.fixture(scope="module")
def held_setup(cell, cfg, kin, tube_types):
    """Left arm holding a tube lifted out of main[4,1]; target above main[0,8]."""
    world = PlanningWorld(cell, [rack_at("main", 0.40)])
    motion = ArmMotion(world, kin, cfg, seed=11)
    tube = tube_types["1"]
    cands = load_grasp_table(tube.name)
    g = cands[0].spec
    rng = np.random.default_rng(1)
    src, dst = HoleRef("main", 4, 1), HoleRef("main", 0, 8)
    ends = []
    seed = np.array([0.0, -1.0, 0.0, 0.5, 0.0, 0.7, 0.0])
    for hole in (src, dst):
        T = world.hole_pose(hole) @ T_tube_tcp(g)
        T[2, 3] += cfg.motion.linear_length_m
        res = kin[Arm.LEFT].ik(T, seed, cfg.ik, rng)
        assert res.success
        seed = res.q_rad
        ends.append(res.q_rad)
    T_tcp_tube = np.linalg.inv(T_tube_tcp(g))
    world.set_gripper(Arm.LEFT, tube.diameter_m)
    world.attach(Arm.LEFT, tube, T_tcp_tube)
    yield world, motion, ends, T_tcp_tube[:3, 2].copy()
    world.close()


def test_ompl_constrained_transit_holds_the_tilt_and_is_collision_free(held_setup, kin, cfg):
    world, motion, (qa, qb), axis = held_setup
    ok, why, path = motion._ompl(Arm.LEFT, qa, qb, axis, 5.0)  # OMPL itself, not the direct shortcut
    assert ok, why
    assert np.allclose(path[0], qa) and np.allclose(path[-1], qb)
    k = kin[Arm.LEFT]
    dense = interpolate_path(path, cfg.motion.check_step_rad)
    assert np.all(k.within_limits(dense))
    assert np.max(tilt_of(k, dense, axis)) <= cfg.motion.max_tilt_rad + 1e-9
    assert motion.check_path(Arm.LEFT, path, axis) == ""


def test_transit_reports_an_invalid_goal(held_setup, kin, cfg):
    world, motion, (qa, qb), axis = held_setup
    tilted = qb.copy()
    tilted[5] += 1.0  # wrist bend: the tube leans far over
    assert tilt_of(kin[Arm.LEFT], tilted[None], axis)[0] > cfg.motion.max_tilt_rad
    res = motion.transit(Arm.LEFT, qa, tilted, axis)
    assert not res.ok and "goal invalid" in res.reason and "tilts" in res.reason


def test_linear_segment_is_straight_along_the_axis(held_setup, kin, cfg):
    world, motion, (qa, _), _ = held_setup
    k = kin[Arm.LEFT]
    res = motion.linear(Arm.LEFT, qa, np.array([0.0, 0.0, -1.0]), 0.06)
    assert res.ok, res.reason
    T0 = k.fk(qa)
    dense = interpolate_path(np.asarray(res.waypoints_rad), cfg.motion.check_step_rad / 4)
    for T in k.fk_batch(dense):
        off = T[:3, 3] - T0[:3, 3]
        assert math.hypot(off[0], off[1]) < 1e-3  # within 1 mm of the line
        assert -0.06 - 1e-6 <= off[2] <= 1e-6
