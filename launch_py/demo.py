"""``make demo`` (``python -m launch_py.demo [--scene FILE] [--goal G]``): a full arrangement, headless.

Brings the whole cell up with ``tube-bringup`` on a free loopback port (its own ROS master,
its own configuration copy with free EGM/CAN ports, logs in a temporary folder), checks that
it answers (``/joint_states`` rate, the simulator's real-time factor), calls
``/tube_exec/arrange`` as an operator would, prints the progress and the final report (checked
against the simulator's ground truth) and shuts everything down. Exit 0 when the rack was
arranged, 1 otherwise, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

import yaml

from launch_py.session import CellSession, goal_met_rows, rows_of
from tube_common.errors import TubeError
from tube_exec.goals import load_named_goals, resolve_goal
from yumi_sim.scene import default_scene_path, load_scene

MEASURE_S = 3.0
STARTUP_TIMEOUT_S = 240.0


def _goal_text(scene, goal: str | None) -> str:
    if goal:
        return goal
    racks = [r for r in scene.racks if r.goal is not None]
    if len(racks) == len(scene.racks) == 1:
        return ";".join(racks[0].goal)
    if racks and len(racks) == len(scene.racks):
        return yaml.safe_dump({r.name: ";".join(r.goal) for r in racks}, default_flow_style=True).strip()
    return "default"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns the exit code."""
    parser = argparse.ArgumentParser(prog="demo", description="Arrange a rack in the simulated cell, headless.")
    parser.add_argument("--scene", type=Path, default=None, help="scene file (default config/scenes/default.yaml)")
    parser.add_argument("--goal", default=None, help="goal pattern (default: the scene's goal)")
    args = parser.parse_args(argv)
    scene_path = (args.scene if args.scene is not None else default_scene_path()).resolve()
    try:
        scene = load_scene(scene_path)
    except TubeError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    goal = _goal_text(scene, args.goal)

    home = Path(tempfile.mkdtemp(prefix="tube_demo_"))
    print(f"demo: bringing the whole cell up headless (logs in {home})", flush=True)
    try:
        cell = CellSession(scene_path, home=home, startup_timeout_s=STARTUP_TIMEOUT_S)
    except RuntimeError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 1
    os.environ.update({k: cell.env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME", "ROS_LOG_DIR",
                                                 "TUBE_CONFIG_DIR")})
    cfg_dir = cell.config_dir
    try:
        t_up = cell.startup_s
        import rospy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from tube_arrange.msg import ArrangeProgress
        from tube_arrange.srv import Arrange, GetGroundTruth

        rospy.init_node("tube_demo", anonymous=True, disable_signals=True)
        stamps: list[float] = []
        sub = rospy.Subscriber("/joint_states", JointState, lambda _m: stamps.append(time.monotonic()),
                               queue_size=100, tcp_nodelay=True)
        time.sleep(0.5)
        stamps.clear()
        time.sleep(MEASURE_S)
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
        sub.unregister()
        rtf = rospy.wait_for_message("/yumi_sim/real_time_factor", Float64, timeout=5.0).data
        truth_srv = rospy.ServiceProxy("/yumi_sim/get_ground_truth", GetGroundTruth)
        before = yaml.safe_load(truth_srv().state_yaml)
        print(f"demo: cell up in {t_up:.1f} s; scene {scene_path.name}: {len(scene.racks)} rack(s), {scene.n_tubes} tubes; "
              f"/joint_states {rate:.0f} Hz; simulator real-time factor {rtf:.3f}")
        for rack in before["racks"]:
            print(f"  rack {rack['name']} before:")
            for row in str(rack["state"]).strip().splitlines():
                print(f"    {row}")
        print(f"demo: rosservice call /tube_exec/arrange \"{{goal_pattern: '{goal}'}}\"", flush=True)

        def on_progress(m) -> None:
            where = f" move {m.move_index + 1}/{m.n_moves}" if m.move_index >= 0 else ""
            print(f"  [{m.phase}]{where} {m.message}", flush=True)

        prog = rospy.Subscriber("/tube_exec/progress", ArrangeProgress, on_progress, queue_size=50)
        t0 = time.monotonic()
        res = rospy.ServiceProxy("/tube_exec/arrange", Arrange)(goal_pattern=goal, arm_policy="both", dry_run=False)
        wall = time.monotonic() - t0
        time.sleep(0.2)
        prog.unregister()
        after = yaml.safe_load(truth_srv().state_yaml)
        print(f"demo: {'ARRANGED' if res.success else 'FAILED'}: {res.message}")
        print(f"  moves {res.n_moves}, re-plans {res.n_replans}, faults {list(res.faults) or 'none'}, "
              f"{res.elapsed_s:.1f} s ({3600.0 * res.n_moves / max(wall, 1e-6):.0f} tubes per hour)")
        for rack in after["racks"]:
            print(f"  rack {rack['name']} after (ground truth):")
            for row in str(rack["state"]).strip().splitlines():
                print(f"    {row}")
        loose = after.get("loose_tubes") or []
        print(f"  loose tubes: {len(loose)}")
        for event in after.get("tube_events") or []:  # the simulator's tube watch: how each came loose
            print(f"    {event['message']}")
        agrees = None
        if goal.strip() != "from_rack":
            # every rack against its goal, by the simulator's ground truth (typed, named or
            # several-rack goals alike, resolved as the executive resolves them)
            truth_rows = {r["name"]: rows_of(r["state"]) for r in after["racks"]}
            shapes = {n: (len(rows), len(rows[0]) if rows else 0) for n, rows in truth_rows.items()}
            try:
                goals = resolve_goal(goal, shapes, load_named_goals())
            except TubeError as exc:
                print(f"  the goal cannot be checked against the ground truth: {exc}")
            else:
                agrees = not loose and all(
                    goal_met_rows(truth_rows[n], list(rows)) for n, rows in goals.items() if n in truth_rows
                ) and set(goals) <= set(truth_rows)
                print(f"  ground truth {'matches' if agrees else 'DOES NOT match'} the goal "
                      f"({', '.join(sorted(goals))})")
        log_path = cfg_dir.parent / "tube_log.jsonl"
        if log_path.exists():
            records = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
            moves = [r for r in records if r.get("record") == "move"]
            print(f"  tube log {log_path}: {len(moves)} move record(s)")
        rospy.signal_shutdown("demo done")
        return 0 if res.success and agrees is not False else 1
    except Exception as exc:  # report any failure as one line, never a traceback
        print(f"demo: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        code = cell.close()
        print(f"demo: cell shut down (bring-up exit code {code})")


if __name__ == "__main__":
    sys.exit(main())
