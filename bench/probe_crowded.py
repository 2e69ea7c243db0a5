"""Probe (docs/task_planner.md, round 13): the fast mode on more crowded single racks than the
benchmark's twelve per size, with this version's settings or round 12's.

Racks are drawn as ``bench/task_planner.py`` draws them (one 5x10 rack, seeds given by
``--seeds``; 3 is the benchmark's), 12 per seed and size. Each gets ``plan_task`` with a 10 s
budget; plans are replayed against the filters. ``--round12`` restores round 12's settings of
stage 2a (build.py: the fewest moves within horizons 6, 9, 12, 14 for every sub-goal, no cap;
until 0.8 of the time left; only from 75 % full; stage 0 with 0.1 of the budget on crowded racks)
so that both can be compared in one sitting; ``--workers 1`` runs the building attempts one after
another, as before round 14. Prints the racks solved, those that timed out, the
number proved infeasible, and the medians over the solved racks.

Usage:
    .venv/bin/python bench/probe_crowded.py --sizes 35,40 --seeds 3,4,5
    .venv/bin/python bench/probe_crowded.py --sizes 35,40 --seeds 3,4,5 --round12
    .venv/bin/python bench/probe_crowded.py --sizes 40 --seeds 3,4,5 --workers 1   # round 14: attempts one by one
    .venv/bin/python bench/probe_crowded.py --sizes 40 --seeds 3,4,5 --no-deep     # round 19: without the deep beam run
    .venv/bin/python bench/probe_crowded.py --sizes 40 --racks 3-2,4-11           # only these racks (seed-instance)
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

import tube_planner_daemon.task.build as build  # noqa: E402
import tube_planner_daemon.task.search as search  # noqa: E402
from tube_planner_daemon.task import TaskState, TaskStatus, plan_task  # noqa: E402


def round12() -> None:
    """Round 12's stage 2a, in this process."""
    attempt = build.build_attempt
    build.build_attempt = lambda *a, **kw: attempt(*a, horizons=(6, 9, 12, 14), fewest_within=14,
                                                   query_s=math.inf, **kw)
    search._BUILD_SHARE = 0.8
    search._STUCK_BUILD_DENSITY = search._BUILD_DENSITY
    search._FOCUSED_SHARE_CROWDED = search._FOCUSED_SHARE
    search._BUILD_WORKERS = 1  # the patched attempts run in this process only (workers import build.py afresh)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="35,40")
    ap.add_argument("--seeds", default="3,4,5")
    ap.add_argument("--timeout", type=float, default=10.0)
    ap.add_argument("--round12", action="store_true", help="round 12's settings of stage 2a")
    ap.add_argument("--workers", type=int, default=None,
                    help="building attempts at once (search._BUILD_WORKERS; 1: one after another, as before round 14)")
    ap.add_argument("--no-deep", action="store_true",
                    help="without the crowded racks' deep beam run (search._BEAM_DEEP_CROWDED, round 19)")
    ap.add_argument("--racks", default=None, help="only these racks, as seed-instance (e.g. 3-2,4-11)")
    args = ap.parse_args(argv)
    only = None if args.racks is None else set(args.racks.split(","))
    if args.round12:
        round12()
    label = "round 12" if args.round12 else "this version"
    if args.no_deep:
        search._BEAM_DEEP_CROWDED = None
        label += ", no deep beam run"
    if args.workers is not None:
        search._BUILD_WORKERS = args.workers
        label += f", {args.workers} building worker{'s' if args.workers > 1 else ''}"
    for size in [int(x) for x in args.sizes.split(",")]:
        solved, timeouts, ratios, times, infeasible = [], [], [], [], 0
        for seed in [int(x) for x in args.seeds.split(",")]:
            problems = single_racks(size, seed=seed)
            for i, p in enumerate(problems):
                if only is not None and f"{seed}-{i}" not in only:
                    continue
                t = time.perf_counter()
                res = plan_task(p, timeout_s=args.timeout)
                dt = time.perf_counter() - t
                if res.status is TaskStatus.INFEASIBLE:
                    infeasible += 1
                elif res.moves:
                    st = TaskState.from_problem(p)
                    index = {h: k for k, h in enumerate(st.layout.holes) if h is not None}
                    if not replay_ok(p, [(index[m.src], index[m.dst]) for m in res.moves]):
                        raise SystemExit(f"seed {seed} instance {i}: the plan breaks the filters")
                    solved.append(f"{seed}-{i}")
                    ratios.append(res.n_moves / res.lower_bound)
                    times.append(dt)
                else:
                    timeouts.append(f"{seed}-{i}")
        rest = len(solved) + len(timeouts)
        med = (f"; median n_moves/lower_bound {statistics.median(ratios):.3f}, median time {statistics.median(times):.2f} s"
               if solved else "")
        print(f"{size} tubes ({label}, seeds {args.seeds}): {infeasible} proved infeasible; solved {len(solved)} of the "
              f"other {rest}: {' '.join(solved) or '-'}; timeouts: {' '.join(timeouts) or '-'}{med}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
