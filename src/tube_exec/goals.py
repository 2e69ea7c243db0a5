"""Resolving the operator's goal pattern into a goal grid per rack (ROS-free).

The ``goal_pattern`` of an arrange request is one of:

- the rows of goal characters for the one rack in front of the robot, separated by new lines or
  ``;`` (spaces are ignored), e.g. ``"111..2222;111..2222;..."``;
- a YAML mapping ``{rack_name: rows, ...}`` for several racks;
- the name of a pattern in ``config/goals.yaml``;
- ``from_rack`` (or any name given to ``/tube_exec/capture_goal``): a pattern read from a rack
  placed under the sensor earlier (seed Text S1, item 2), see :func:`goal_from_rows`.

Every problem raises :class:`GoalError` with one line that names it; nothing has moved then.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import yaml

from tube_common.config import config_dir, load_yaml
from tube_common.errors import TubeError

__all__ = ["GoalError", "load_named_goals", "resolve_goal", "goal_from_rows", "CapturedGoals", "GOAL_CHARS"]

GOAL_CHARS = frozenset(".*123456789")


class GoalError(TubeError):
    """The goal pattern of a request cannot be used (one line naming the problem)."""


def load_named_goals(path: Path | None = None) -> dict[str, Any]:
    """Read ``config/goals.yaml`` (or ``path``): name -> rows or {rack: rows}."""
    path = Path(path) if path is not None else config_dir() / "goals.yaml"
    if not path.exists():
        return {}
    raw = load_yaml(path)
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise GoalError(f"{path}: expected a mapping of pattern names")
    return {str(k): v for k, v in raw.items()}


def _rows(text: str) -> tuple[str, ...]:
    parts = text.replace(";", "\n").splitlines()
    rows = tuple("".join(p.split()) for p in parts)
    return tuple(r for r in rows if r)


def _check_rows(rack: str, rows: tuple[str, ...], shape: tuple[int, int]) -> None:
    n_rows, n_cols = shape
    if not rows:
        raise GoalError(f"goal for rack '{rack}' is empty")
    if len(rows) != n_rows:
        raise GoalError(f"goal for rack '{rack}' has {len(rows)} rows, the rack has {n_rows}")
    for i, row in enumerate(rows):
        bad = sorted(set(row) - GOAL_CHARS)
        if bad:
            raise GoalError(
                f"goal for rack '{rack}' row {i}: unknown character {bad[0]!r} (use . * or 1-9)"
            )
        if len(row) != n_cols:
            raise GoalError(f"goal for rack '{rack}' row {i}: {len(row)} holes, the rack has {n_cols}")


def resolve_goal(
    goal_pattern: str,
    rack_shapes: Mapping[str, tuple[int, int]],
    named: Mapping[str, Any] | None = None,
) -> dict[str, tuple[str, ...]]:
    """Turn a request's goal pattern into ``{rack name: goal rows}``.

    Args:
        goal_pattern: as described in the module docstring.
        rack_shapes: the racks in front of the robot, name -> (rows, cols).
        named: named patterns (``load_named_goals()``).

    Returns:
        A goal grid for every rack in ``rack_shapes`` (a mapping must name every rack).

    Raises:
        GoalError: empty, unknown name, malformed, wrong shape, unknown rack or character.
    """
    named = dict(named or {})
    if not rack_shapes:
        raise GoalError("no rack is in front of the robot")
    text = (goal_pattern or "").strip()
    if not text:
        names = ", ".join(sorted(named)) or "none"
        raise GoalError(
            "goal_pattern is empty: give rows of goal characters, a pattern name "
            f"(available: {names}), or from_rack"
        )
    value: Any
    if text in named:
        value = named[text]
    elif "\n" not in text and ";" not in text and ":" not in text and not set(text) <= GOAL_CHARS | {" "}:
        names = ", ".join(sorted(named)) or "none"
        raise GoalError(f"goal_pattern {text!r} is not a known pattern name (available: {names})")
    elif ":" in text:
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise GoalError("goal_pattern looks like a YAML mapping but does not parse") from None
        if not isinstance(value, dict):
            raise GoalError("goal_pattern with ':' must be a mapping rack name -> rows")
    else:
        value = text
    if isinstance(value, str):
        if len(rack_shapes) != 1:
            raise GoalError(
                f"goal_pattern gives one grid but {len(rack_shapes)} racks are in front of the robot "
                f"({', '.join(sorted(rack_shapes))}): give a mapping rack name -> rows"
            )
        (rack,) = rack_shapes
        value = {rack: value}
    if not isinstance(value, dict):
        raise GoalError("goal pattern must be rows of characters or a mapping rack -> rows")
    goals: dict[str, tuple[str, ...]] = {}
    for rack, rows_text in value.items():
        rack = str(rack)
        if rack not in rack_shapes:
            raise GoalError(
                f"goal names rack '{rack}', which is not in front of the robot "
                f"(seen: {', '.join(sorted(rack_shapes))})"
            )
        if not isinstance(rows_text, str):
            raise GoalError(f"goal for rack '{rack}' must be rows of characters")
        rows = _rows(rows_text)
        _check_rows(rack, rows, rack_shapes[rack])
        goals[rack] = rows
    missing = sorted(set(rack_shapes) - set(goals))
    if missing:
        raise GoalError(f"goal gives no grid for rack '{missing[0]}' (every rack needs one)")
    return goals


def goal_from_rows(rows: tuple[str, ...]) -> tuple[str, ...]:
    """The goal a scanned rack shows: a tube of type t admits only t there; an empty hole admits none.

    Raises:
        GoalError: the scan has unknown holes (``?``) or no tube at all.
    """
    for r, row in enumerate(rows):
        if "?" in row:
            raise GoalError(f"the goal rack's row {r} has unknown holes ('?'): scan it again")
    if not any(ch in "123456789" for row in rows for ch in row):
        raise GoalError("the goal rack holds no tube: nothing to read a pattern from")
    return tuple(rows)


class CapturedGoals:
    """Goal patterns captured from racks, kept in a YAML file (name -> rows joined by new lines)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[str, str]:
        if not self.path.exists():
            return {}
        raw = load_yaml(self.path)
        return {str(k): str(v) for k, v in (raw or {}).items()} if isinstance(raw, dict) else {}

    def save(self, name: str, rows: tuple[str, ...]) -> None:
        import re

        if not re.fullmatch(r"[a-z0-9_]+", name):
            raise GoalError(f"goal name {name!r} must be [a-z0-9_]+")
        goals = self.load()
        goals[name] = "\n".join(rows)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(yaml.safe_dump(goals, sort_keys=True, default_style="|"), encoding="utf-8")
        tmp.replace(self.path)
