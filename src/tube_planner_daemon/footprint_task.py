"""The combined planner's first task plan: the focused task search under the gripper's footprint.

The search itself is :mod:`tube_planner_daemon.task.focused` (it plans against any grasp filter);
this module names it for the footprint (:class:`footprint.FootprintFilter`): its messages say
"footprint task search", and an exhausted search means no sequence of the *focused* moves the
footprint allows reaches the goal (not a proof). Pure: no ROS, no pybullet.
"""

from __future__ import annotations

from tube_planner_daemon.footprint import FootprintFilter
from tube_planner_daemon.task.focused import VARIANTS, frozen_misplaced, plan_focused
from tube_planner_daemon.task.result import TaskPlanResult
from tube_planner_daemon.task.state import TaskState
from tube_planner_daemon.task.weights import WeightMap

__all__ = ["plan_footprint_task", "frozen_misplaced", "VARIANTS"]


def plan_footprint_task(
    state: TaskState,
    filt: FootprintFilter,
    *,
    weight_map: WeightMap | None = None,
    timeout_s: float = 5.0,
    max_expanded: int | None = None,
) -> TaskPlanResult:
    """Plan the moves that arrange ``state`` under the gripper's footprint
    (:func:`task.focused.plan_focused` with ``filt``; the same arguments and result)."""
    return plan_focused(state, filt, weight_map=weight_map, timeout_s=timeout_s, max_expanded=max_expanded,
                        name="footprint task search")
