"""``tube-plan --combined SCENE [--json] [--figure FILE]``: plan a scene with the combined planner.

The scene is a problem file whose racks carry ``rack_type`` and ``pose`` (the foundation's scene
format) and a goal. Output: a readable summary, or with ``--json`` the spec's plan format where
every move also carries ``arm``, ``grasp`` and its joint-space ``steps``, and the record under
``exploration``. ``--figure FILE`` draws the exploration record like the seed's Figure S3.

Exit codes: 0 solved, 1 infeasible, timeout or failed, 2 invalid input (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from tube_common.errors import TubeError

__all__ = ["main", "load_scene_for_planning"]


def load_scene_for_planning(path: str | Path):
    """Read a scene file into (rack placements, tube types by character, task state).

    Raises:
        TubeError: the file is missing or malformed, has no goal, or names unknown types.
    """
    from tube_common.config import load_tube_types
    from tube_common.errors import ProblemFormatError, SceneError
    from tube_common.problem import load_problem
    from tube_planner_daemon.planning_world import rack_placements_from_problem
    from tube_planner_daemon.task import TaskState

    problem = load_problem(path)
    racks = rack_placements_from_problem(problem)
    known = load_tube_types()
    used = {ch for rack in problem.racks for row in rack.state for ch in row if ch != "."}
    types = {}
    for ch in sorted(used):
        name = problem.tube_types.get(ch)
        if name is None:
            raise SceneError(f"{path}: tube type {ch!r} is used but not named under tube_types")
        if name not in known:
            raise SceneError(f"{path}: tube type {name!r} is not one of {', '.join(sorted(known))}")
        types[ch] = known[name]
    try:
        state = TaskState.from_problem(problem)
    except ProblemFormatError as exc:
        raise ProblemFormatError(f"{path}: {exc}") from None
    return racks, types, state


def _summary(result) -> str:
    lines = [f"status: {result.status}" + (f" ({result.reason})" if result.reason else "")]
    for i, m in enumerate(result.moves):
        info = m.info
        lines.append(
            f"  {i + 1:2d}. {m.tube_type}: {m.from_hole} -> {m.to_hole}  arm {m.arm.value:5s} grasp {m.grasp.grasp_id:2d}"
            f"  GR {info.get('gr_time_s', 0):.2f} s  MP {info.get('mp_time_s', 0):.2f} s"
            f"  [{', '.join(info.get('exploration', []))}]"
        )
    ex = result.exploration
    lines.append(f"moves: {len(result.moves)}  task plans: {ex['task_plans']}  re-explorations: {ex['reexplorations']}"
                 f"  time: {result.time_s:.2f} s")
    for a in ex["attempts"]:
        if a["outcome"] not in ("success", "solved"):
            why = a["detail"].get("reason") or ""
            lines.append(f"  {a['id']} {a['outcome']}: {a['move']} {why}".rstrip())
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry (also reached through ``tube-plan --combined``)."""
    parser = argparse.ArgumentParser(prog="tube-plan --combined",
                                     description="Combined task and motion planning of a scene file.")
    parser.add_argument("scene", nargs="?", type=Path, help="scene file (problem format with rack poses and goals)")
    parser.add_argument("--combined", dest="scene_opt", type=Path, metavar="SCENE", help="the scene file")
    parser.add_argument("--json", action="store_true", help="print the plan as JSON")
    parser.add_argument("--figure", type=Path, metavar="FILE", help="draw the exploration record (png, svg, pdf)")
    parser.add_argument("--arm-policy", choices=("both", "left", "right"), default="both")
    parser.add_argument("--max-moves", type=int, default=None, help="incremental: stop after this many moves")
    args = parser.parse_args(list(argv) if argv is not None else None)
    scene = args.scene_opt or args.scene
    if scene is None:
        print("error: give a scene file: tube-plan --combined SCENE", file=sys.stderr)
        return 2
    if args.max_moves is not None and args.max_moves < 1:
        print("error: --max-moves must be at least 1", file=sys.stderr)
        return 2
    try:
        from tube_planner_daemon.combined import CombinedPlanner

        racks, types, state = load_scene_for_planning(scene)
        with CombinedPlanner(racks, types) as planner:
            result = planner.plan(state, arm_policy=args.arm_policy, max_moves=args.max_moves,
                                  go_home=args.max_moves is None)
        if args.figure is not None:
            from tube_planner_daemon.exploration import ExplorationRecord, draw_exploration

            draw_exploration(ExplorationRecord.from_dict(result.exploration), args.figure,
                             title=f"{scene.name}: {result.status}, {len(result.moves)} moves")
    except TubeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict()))
    else:
        print(_summary(result))
    if result.status == "invalid":
        return 2
    return 0 if result.solved else 1


if __name__ == "__main__":
    sys.exit(main())
