"""Benchmark of the footprint task planner alone (no grasp reasoning, no motion); prints a Markdown table.

The scenes of ``bench/combined_planner.py`` (one 5x10 rack, 10-25 random tubes of 3 types, goal
``111.222.33``), several seeds of 50 scenes each; the scenes the planner's proofs show infeasible
(a frozen cluster, a goal region the gripper cannot fill) are counted and left out. Per budget:
solved, median / p95 / max time, median and mean ``n_moves / lower_bound``.

    .venv/bin/python bench/footprint_task.py [--seeds 1,2,3,4] [--timeouts 1,3,5]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "bench"))

from combined_planner import TYPES, random_state  # noqa: E402

from tube_common.config import load_rack_types, load_tube_types  # noqa: E402
from tube_planner_daemon.footprint import FootprintFilter, footprint_for, packing_limit  # noqa: E402
from tube_planner_daemon.footprint_task import frozen_misplaced, plan_footprint_task  # noqa: E402
from tube_planner_daemon.grasps import load_grasp_table  # noqa: E402
from tube_planner_daemon.planner_config import load_planner_config  # noqa: E402
from tube_planner_daemon.planning_world import load_cell_config  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4", help="scene seeds, 50 scenes each")
    ap.add_argument("--timeouts", default="1,3,5", help="budgets [s] to compare")
    args = ap.parse_args()
    tt = load_tube_types()
    types = {ch: tt[name] for ch, name in TYPES.items()}
    fp = footprint_for(load_cell_config().urdf_path, load_rack_types()["rack_5x10"], types,
                       {ch: load_grasp_table(t.name) for ch, t in types.items()},
                       load_planner_config().motion.penetration_tolerance_m)
    scenes, frozen, packing = [], 0, 0
    for seed in (int(s) for s in args.seeds.split(",") if s):
        rng = np.random.default_rng(seed)
        for _ in range(50):
            state = random_state(rng)
            filt = FootprintFilter(state.layout, {"main": fp})
            if frozen_misplaced(filt, state):
                frozen += 1
            elif packing_limit(filt, state) is not None:
                packing += 1
            else:
                scenes.append((state, filt))
    print(f"Footprint task planner, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.node()} "
          f"({platform.machine()}, Python {platform.python_version()}), seeds {args.seeds}: "
          f"{len(scenes)} scenes planned, {frozen} with a frozen cluster and {packing} with an unfillable goal "
          f"region left out, load average {os.getloadavg()[0]:.1f}")
    print()
    print("| budget | solved | time median / p95 / max | n_moves / lower_bound median / mean |")
    print("|---|---|---|---|")
    for timeout in (float(t) for t in args.timeouts.split(",") if t):
        times, ratios, solved = [], [], 0
        for state, filt in scenes:
            res = plan_footprint_task(state, filt, timeout_s=timeout)
            times.append(res.time_s)
            if res.solved:
                solved += 1
                ratios.append(res.n_moves / max(1, res.lower_bound))
        print(f"| {timeout:g} s | {solved} / {len(scenes)} ({100.0 * solved / max(1, len(scenes)):.1f} %) | "
              f"{np.median(times):.3f} / {np.percentile(times, 95):.2f} / {max(times):.2f} s | "
              f"{np.median(ratios):.2f} / {np.mean(ratios):.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
