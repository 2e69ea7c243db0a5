"""Shared fixtures of the planner tests: configuration, kinematics, crafted scenes, one planned scene."""

from __future__ import annotations

import pytest
from planner_scenes import TYPES, rack_at, state_of

from tube_common.config import load_tube_types
from tube_common.plan import Arm
from tube_planner_daemon.kinematics import load_arm_kinematics
from tube_planner_daemon.planner_config import load_planner_config
from tube_planner_daemon.planning_world import load_cell_config


@pytest.fixture(scope="session")
def cfg():
    """The planner configuration, with wall-clock budgets so generous that a loaded machine
    cannot change an outcome (the budgets themselves are exercised by the effort-bound test)."""
    import dataclasses

    c = load_planner_config()
    return dataclasses.replace(c, effort=dataclasses.replace(c.effort, task_timeout_s=120.0, total_timeout_s=900.0))


@pytest.fixture(scope="session")
def cell():
    return load_cell_config()


@pytest.fixture(scope="session")
def kin(cell):
    return {arm: load_arm_kinematics(cell.urdf_path, arm, cell.lower_rad, cell.upper_rad) for arm in Arm}


@pytest.fixture(scope="session")
def tube_types():
    tt = load_tube_types()
    return {ch: tt[name] for ch, name in TYPES.items()}


@pytest.fixture(scope="session")
def default_planned(cell, cfg, tube_types):
    """A mixed 10-tube scene planned once for the whole session: (planner, result, start state).

    The default scene's goal; tubes of different heights stand apart (a short tube between tall
    ones cannot be picked with this gripper: its palm hits the tall caps)."""
    from tube_planner_daemon.combined import CombinedPlanner

    racks = [rack_at("main", 0.40)]
    state = state_of({"main": (
        "1.2..3..1.\n..........\n2..3..1..3\n..........\n...2......",
        "11..22..33\n11..22..33\n11..22..33\n11..22..33\n11..22..33",
    )})
    planner = CombinedPlanner(racks, tube_types, cell, cfg)
    result = planner.plan(state)
    yield planner, result, state
    planner.close()
