"""Plans for crowded racks that the fast mode does not solve within its budget, kept as facts.

``tests/task/data/plans_40/*.json`` holds plans found by ``bench/probe_build_order.py`` (instances
4, 5 and 10), ``bench/probe_beam.py`` at width 60000 (instance 2, round 14) and a width-20000 beam
followed by building from its nearest states (instance 11, round 16) for 40-tube racks of
``bench/task_planner.py`` (seed 3): each one is replayed here against the six filters and must
reach the goal. They prove those racks feasible (docs/task_planner.md, rounds 9, 14 and 16). When
they were found the fast mode did not solve them within 10 s; since rounds 12-15 it solves 4, 5,
10 and (in about half the runs) 2, not 11.
"""

from __future__ import annotations

import json
import pathlib

import pytest

from tests.task.bench_racks import single_racks
from tube_common.problem import Problem, RackProblem
from tube_planner_daemon.task import TaskMove, TaskState, plan_lower_bound
from tube_planner_daemon.task.state import is_legal

ROOT = pathlib.Path(__file__).resolve().parents[2]
PLANS = sorted((ROOT / "tests" / "task" / "data" / "plans_40").glob("*.json"))


def test_there_are_plans_to_check():
    assert PLANS, "no stored plans"


@pytest.mark.parametrize("path", PLANS, ids=lambda p: p.stem)
def test_stored_plan_is_legal_and_reaches_the_goal(path):
    data = json.loads(path.read_text())
    problem = Problem(racks=(RackProblem("main", "rack_5x10", tuple(data["state"]), tuple(data["goal"])),))
    state = TaskState.from_problem(problem)
    moves = [TaskMove.from_dict(m) for m in data["moves"]]
    assert len(moves) >= plan_lower_bound(state)
    for m in moves:
        assert is_legal(state, m), f"illegal move {m} in {state}"
        state = state.apply(m)
    assert state.is_solved()


@pytest.mark.parametrize("path", PLANS, ids=lambda p: p.stem)
def test_stored_problem_is_the_benchmark_instance(path):
    data = json.loads(path.read_text())
    problems = single_racks(40)
    rack = problems[data["instance"]].racks[0]
    assert list(rack.state) == data["state"] and list(rack.goal) == data["goal"]
