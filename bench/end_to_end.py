"""End-to-end benchmark: seeded scenes arranged in the simulated cell in real time; the fault matrix.

    .venv/bin/python bench/end_to_end.py [--scenes 10] [--min-tubes 10] [--max-tubes 24]
                                         [--fault-seeds 5] [--kinds overload,slip,...] [--fault-tubes 6]

Every run brings up the whole cell (:class:`launch_py.session.CellSession`: its own master, ports
and logs), calls ``/tube_exec/arrange`` as an operator would and judges the result by the
simulator's ground truth. Prints two markdown tables:

1. scenes without faults: success %, moves, re-plans, tubes per hour (moves / wall time of the
   arrange call), the planning share of that time (from the tube log's job summary), and what
   the simulator's tube watch saw: tubes knocked out of their holes, tubes left leaning (each
   printed with what touched it last and the move under way);
2. the fault matrix: per kind, recovered % (arranged by ground truth), safely failed % (a failure
   with its reason and every tube accounted for), lost tubes.

Scenes: one 5x10 rack at the default pose, ``n`` tubes of 3 types at random holes (seeded), goal
``default`` (two columns per type: 10 holes each), at most 8 tubes per type: the gripper cannot
fill two neighbouring columns completely (its fingers need free neighbours; the planner proves
9 or 10 infeasible). Scenes the planner proves infeasible before planning (tubes standing in a
cluster where each blocks every grasp of the others) are replaced by the next draw, and counted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO))

from launch_py.session import CellSession, goal_met_rows, rows_of, tubes_accounted  # noqa: E402
from yumi_sim.fault_injection import FAULT_KINDS  # noqa: E402

GOAL = ["11..22..33"] * 5
TYPES = {"1": "blue_cap_16x100", "2": "red_cap_13x75", "3": "purple_cap_15x90"}
MAX_PER_TYPE = 8  # of the 10 holes a type's two goal columns have (see the module docstring)
FAULT_PARAMS = {"overload": "{delay_s: 1.5}", "egm_loss": "{n: 5}", "misdetect": "{type: 2}"}


def make_scene(seed: int, n_tubes: int) -> str:
    """A seeded scene: ``n_tubes`` (<= 24) of 3 types, at most 8 per type, at random holes."""
    rng = np.random.default_rng(seed)
    counts = [0, 0, 0]
    for _ in range(n_tubes):
        choices = [i for i in range(3) if counts[i] < MAX_PER_TYPE]
        counts[int(rng.choice(choices))] += 1
    tubes = [str(i + 1) for i in range(3) for _ in range(counts[i])]
    holes = rng.permutation(50)[:n_tubes]
    grid = ["."] * 50
    for h, t in zip(holes, tubes):
        grid[int(h)] = t
    state = "\n".join(" ".join(grid[r * 10:(r + 1) * 10]) for r in range(5))
    goal = "\n".join(" ".join(row) for row in GOAL)
    return yaml.safe_dump({
        "racks": [{"name": "main", "rack_type": "rack_5x10",
                   "pose": {"xyz": [0.40, 0.0, 0.0], "rpy": [0.0, 0.0, -1.5707963]},
                   "state": state + "\n", "goal": goal + "\n"}],
        "tube_types": TYPES,
    }, sort_keys=False)


class Screen:
    """The planner's proofs (a frozen cluster of tubes, a goal region the gripper cannot fill), run
    before a scene is arranged so that the success rate counts only scenes that can be arranged."""

    def __init__(self) -> None:
        from tube_common.config import load_rack_types, load_tube_types
        from tube_planner_daemon.footprint import footprint_for
        from tube_planner_daemon.grasps import load_grasp_table
        from tube_planner_daemon.planner_config import load_planner_config
        from tube_planner_daemon.planning_world import load_cell_config

        tt = load_tube_types()
        types = {ch: tt[name] for ch, name in TYPES.items()}
        grasps = {ch: load_grasp_table(t.name) for ch, t in types.items()}
        self.fp = footprint_for(load_cell_config().urdf_path, load_rack_types()["rack_5x10"], types, grasps,
                                load_planner_config().motion.penetration_tolerance_m)

    def why_not(self, scene_text: str) -> str:
        """Empty if no proof says the scene cannot be arranged, else the proof's name."""
        from tube_common.problem import parse_problem
        from tube_planner_daemon.footprint import FootprintFilter, packing_limit
        from tube_planner_daemon.footprint_task import frozen_misplaced
        from tube_planner_daemon.task import TaskState

        state = TaskState.from_problem(parse_problem(scene_text))
        filt = FootprintFilter(state.layout, {"main": self.fp})
        if frozen_misplaced(filt, state):
            return "frozen"
        return "packing" if packing_limit(filt, state) is not None else ""


