"""Crafted scenes of the planner tests (a module of its own: ``conftest`` names clash across folders)."""

from __future__ import annotations

import math

from tube_common.config import load_rack_types
from tube_common.problem import parse_problem
from tube_planner_daemon.planning_world import RackPlacement
from tube_planner_daemon.task import TaskState
from tube_planner_daemon.transforms import make_transform, rpy_to_matrix

#: Type characters used by the crafted scenes.
TYPES = {"1": "blue_cap_16x100", "2": "red_cap_13x75", "3": "purple_cap_15x90"}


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
