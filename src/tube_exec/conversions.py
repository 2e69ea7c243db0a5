"""Message <-> plain-value conversions of the executive (keeps ROS types out of the job logic).

Only this module and ``node.py`` know ROS message classes; the functions taking plain text
(``observation_from_state_yaml``, ``goals_to_yaml``) are ROS-free.
"""

from __future__ import annotations

import json
from typing import Any, Mapping

import yaml

from tube_common.errors import TubeError
from tube_common.plan import JointPathStep, MovePlan, move_plan_from_dict, move_plan_to_dict
from tube_common.robot import ARM_JOINT_NAMES
from tube_exec.arrange import Observation

__all__ = [
    "observation_from_state_yaml",
    "joints_after",
    "goals_to_yaml",
    "moves_from_msgs",
    "move_to_msg",
]


def observation_from_state_yaml(ok: bool, message: str, state_yaml: str) -> Observation:
    """Build an :class:`Observation` from a recognition's ``state_yaml`` (problem format).

    Unknown holes are ``?``; ``loose_tubes`` at the top level is a count or a list of tubes seen
    outside any hole; ``unexpected_objects`` a list of other things seen (each described).
    """
    if not ok:
        return Observation(ok=False, message=message, state_yaml=state_yaml)
    try:
        doc = yaml.safe_load(state_yaml) or {}
    except yaml.YAMLError:
        return Observation(ok=False, message="recognition returned malformed YAML", state_yaml=state_yaml)
    racks: dict[str, tuple[str, ...]] = {}
    for rack in doc.get("racks", []) or []:
        rows = tuple("".join(line.split()) for line in str(rack.get("state", "")).splitlines())
        rows = tuple(r for r in rows if r)
        racks[str(rack.get("name"))] = rows
    loose = doc.get("loose_tubes", 0)
    n_loose = len(loose) if isinstance(loose, list) else int(loose or 0)
    unexpected = doc.get("unexpected_objects") or []
    objects = tuple(str(u.get("what", u)) if isinstance(u, dict) else str(u) for u in unexpected) \
        if isinstance(unexpected, list) else ()
    if not racks:
        return Observation(ok=False, message=message or "no rack seen", state_yaml=state_yaml)
    return Observation(ok=True, message=message, racks=racks, state_yaml=state_yaml, loose_tubes=n_loose,
                       unexpected_objects=objects)


def joints_after(names: list[str], positions: list[float], moves: tuple[MovePlan, ...]) -> list[float]:
    """The joint positions once ``moves`` have run: each arm ends at the last waypoint of its last
    joint path among them (the other joints as given). Names and positions as in a JointState.

    Raises:
        TubeError: lengths differ, or a moving arm's joints are not all named.
    """
    if len(names) != len(positions):
        raise TubeError(f"joint state has {len(names)} names but {len(positions)} positions")
    out = [float(v) for v in positions]
    index = {n: i for i, n in enumerate(names)}
    for m in moves:
        for step in m.steps:
            if not isinstance(step, JointPathStep):
                continue
            missing = [n for n in ARM_JOINT_NAMES[step.arm] if n not in index]
            if missing:
                raise TubeError(f"joint state lacks {', '.join(missing)}")
            for n, v in zip(ARM_JOINT_NAMES[step.arm], step.waypoints_rad[-1]):
                out[index[n]] = float(v)
    return out


def goals_to_yaml(goals: Mapping[str, tuple[str, ...]]) -> str:
    """Goal grids as YAML: ``{rack: "row\\nrow..."}`` (what ``PlanArrangement.goal_yaml`` carries)."""
    return yaml.safe_dump({k: "\n".join(v) for k, v in goals.items()}, default_flow_style=False)


def move_to_msg(move: MovePlan, msg_cls: Any) -> Any:
    """A ``tube_arrange/PlannedMove`` from a :class:`MovePlan`."""
    return msg_cls(
        tube_type=move.tube_type,
        from_rack=move.from_hole.rack,
        from_row=move.from_hole.row,
        from_col=move.from_hole.col,
        to_rack=move.to_hole.rack,
        to_row=move.to_hole.row,
        to_col=move.to_hole.col,
        arm=move.arm.value,
        move_json=json.dumps(move_plan_to_dict(move)),
    )


def moves_from_msgs(msgs: Any) -> tuple[MovePlan, ...]:
    """:class:`MovePlan` values from ``tube_arrange/PlannedMove`` messages."""
    return tuple(move_plan_from_dict(json.loads(m.move_json)) for m in msgs)
