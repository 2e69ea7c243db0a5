"""``tube-plan``: the task planner alone on a problem file (``spec/problem-format.md``).

Usage::

    tube-plan PROBLEM [--json] [--optimal] [--timeout S]
    tube-plan --combined SCENE [--json] [--figure FILE]

Exit codes: 0 solved, 1 infeasible or timeout, 2 invalid input (one line on stderr, no
traceback). With ``--json`` the plan format's JSON object is printed on stdout in every
case, ``invalid`` included. ``--combined`` hands the arguments to the combined (task,
grasp and motion) planner's command, ``tube_planner_daemon.combined_cli.main(argv)``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from typing import Sequence

from tube_common.errors import TubeError
from tube_common.problem import load_problem
from tube_planner_daemon.task import TaskPlanResult, TaskStatus, plan_task

__all__ = ["main", "format_result"]

PROG = "tube-plan"
EXIT_SOLVED, EXIT_FAILED, EXIT_INVALID = 0, 1, 2


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(message)


def _timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number of seconds")
    return value


def _parser() -> _Parser:
    p = _Parser(
        prog=PROG,
        description="Plan which tube to move where so that every tube ends where its goal admits it.",
        epilog="A rack whose goal is '.' in every hole and which is empty is a buffer: room for temporary "
               "placements. Racks 40 of 50 full may need one; the planner uses it only where the other "
               "racks alone have no plan. Without --optimal, a plan 1.4x a proved lower bound or longer (or 10 "
               "moves above it) is then shortened by SAT, for up to 40 % of the budget (50 ms per move).",
    )
    p.add_argument("problem", nargs="?", metavar="PROBLEM", help="problem file (YAML or JSON)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--optimal", action="store_true", help="prove the shortest plan or report timeout")
    p.add_argument("--timeout", type=_timeout, default=10.0, metavar="S", help="search budget [s] (default 10)")
    p.add_argument("--combined", metavar="SCENE", help="run the combined task and motion planner on a scene")
    p.add_argument("--figure", metavar="FILE", help="with --combined: write a figure of the plan")
    return p


def format_result(result: TaskPlanResult) -> str:
    """Human-readable plan: a summary line, then one numbered line per move."""
    if result.status is TaskStatus.SOLVED:
        proof = "optimal" if result.optimal else "optimality not proved"
        lines = [
            f"solved: {result.n_moves} moves (lower bound {result.lower_bound}, {proof}), "
            f"{result.expanded} states expanded in {result.time_s:.3f} s"
        ]
        width = len(str(result.n_moves))
        lines += [
            f"{i:>{width}}. type {m.tube_type}: {m.src} -> {m.dst}" for i, m in enumerate(result.moves, start=1)
        ]
        return "\n".join(lines)
    return f"{result.status.value}: {result.reason}"


def _invalid(reason: str, as_json: bool) -> int:
    if as_json:
        out = TaskPlanResult(TaskStatus.INVALID, reason, (), 0, 0, False, 0, 0.0).to_dict()
        print(json.dumps(out, indent=2))
    print(f"{PROG}: {reason}", file=sys.stderr)
    return EXIT_INVALID


def _combined(argv: Sequence[str]) -> int:
    try:
        module = importlib.import_module("tube_planner_daemon.combined_cli")
    except ImportError as exc:
        print(f"{PROG}: --combined is not available: cannot import tube_planner_daemon.combined_cli ({exc})",
              file=sys.stderr)
        return EXIT_INVALID
    return int(module.main(list(argv)) or 0)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``tube-plan``; returns the exit code (0 solved, 1 infeasible/timeout, 2 invalid input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
        if args.combined is not None:
            if args.problem is not None or args.optimal:
                raise _UsageError("--combined SCENE takes no PROBLEM and no --optimal")
            return _combined(argv)
        if args.figure is not None:
            raise _UsageError("--figure needs --combined SCENE")
        if args.problem is None:
            raise _UsageError("missing PROBLEM (a problem file)")
    except _UsageError as exc:
        print(f"{PROG}: error: {exc} (usage: {PROG} PROBLEM [--json] [--optimal] [--timeout S])", file=sys.stderr)
        return EXIT_INVALID
    try:
        problem = load_problem(args.problem)
    except TubeError as exc:
        return _invalid(str(exc), args.json)
    result = plan_task(problem, optimal=args.optimal, timeout_s=args.timeout)
    if result.status is TaskStatus.INVALID:
        if args.json:
            print(json.dumps(result.to_dict(), indent=2))
        print(f"{PROG}: {result.reason}", file=sys.stderr)
        return EXIT_INVALID
    print(json.dumps(result.to_dict(), indent=2) if args.json else format_result(result))
    return EXIT_SOLVED if result.status is TaskStatus.SOLVED else EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
