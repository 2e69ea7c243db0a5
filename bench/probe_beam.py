"""Probe (docs/task_planner.md, round 12): the compiled beam search alone against the fast mode.

For each seeded instance of ``bench/task_planner.py`` (one 5x10 rack) it runs the fast mode
(``plan_task``, 10 s; which itself runs the beam on racks 70-90 % full since round 12) and
:func:`tube_planner_daemon.task.beam.beam_plan` at each ``--widths`` entry, replays every beam
plan against the package's filters (``is_legal``) and prints one line per instance and the
medians. (The round's "digging guide" column came from this probe's first version, commit a39c370.)

Usage:
    .venv/bin/python bench/probe_beam.py --sizes 30,35 --widths 500,2000 --timeout 5
    # round 14: 40-tube instance 2 is feasible (a 71-move plan at width 60000, beam seed 1)
    .venv/bin/python bench/probe_beam.py --sizes 40 --instances 2 --widths 60000 --seeds 1 --timeout 400 \
        --no-fast --save tests/task/data/plans_40
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from task_planner import single_racks  # noqa: E402

from tube_planner_daemon.task import TaskState, plan_task  # noqa: E402
from tube_planner_daemon.task.beam import beam_plan, warm_up  # noqa: E402
from tube_planner_daemon.task.state import TaskMove, is_legal  # noqa: E402


def replay(state: TaskState, pairs: list[tuple[int, int]]) -> list[TaskMove]:
    """The moves of ``pairs`` (padded indices), each checked against the package's filters; the
    goal must be reached (AssertionError otherwise)."""
    lay, moves = state.layout, []
    for s, d in pairs:
        ch = state.tube_at(lay.holes[s])
        move = TaskMove(ch or ".", lay.holes[s], lay.holes[d])
        if ch is None or not is_legal(state, move):
            raise AssertionError(f"illegal move {move}")
        state = state.apply(move)
        moves.append(move)
    if not state.is_solved():
        raise AssertionError("the plan does not reach the goal")
    return moves


def replay_ok(problem, pairs) -> bool:
    """Every move legal under the package's filters, and the goal reached."""
    try:
        replay(TaskState.from_problem(problem), pairs)
    except AssertionError:
        return False
    return True


def save(folder: str, size: int, i: int, problem, pairs, how: str) -> None:
    """Write a replayed plan as ``folder/instance<i>.json`` (the format of tests/task/data/plans_40)."""
    moves = replay(TaskState.from_problem(problem), pairs)
    rack = problem.racks[0]
    path = os.path.join(folder, f"instance{i}.json")
    with open(path, "w") as f:
        json.dump({"instance": i, "tubes": size, "found_by": how, "state": list(rack.state), "goal": list(rack.goal),
                   "moves": [m.to_dict() for m in moves]}, f)
    print(f"  saved {path} ({len(moves)} moves)", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="30,35")
    ap.add_argument("--widths", default="500,2000", help="beam widths, comma-separated")
    ap.add_argument("--timeout", type=float, default=5.0, help="per beam run [s]")
    ap.add_argument("--instances", default=None, help="instance numbers, comma-separated (default all 12)")
    ap.add_argument("--seeds", default="0", help="beam seeds (ties broken at random), comma-separated")
    ap.add_argument("--no-fast", action="store_true", help="skip the fast mode's run")
    ap.add_argument("--levels", type=int, default=2, help="peel layers of the beam's guide (beam.deep_guide; round 18)")
    ap.add_argument("--rack-seed", type=int, default=3, help="seed of the drawn racks (3: the benchmark's)")
    ap.add_argument("--save", default=None, help="write each beam plan as instance<N>.json into this folder "
                                                  "(the format of tests/task/data/plans_40)")
    args = ap.parse_args(argv)
    widths = [int(x) for x in args.widths.split(",")]
    seeds = [int(x) for x in args.seeds.split(",")]
    warm_up()  # load numba's cache (or compile)
    for size in [int(x) for x in args.sizes.split(",")]:
        problems = single_racks(size, seed=args.rack_seed)
        chosen = range(12) if args.instances is None else [int(x) for x in args.instances.split(",")]
        ratios: dict[str, list[float]] = {"fast": []}
        times: dict[str, list[float]] = {"fast": []}
        print(f"{size} tubes, one 5x10 rack (seed {args.rack_seed}), beam runs of at most {args.timeout:g} s, "
              f"guide with {args.levels} peel layers")
        for i in chosen:
            p = problems[i]
            lb = TaskState.from_problem(p).misplaced()
            cells = [f"instance {i:2d}, lower bound {lb:2d}"]
            solved = not args.no_fast
            if solved:
                t = time.perf_counter()
                res = plan_task(p, timeout_s=10.0)
                tf = time.perf_counter() - t
                cells[0] += f": fast {res.status.value} {res.n_moves if res.moves else '-'} moves {tf:.2f} s"
                solved = bool(res.moves)
            if solved:
                ratios["fast"].append(res.n_moves / lb)
                times["fast"].append(tf)
            for W in widths:
                for seed in seeds:
                    key = f"beam {W}" + (f" seed {seed}" if len(seeds) > 1 else "")
                    t = time.perf_counter()
                    plan = beam_plan(TaskState.from_problem(p), width=W, timeout_s=args.timeout, seed=seed,
                                     levels=args.levels)
                    dt = time.perf_counter() - t
                    if plan is not None and not replay_ok(p, plan):
                        raise SystemExit(f"instance {i}: the beam's plan breaks the filters")
                    cells.append(f"{key}: {len(plan) if plan else '-'} moves {dt:.2f} s")
                    if plan and args.save:
                        save(args.save, size, i, p, plan, f"beam width {W}, seed {seed}, {dt:.0f} s")
                    if solved and plan:
                        ratios.setdefault(key, []).append(len(plan) / lb)
                        times.setdefault(key, []).append(dt)
            print(" | ".join(cells), flush=True)
        for key in ratios:
            if ratios[key]:
                print(f"  {key}: {len(ratios[key])} of the instances the fast mode solves, median n_moves/lower_bound "
                      f"{statistics.median(ratios[key]):.3f}, median time {statistics.median(times[key]):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
