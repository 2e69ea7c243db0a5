"""What a task search returns: the plan format's status and result (``spec/problem-format.md``),
and the capacity check every planner makes before searching."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

from tube_common.problem import TYPE_CHARS
from tube_planner_daemon.task.state import TaskMove, TaskState

__all__ = ["TaskStatus", "TaskPlanResult", "capacity_problem"]


class TaskStatus(str, Enum):
    """Outcome of a task search (the plan format's ``status``)."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    TIMEOUT = "timeout"
    INVALID = "invalid"


@dataclass(frozen=True)
class TaskPlanResult:
    """Result of :func:`plan_task`.

    Attributes:
        status: solved, infeasible, timeout or invalid.
        reason: empty when solved; otherwise one line saying why.
        moves: the plan, in execution order (empty unless solved).
        n_moves: ``len(moves)``.
        lower_bound: number of misplaced tubes at the start (no plan is shorter).
        optimal: True only where no shorter plan exists (proved).
        expanded: number of states expanded.
        time_s: wall-clock time of the search [s].
    """

    status: TaskStatus
    reason: str
    moves: tuple[TaskMove, ...]
    n_moves: int
    lower_bound: int
    optimal: bool
    expanded: int
    time_s: float

    @property
    def solved(self) -> bool:
        """True if a plan was found."""
        return self.status is TaskStatus.SOLVED

    def to_dict(self) -> dict[str, Any]:
        """The plan format's JSON object (``spec/problem-format.md``)."""
        return {
            "status": self.status.value,
            "reason": self.reason,
            "moves": [m.to_dict() for m in self.moves],
            "n_moves": self.n_moves,
            "lower_bound": self.lower_bound,
            "optimal": self.optimal,
            "expanded": self.expanded,
            "time_s": round(self.time_s, 6),
        }


def capacity_problem(state: TaskState) -> str:
    """Why the goal can never hold the tubes of ``state`` (empty string if capacity suffices).

    Every type needs at least as many holes admitting it as it has tubes, and the types that
    need the ``*`` holes must fit into them together.
    """
    lay = state.layout
    counts = {t: 0 for t in TYPE_CHARS}
    for _, t in state.tubes():
        counts[t] += 1
    star = 0
    own = {t: 0 for t in TYPE_CHARS}
    for goal in lay.goals:
        for row in goal:
            for ch in row:
                if ch == "*":
                    star += 1
                elif ch != ".":
                    own[ch] += 1
    for t in TYPE_CHARS:
        if counts[t] > own[t] + star:
            return f"type '{t}': {counts[t]} tubes but only {own[t] + star} holes admit it"
    over = {t: counts[t] - own[t] for t in TYPE_CHARS if counts[t] > own[t]}
    if sum(over.values()) > star:
        names = ", ".join(f"'{t}'" for t in over)
        return f"types {names} need {sum(over.values())} of the {star} '*' holes"
    return ""
