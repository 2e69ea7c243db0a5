"""Shared fixtures of the planner tests: configuration, kinematics, crafted scenes, one planned scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tube_common.config import load_rack_types, load_tube_types
from tube_common.plan import Arm
from tube_common.problem import parse_problem
from tube_planner_daemon.kinematics import load_arm_kinematics
from tube_planner_daemon.planner_config import load_planner_config
from tube_planner_daemon.planning_world import RackPlacement, load_cell_config
from tube_planner_daemon.task import TaskState
from tube_planner_daemon.transforms import make_transform, rpy_to_matrix

#: Type characters used by the crafted scenes.
TYPES = {"1": "blue_cap_16x100", "2": "red_cap_13x75", "3": "purple_cap_15x90"}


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


def rack_at(name: str, x: float, y: float = 0.0, yaw: float = -math.pi / 2, rack_type: str = "rack_5x10"):
    """A rack placement in front of the robot (rows across the robot, as in the default scene)."""
    T = make_transform(rpy_to_matrix((0.0, 0.0, yaw)), (x, y, 0.0))
    T.setflags(write=False)
    return RackPlacement(name, load_rack_types()[rack_type], T)


def state_of(racks: dict[str, tuple[str, str]]) -> TaskState:
    """A task state from {rack name: (state rows, goal rows)} (rows separated by newlines)."""
    import yaml

    doc = {"racks": [{"name": n, "state": s, "goal": g} for n, (s, g) in racks.items()], "tube_types": TYPES}
    return TaskState.from_problem(parse_problem(yaml.safe_dump(doc)))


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