def run_once(scene_text: str, work: Path, fault: tuple[str, int, str] | None = None, arm_policy: str = "both",
             plan_ahead: bool = True, lift_clearance_m: float | None = None) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    scene = work / "scene.yaml"
    scene.write_text(scene_text)
    n = sum(ch in "123456789" for ch in yaml.safe_load(scene_text)["racks"][0]["state"])
    out: dict = {"n_tubes": n}
    config: dict = {"arrange.yaml": {"arrange": {"plan_ahead": plan_ahead}}}
    if lift_clearance_m is not None:
        config["planner.yaml"] = {"motion": {"lift_clearance_m": lift_clearance_m}}
    with CellSession(scene, home=work / "cell", config=config) as cell:
        if fault is not None:
            kind, at_move, params = fault
            inj = cell.rosservice("/yumi_sim/inject_fault", f"{{kind: {kind}, at_move: {at_move}, params_yaml: '{params}'}}")
            if not inj.get("ok"):
                raise RuntimeError(f"inject_fault refused: {inj.get('message')}")
        t0 = time.monotonic()
        res = cell.rosservice("/tube_exec/arrange", f"{{goal_pattern: default, arm_policy: {arm_policy}}}")
        out["wall_s"] = time.monotonic() - t0
        truth = cell.ground_truth()
        jobs = [json.loads(line) for line in cell.tube_log.read_text().splitlines() if '"record": "job"' in line]
    rack = truth["racks"][0]
    last = jobs[-1] if jobs else {}
    out.update(success=bool(res["success"]), message=res["message"], n_moves=int(res["n_moves"]),
               n_replans=int(res["n_replans"]), faults=list(res["faults"] or []),
               arranged=goal_met_rows(rows_of(rack["state"]), GOAL) and not truth.get("loose_tubes"),
               accounted=tubes_accounted(truth), planning_s=last.get("planning_s", 0.0),
               planning_ahead_s=last.get("planning_ahead_s", 0.0),
               recognising_s=last.get("recognising_s", 0.0),
               executing_s=last.get("executing_s", 0.0),
               events=list(truth.get("tube_events") or []))
    return out


def pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f} %" if n else "-"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--min-tubes", type=int, default=10)
    ap.add_argument("--max-tubes", type=int, default=24)
    ap.add_argument("--fault-seeds", type=int, default=5)
    ap.add_argument("--fault-tubes", type=int, default=6, help="tubes in each fault-matrix scene")
    ap.add_argument("--kinds", default=",".join(FAULT_KINDS))
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--arm-policy", default="both", choices=("both", "left", "right"),
                    help="arm policy of the fault-free scenes (the issue's throughput target is for one arm)")
    ap.add_argument("--plan-ahead", default="on", choices=("on", "off", "both"),
                    help="arrange.plan_ahead in the cell's config; both: each fault-free scene with it off, then "
                         "on, and a paired comparison table")
    ap.add_argument("--lift-clearance-m", type=float, default=None,
                    help="planner.motion.lift_clearance_m of the fault-free scenes (default: config/planner.yaml's; "
                         "0 gives the lifts of before 2026-12-14, 10 cm)")
    args = ap.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    root = Path(tempfile.mkdtemp(prefix="bench_e2e_"))
    print(f"bench/end_to_end.py: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, work in {root}", flush=True)

    modes = {"on": (True,), "off": (False,), "both": (False, True)}[args.plan_ahead]
    rows: dict[bool, list[dict]] = {m: [] for m in modes}
    screen = Screen() if args.scenes else None
    replaced = 0
    for i in range(args.scenes):
        n = int(np.linspace(args.min_tubes, args.max_tubes, max(args.scenes, 2))[i]) if args.scenes > 1 else args.min_tubes
        seed = args.seed + i
        text = make_scene(seed, n)
        while screen is not None and screen.why_not(text):
            replaced += 1
            seed += 100000  # the next draw of the same size
            text = make_scene(seed, n)
        for mode in (modes if i % 2 == 0 else modes[::-1]):  # alternate the order: drift in load cancels
            r = run_once(text, root / f"scene{i}{'_ahead' if mode else ''}", arm_policy=args.arm_policy,
                         plan_ahead=mode, lift_clearance_m=args.lift_clearance_m)
            rows[mode].append(r)
            print(f"  scene {i}: {n} tubes, plan ahead {'on' if mode else 'off'}: {'ok' if r['arranged'] else 'FAILED'} "
                  f"{r['n_moves']} moves, {r['n_replans']} re-plans, {r['wall_s']:.0f} s (recognising "
                  f"{r['recognising_s']:.0f} s, planning {r['planning_s']:.1f} s + {r['planning_ahead_s']:.1f} s "
                  f"ahead, executing {r['executing_s']:.0f} s): {r['message'][:120]}", flush=True)
            for e in r["events"]:  # the simulator's tube watch: tubes knocked out of a hole, or leaning
                print(f"    tube watch: {e['message']}", flush=True)
    if args.scenes:
        print(f"\n{replaced} drawn scene(s) proved infeasible by the planner (a frozen cluster of tubes or a goal region "
              "the gripper cannot fill) were replaced by the next draw of the same size.")
        print("\n| scenes | tubes | arm policy | plan ahead | arranged (ground truth) | moves median | re-plans median "
              "| tubes/hour median | planning share median | tube watch: out / leaning (scenes) |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for mode in modes:
            rs = rows[mode]
            ok = [r for r in rs if r["arranged"]]
            tph = [3600.0 * r["n_moves"] / r["wall_s"] for r in ok if r["n_moves"]]
            share = [r["planning_s"] / r["wall_s"] for r in ok]
            print(f"| {len(rs)} | {args.min_tubes}-{args.max_tubes} | {args.arm_policy} | {'on' if mode else 'off'} | "
                  f"{pct(len(ok), len(rs))} | {statistics.median([r['n_moves'] for r in rs]):.0f} | "
                  f"{statistics.median([r['n_replans'] for r in rs]):.0f} | {statistics.median(tph) if tph else 0:.0f} | "
                  f"{100 * statistics.median(share) if share else 0:.0f} % | "
                  f"{sum(e['kind'] == 'out' for r in rs for e in r['events'])} / "
                  f"{sum(e['kind'] == 'lean' for r in rs for e in r['events'])} "
                  f"({sum(1 for r in rs if r['events'])}) |")
        if len(modes) == 2:
            pairs = [(a, b) for a, b in zip(rows[False], rows[True]) if a["arranged"] and b["arranged"]]
            if pairs:
                gain = [a["wall_s"] / b["wall_s"] for a, b in pairs]
                print(f"\nPaired ({len(pairs)} scenes arranged both ways): wall time off / on median {statistics.median(gain):.3f} "
                      f"(min {min(gain):.3f}, max {max(gain):.3f}); planning the robot waited for, median "
                      f"{statistics.median([a['planning_s'] for a, _ in pairs]):.1f} s off, "
                      f"{statistics.median([b['planning_s'] for _, b in pairs]):.1f} s on.")

    if kinds and args.fault_seeds:
        print("\n| fault | runs | recovered | safely failed | lost tubes | faults seen |")
        print("|---|---|---|---|---|---|")
        for kind in kinds:
            res = []
            for s in range(args.fault_seeds):
                at = s % 3 if kind != "misdetect" else -1
                r = run_once(make_scene(args.seed + 500 + s, args.fault_tubes), root / f"{kind}{s}",
                             (kind, at, FAULT_PARAMS.get(kind, "")))
                res.append(r)
                print(f"  {kind} seed {s}: {'recovered' if r['arranged'] else 'not arranged'}: {r['message'][:140]}",
                      file=sys.stderr, flush=True)
            rec = sum(r["arranged"] and r["success"] for r in res)
            safe = sum((not r["success"]) and bool(r["message"]) and r["accounted"] == r["n_tubes"] for r in res)
            lost = sum(max(0, r["n_tubes"] - r["accounted"]) for r in res)
            seen = sorted({f for r in res for f in r["faults"]})
            print(f"| {kind} | {len(res)} | {pct(rec, len(res))} | {pct(safe, len(res))} | {lost} | {', '.join(seen) or '-'} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
