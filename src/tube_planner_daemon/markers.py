"""Plan visualisation as plain marker values (ROS-free); the node turns them into rviz markers.

Namespaces and ids are stable: ``moves`` (one arrow per planned move, id = move index),
``ee_paths`` (one line strip of the TCP per move, id = move index), ``grasps`` (one line list per
grasp bouquet, id = bouquet index; each candidate a short stroke along its approach axis,
coloured by outcome: green feasible, pink collided, orange IK-infeasible, as in Figure S4).
A ``delete_all`` marker comes first so that stale markers vanish.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from tube_common.plan import Arm, JointPathStep, MovePlan
from tube_planner_daemon.grasp_reasoning import GraspReasoning, Outcome
from tube_planner_daemon.grasps import GraspCandidate, T_tube_tcp
from tube_planner_daemon.kinematics import ArmKinematics
from tube_planner_daemon.task import TaskMove

__all__ = ["MarkerSpec", "OUTCOME_RGBA", "ARM_RGBA", "build_markers"]

RGBA = tuple[float, float, float, float]

#: Bouquet colours by outcome (Figure S4).
OUTCOME_RGBA: Mapping[Outcome, RGBA] = {
    Outcome.FEASIBLE: (0.1, 0.8, 0.2, 0.9),
    Outcome.COLLIDED: (1.0, 0.45, 0.7, 0.7),
    Outcome.IK_INFEASIBLE: (1.0, 0.6, 0.0, 0.7),
}
#: Move arrow and path colours per arm.
ARM_RGBA: Mapping[Arm, RGBA] = {Arm.LEFT: (0.15, 0.4, 0.95, 1.0), Arm.RIGHT: (0.95, 0.3, 0.15, 1.0)}

_STROKE_M = 0.03  # [m] length of a candidate's stroke in a bouquet


@dataclass(frozen=True)
class MarkerSpec:
    """One marker, in the world frame.

    Attributes:
        ns, marker_id: stable namespace and id.
        kind: ``delete_all``, ``arrow`` (two points), ``line_strip`` or ``line_list``.
        points: (x, y, z) points [m].
        rgba: the marker colour.
        point_rgba: per-point colours (line lists), or empty.
        width_m: line width / arrow shaft diameter [m].
    """

    ns: str
    marker_id: int
    kind: str
    points: tuple[tuple[float, float, float], ...] = ()
    rgba: RGBA = (1.0, 1.0, 1.0, 1.0)
    point_rgba: tuple[RGBA, ...] = ()
    width_m: float = 0.002


def _p(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def build_markers(
    moves: Sequence[MovePlan],
    reasonings: Sequence[tuple[TaskMove, GraspReasoning]],
    hole_pose,
    kinematics: Mapping[Arm, ArmKinematics],
    grasps: Mapping[str, Sequence[GraspCandidate]],
    lift_m: float = 0.11,
) -> list[MarkerSpec]:
    """Markers for a plan.

    Args:
        moves: the planned moves.
        reasonings: grasp reasonings with their logical moves (bouquets at pick and place).
        hole_pose: ``HoleRef -> (4, 4)`` world pose of a hole floor.
        kinematics: per arm, for the TCP paths.
        grasps: type character -> candidate grasps.
        lift_m: height of the move arrows above the hole floors [m].
    """
    out = [MarkerSpec("", 0, "delete_all")]
    for i, m in enumerate(moves):
        a = hole_pose(m.from_hole)[:3, 3] + np.array([0.0, 0.0, lift_m])
        b = hole_pose(m.to_hole)[:3, 3] + np.array([0.0, 0.0, lift_m])
        out.append(MarkerSpec("moves", i, "arrow", (_p(a), _p(b)), ARM_RGBA[m.arm], width_m=0.004))
        pts: list[tuple[float, float, float]] = []
        for step in m.steps:
            if isinstance(step, JointPathStep) and step.arm is m.arm:
                T = kinematics[step.arm].fk_batch(np.asarray(step.waypoints_rad))
                pts.extend(_p(t[:3, 3]) for t in T)
        if len(pts) >= 2:
            out.append(MarkerSpec("ee_paths", i, "line_strip", tuple(pts), ARM_RGBA[m.arm], width_m=0.0015))
    k = 0
    for move, gr in reasonings:
        cands = grasps[move.tube_type]
        for check in (gr.pick, gr.place):
            T_world_tube = hole_pose(check.hole)
            pts, cols = [], []
            for cand, outcome in zip(cands, check.outcomes):
                T = T_world_tube @ T_tube_tcp(cand.spec)
                tip = T[:3, 3]
                back = tip - T[:3, 2] * _STROKE_M  # back along the approach axis, towards the flange
                pts.extend((_p(back), _p(tip)))
                cols.extend((OUTCOME_RGBA[outcome], OUTCOME_RGBA[outcome]))
            out.append(MarkerSpec("grasps", k, "line_list", tuple(pts), point_rgba=tuple(cols), width_m=0.001))
            k += 1
    return out
