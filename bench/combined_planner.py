"""Benchmark of the combined planner on seeded random scenes; prints a Markdown table.

One 5x10 rack in front of the robot (the default scene's pose), 10-25 tubes of 3 types at random
holes, a goal of three column groups (``111.222.33``). Per scene: fully planned or not, moves,
re-explorations, time per move in grasp reasoning (GR) and motion planning (MP), total time.

    .venv/bin/python bench/combined_planner.py [--scenes 50] [--seed 1] [--timeout S] [--jsonl FILE]
        [--no-footprint] [--feasible-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from tube_common.config import load_rack_types, load_tube_types  # noqa: E402
from tube_common.problem import parse_problem  # noqa: E402
from tube_planner_daemon.combined import CombinedPlanner  # noqa: E402
from tube_planner_daemon.footprint import FootprintFilter, packing_limit  # noqa: E402
from tube_planner_daemon.footprint_task import frozen_misplaced  # noqa: E402
from tube_planner_daemon.planning_world import RackPlacement  # noqa: E402
from tube_planner_daemon.task import TaskState  # noqa: E402
from tube_planner_daemon.transforms import make_transform, rpy_to_matrix  # noqa: E402

TYPES = {"1": "blue_cap_16x100", "2": "red_cap_13x75", "3": "purple_cap_15x90"}
GOAL = ["111.222.33"] * 5  # 15 / 15 / 10 holes per type, a free column between groups
CAPACITY = (15, 15, 10)


def random_state(rng: np.random.Generator) -> TaskState:
    """10-25 tubes of 3 types (within the goal's capacity per type) at random holes."""
    n = int(rng.integers(10, 26))
    counts = [0, 0, 0]
    for _ in range(n):
        free = [t for t in range(3) if counts[t] < CAPACITY[t]]
        counts[int(rng.choice(free))] += 1
    chars = [str(t + 1) for t in range(3) for _ in range(counts[t])]
    holes = rng.choice(50, size=n, replace=False)
    grid = ["."] * 50
    for h, ch in zip(holes, chars):
        grid[int(h)] = ch
    rows = ["".join(grid[r * 10:(r + 1) * 10]) for r in range(5)]
    text = json.dumps({"racks": [{"name": "main", "rack_type": "rack_5x10", "state": "\n".join(rows),
                                  "goal": "\n".join(GOAL)}], "tube_types": TYPES})
    return TaskState.from_problem(parse_problem(text))


def proved_infeasible(planner: CombinedPlanner, state: TaskState) -> str:
    """``frozen`` or ``packing`` when the planner's proofs show ``state`` cannot be arranged, else ``""``."""
    filt = FootprintFilter(state.layout, planner.footprints)
    if frozen_misplaced(filt, state):
        return "frozen"
    if packing_limit(filt, state) is not None:
        return "packing"
    return ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jsonl", type=Path, default=None, help="also write one JSON line per scene")
    ap.add_argument("--timeout", type=float, default=None, help="per-scene budget [s] (planner.yaml's by default)")
    ap.add_argument("--no-footprint", action="store_true", help="plan without the gripper's footprint filter (for comparison)")
    ap.add_argument("--feasible-only", action="store_true",
                    help="replace every drawn scene that is proved infeasible (a frozen cluster, a goal region "
                         "the gripper cannot fill) by the next draw, until --scenes remain")
    args = ap.parse_args()
    tt = load_tube_types()
    types = {ch: tt[name] for ch, name in TYPES.items()}
    T = make_transform(rpy_to_matrix((0.0, 0.0, -math.pi / 2)), (0.40, 0.0, 0.0))
    rack = RackPlacement("main", load_rack_types()["rack_5x10"], T)
    rng = np.random.default_rng(args.seed)
    rows = []
    out = args.jsonl.open("w") if args.jsonl else None
    with CombinedPlanner([rack], types) as planner:
        if args.timeout is not None:
            eff = dataclasses.replace(planner.cfg.effort, total_timeout_s=args.timeout)
            planner.cfg = dataclasses.replace(planner.cfg, effort=eff)
        if args.no_footprint:
            planner.footprints = {}
        replaced: list[str] = []
        for i in range(args.scenes):
            state = random_state(rng)
            while args.feasible_only:
                why = proved_infeasible(planner, state)
                if not why:
                    break
                replaced.append(why)
                state = random_state(rng)
            t0 = time.perf_counter()
            res = planner.plan(state)
            total = time.perf_counter() - t0
            n = len(res.moves)
            row = {
                "scene": i, "tubes": sum(1 for _ in state.tubes()), "misplaced": state.misplaced(),
                "status": res.status, "moves": n, "reexplorations": res.exploration["reexplorations"],
                "gr_s": sum(res.gr_times_s), "mp_s": sum(res.mp_times_s), "total_s": total,
                "per_move_s": total / n if n else float("nan"), "reason": res.reason[:160],
            }
            rows.append(row)
            print(f"scene {i:3d}: {row['status']:8s} tubes {row['tubes']:2d} moves {n:2d} "
                  f"re-expl {row['reexplorations']:2d} total {total:6.2f} s", file=sys.stderr, flush=True)
            if out:
                out.write(json.dumps(row) + "\n")
    if out:
        out.close()
    solved = [r for r in rows if r["status"] == "solved"]
    per_move = [r["total_s"] / r["moves"] for r in solved if r["moves"]]
    gr_move = [r["gr_s"] / r["moves"] for r in solved if r["moves"]]
    mp_move = [r["mp_s"] / r["moves"] for r in solved if r["moves"]]
    big = [r["total_s"] for r in solved if r["moves"] >= 18]

    def med(v):
        return f"{statistics.median(v):.2f}" if v else "-"

    def pct(v, q):
        return f"{float(np.percentile(v, q)):.2f}" if v else "-"

    print(f"Combined planner benchmark, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()} ({platform.processor() or platform.machine()}, Python {platform.python_version()}), "
          f"{args.scenes} scenes, seed {args.seed}, budget {planner.cfg.effort.total_timeout_s:.0f} s per scene"
          f"{', without the footprint filter' if args.no_footprint else ''}, load average {os.getloadavg()[0]:.1f}")
    if args.feasible_only:
        frozen = sum(1 for w in replaced if w == "frozen")
        print(f"\nScenes drawn: {args.scenes + len(replaced)}; {len(replaced)} proved infeasible before planning and "
              f"replaced by the next draw ({frozen} with a frozen cluster of tubes, {len(replaced) - frozen} with a goal "
              "region the gripper cannot fill).")
    print()
    print("| metric | value |")
    print("|---|---|")
    proved = [r for r in rows if r["status"] == "infeasible"]
    rest = len(rows) - len(proved)
    print(f"| fully planned | {len(solved)}/{len(rows)} ({100.0 * len(solved) / max(1, len(rows)):.0f} %) |")
    print(f"| proved infeasible (reason given) | {len(proved)}/{len(rows)} |")
    print(f"| fully planned, of the scenes not proved infeasible | {len(solved)}/{rest} "
          f"({100.0 * len(solved) / max(1, rest):.0f} %) |")
    print(f"| moves / misplaced tubes (median, solved) | "
          f"{med([r['moves'] / r['misplaced'] for r in solved if r['misplaced']])} |")
    print(f"| moves per scene (median, solved) | {med([r['moves'] for r in solved])} |")
    print(f"| re-explorations per scene (median / max, solved) | {med([r['reexplorations'] for r in solved])} / "
          f"{max([r['reexplorations'] for r in solved], default=0)} |")
    print(f"| time per move, all [s] (median / p90) | {med(per_move)} / {pct(per_move, 90)} |")
    print(f"| time per move, grasp reasoning [s] (median) | {med(gr_move)} |")
    print(f"| time per move, motion planning [s] (median) | {med(mp_move)} |")
    print(f"| total time per scene [s] (median / max, solved) | {med([r['total_s'] for r in solved])} / "
          f"{max([r['total_s'] for r in solved], default=float('nan')):.2f} |")
    print(f"| total time, scenes with >= 18 moves [s] (median / max) | {med(big)} / {max(big, default=float('nan')):.2f} |")
    failed = [r for r in rows if r["status"] != "solved"]
    if failed:
        print()
        print("Not fully planned:")
        for r in failed:
            print(f"- scene {r['scene']} ({r['tubes']} tubes): {r['status']}: {r['reason']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
