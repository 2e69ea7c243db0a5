"""The task planner: A* over rack states with the simple filters, the weight map and multi-rack moves.

ROS-free. The combined planner calls :func:`plan_task` and records failures in a
:class:`WeightMap` before re-planning from the present :class:`TaskState`.
"""

from tube_planner_daemon.task.bounds import plan_lower_bound
from tube_planner_daemon.task.fill import end_fill_problem, fill_shortfall, must_fill_mask, unfillable_mask
from tube_planner_daemon.task.frozen import dead_mask, frozen_mask, frozen_problem, peel_layers
from tube_planner_daemon.task.search import FAST_WEIGHT, TaskPlanResult, TaskStatus, capacity_problem, plan_task
from tube_planner_daemon.task.state import (
    PATTERNS,
    RackLayout,
    TaskMove,
    TaskState,
    access_levels,
    accessible_mask,
    is_legal,
    open_patterns,
)
from tube_planner_daemon.task.weights import WeightMap

__all__ = [
    "FAST_WEIGHT",
    "PATTERNS",
    "RackLayout",
    "TaskMove",
    "TaskPlanResult",
    "TaskState",
    "TaskStatus",
    "WeightMap",
    "access_levels",
    "accessible_mask",
    "capacity_problem",
    "dead_mask",
    "end_fill_problem",
    "fill_shortfall",
    "frozen_mask",
    "frozen_problem",
    "is_legal",
    "must_fill_mask",
    "open_patterns",
    "peel_layers",
    "plan_lower_bound",
    "plan_task",
    "unfillable_mask",
]
