"""Probe (docs/task_planner.md, round 9): build a chosen final state hole by hole, by SAT.

An experiment on the crowded 40-tube single racks that the fast mode
does not solve (seed 3, instances 2, 4, 5, 8, 10, 11 of ``bench/task_planner.py``). It prints
one line per attempt and a summary per instance; a plan found is shortened by the fast mode's
detour removal and replayed against the filters; ``--save DIR`` writes it (problem and moves)
as JSON.

How one attempt works: :mod:`tube_planner_daemon.task.build` (a final occupancy, a build
order along a sweep, holes locked one by one with SAT sub-goals). The fast mode runs the same
attempts, 2.5 s each, on crowded racks once its climbs got stuck; this probe runs them one by one,
longer, and reports each.

Usage:
    .venv/bin/python bench/probe_build_order.py                       # instances 2,4,5,8,10,11
    .venv/bin/python bench/probe_build_order.py --instances 5 --attempts 8 --save /tmp/plans
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from probe_beam import replay  # noqa: E402
from task_planner import single_racks  # noqa: E402

from tube_planner_daemon.task import WeightMap  # noqa: E402
from tube_planner_daemon.task.build import SWEEPS, build_attempt  # noqa: E402
from tube_planner_daemon.task.search import _Expander, _shorten  # noqa: E402
from tube_planner_daemon.task.state import TaskState  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instances", default="2,4,5,8,10,11", help="seed-3 40-tube single-rack instances")
    ap.add_argument("--attempts", type=int, default=16, help="attempts per instance (sweeps in turn, then the next seed)")
    ap.add_argument("--attempt-s", type=float, default=30.0, help="time per attempt")
    ap.add_argument("--window", type=int, default=5)
    ap.add_argument("--horizons", default="6,9,12,14", help="SAT horizons tried in turn per lock")
    ap.add_argument("--stop-at-first", action="store_true", help="next instance after the first plan")
    ap.add_argument("--save", help="directory for the plans found (JSON)")
    args = ap.parse_args(argv)
    horizons = tuple(int(x) for x in args.horizons.split(","))
    problems = single_racks(40)
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, window {args.window}, horizons {horizons}, "
          f"{args.attempt_s:g} s per attempt")
    summary = []
    for i in (int(x) for x in args.instances.split(",")):
        start = TaskState.from_problem(problems[i])
        found, times = [], []
        for k in range(args.attempts):
            sweep, seed = SWEEPS[k % 4], k // 4
            t0 = time.monotonic()
            pairs, outcome = build_attempt(start, seed, sweep, window=args.window, horizons=horizons,
                                           deadline=t0 + args.attempt_s)
            dt = time.monotonic() - t0
            times.append(dt)
            print(f"instance {i} attempt {k} ({sweep}, seed {seed}): {outcome}, {len(pairs)} moves, {dt:.1f} s", flush=True)
            if outcome == "solved":
                t1 = time.monotonic()
                short = _shorten(start, _Expander(start, WeightMap()), pairs)  # the fast mode's detour removal
                moves = replay(start, short)
                print(f"  replayed: legal, goal reached; {len(pairs)} moves, {len(moves)} after removing detours "
                      f"({time.monotonic() - t1:.1f} s)", flush=True)
                found.append((len(moves), dt))
                if args.save:
                    os.makedirs(args.save, exist_ok=True)
                    rack = problems[i].racks[0]
                    with open(os.path.join(args.save, f"seed3_40_instance{i}_attempt{k}.json"), "w") as f:
                        json.dump({"instance": i, "attempt": k, "sweep": sweep, "seed": seed,
                                   "state": list(rack.state), "goal": list(rack.goal),
                                   "moves": [m.to_dict() for m in moves]}, f, indent=1)
                if args.stop_at_first:
                    break
        summary.append((i, len(times), len(found), min((n for n, _ in found), default=None),
                        statistics.median(times)))
    print("\n| instance | attempts | plans found | shortest plan (detours removed) | median time per attempt [s] |")
    print("|---|---|---|---|---|")
    for i, n, ok, best, med in summary:
        print(f"| {i} | {n} | {ok} | {best if best is not None else '-'} | {med:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
