"""Probe (docs/task_planner.md, round 13): building a final state (build.py) with two ways of
asking SAT for sub-goals, paired on the same crowded racks.

For each seeded single 5x10 rack of ``bench/task_planner.py`` (the benchmark's seed 3, and
further seeds drawn the same way) that the fast mode does not prove infeasible within
``--screen`` seconds, it runs :func:`tube_planner_daemon.task.build.plan_by_building` with
``--attempts`` attempts of ``--attempt-s`` seconds, once per variant: ``fewest`` (round 12: the
fewest moves within horizons 6, 9, 12, 14, no cap per sub-goal) and ``direct`` (round 13, build.py's
defaults: the fewest within 6, else any plan within 14, 1.5 s per sub-goal). Every plan is replayed against the
filters. It prints one line per rack and a summary (racks built, median seconds to the plan).

Usage:
    .venv/bin/python bench/probe_build.py --sizes 40 --seeds 3,4 --attempts 6
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from probe_beam import replay_ok  # noqa: E402
from task_planner import single_racks  # noqa: E402

from tube_planner_daemon.task import TaskState, TaskStatus, plan_task  # noqa: E402
from tube_planner_daemon.task.build import _HORIZONS, _QUERY_S, plan_by_building  # noqa: E402

VARIANTS = {
    "fewest": {"horizons": (6, 9, 12, 14), "fewest_within": 14, "query_s": math.inf},
    "direct": {"horizons": _HORIZONS, "fewest_within": _HORIZONS[0], "query_s": _QUERY_S},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="40")
    ap.add_argument("--seeds", default="3", help="instance seeds, comma-separated (3 is the benchmark's)")
    ap.add_argument("--attempts", type=int, default=6)
    ap.add_argument("--attempt-s", type=float, default=2.5)
    ap.add_argument("--screen", type=float, default=2.0, help="fast-mode budget that screens out proved-infeasible racks [s]")
    args = ap.parse_args(argv)
    built: dict[str, list[float]] = {v: [] for v in VARIANTS}
    racks = 0
    for size in [int(x) for x in args.sizes.split(",")]:
        for seed in [int(x) for x in args.seeds.split(",")]:
            problems = single_racks(size, seed=seed)
            for i, p in enumerate(problems):
                screen = plan_task(p, timeout_s=args.screen)
                if screen.status is TaskStatus.INFEASIBLE:
                    continue
                racks += 1
                start = TaskState.from_problem(p)
                cells = [f"{size} tubes, seed {seed}, instance {i:2d} (fast mode {args.screen:g} s: {screen.status.value})"]
                for name, kw in VARIANTS.items():
                    t = time.monotonic()
                    plan = plan_by_building(start, deadline=t + args.attempts * args.attempt_s + 1.0,
                                            attempt_s=args.attempt_s, max_attempts=args.attempts, **kw)
                    dt = time.monotonic() - t
                    if plan is not None:
                        if not replay_ok(p, plan):
                            raise SystemExit(f"seed {seed} instance {i}: the {name} plan breaks the filters")
                        built[name].append(dt)
                    cells.append(f"{name}: {f'{len(plan)} moves in {dt:.1f} s' if plan else f'none ({dt:.1f} s)'}")
                print(" | ".join(cells), flush=True)
    print(f"{racks} racks not proved infeasible; {args.attempts} attempts of {args.attempt_s:g} s each")
    for name, ts in built.items():
        med = f", median {statistics.median(ts):.1f} s to the plan" if ts else ""
        print(f"  {name}: built {len(ts)}{med}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
