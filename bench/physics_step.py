"""What one physics tick of the simulated cell costs with an arm over a full rack; prints a table.

    .venv/bin/python bench/physics_step.py [--scene config/scenes/buffer.yaml] [--ticks 250]
                                           [--thresholds 0.02,0.01,0.005] [--repeats 3]

The right arm's TCP is servoed (pointing down) to poses above the first rack of the scene,
the arm settles for 6 s of simulated time, then ``--ticks`` ticks are timed (wall clock,
``SimWorld.step``). Each pose is measured with each contact breaking threshold (the first is
the reference of the ratios), in one run, alternating, so the ratios hold on a noisy machine.
"awake" counts the tubes bullet simulates (a sleeping tube's velocity is exactly zero).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as pb

from tube_common.plan import Arm
from tube_planner_daemon.kinematics import load_arm_kinematics
from tube_planner_daemon.planner_config import IKConfig
from yumi_sim.robot_config import load_robot_config
from yumi_sim.scene import load_scene
from yumi_sim.sim_config import load_sim_config
from yumi_sim.world import SimWorld

# TCP targets: offsets from the first rack's frame (bottom centre) [m], or a tube id: the TCP
# 10 mm above that tube's cap, the fingers open to its cap + 4 mm a side, as on the approach of a
# pick (a contact, if any, is named in the table).
POSES = (
    ("high: 25 cm over the rack", (0.0, 0.0, 0.25)),
    ("low: 13 cm over the rack", (0.0, 0.0, 0.13)),
    ("low: 13 cm up, 12 cm beside it", (0.0, 0.12, 0.13)),
    ("10 mm above a tube's cap (middle of the rack), fingers open", "middle"),
)


def awake_tubes(world: SimWorld) -> int:
    return sum(any(v != 0.0 for v in sum(pb.getBaseVelocity(t.body_id, physicsClientId=world.client), ()))
               for t in world.tubes.values())


def measure(scene_path: Path, threshold_m: float, ticks: int) -> list[tuple[str, float, int]]:
    cfg = dataclasses.replace(load_sim_config(), contact_breaking_threshold_m=threshold_m)
    robot = load_robot_config()
    world = SimWorld(load_scene(scene_path), config=cfg, robot=robot)
    try:
        kin = load_arm_kinematics(robot.urdf_path, Arm.RIGHT)
        ik = IKConfig(tolerance_m=1e-4, tolerance_rad=1e-3, max_iterations=200, restarts=8, damping=1e-3)
        rack = world.T_world_rack(load_scene(scene_path).racks[0].name)
        rng = np.random.default_rng(0)
        rows = []
        for label, offset in POSES:
            T = np.eye(4)
            T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # TCP z pointing down
            if offset == "middle":
                tube = min(world.tubes.values(),
                           key=lambda t: float(np.linalg.norm(world.tube_pose_world(t.tube_id)[0][:2] - rack[:2, 3])))
                bottom, _ = world.tube_pose_world(tube.tube_id)
                world.command_fingers(Arm.RIGHT, tube.tube_type.cap_diameter_m + 0.008, 10.0)
                T[:3, :3] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # fingers along the other axis
                T[:3, 3] = bottom + [0.0, 0.0, tube.tube_type.height_m + 0.010]
            else:
                T[:3, 3] = rack[:3, 3] + np.asarray(offset)
            sol = kin.ik(T, world.arm_q_rad(Arm.RIGHT), ik, rng)
            if not sol.success:
                rows.append((label, float("nan"), -1))
                continue
            world.set_arm_target_rad(Arm.RIGHT, sol.q_rad)
            world.step(1500)
            t0 = time.perf_counter()
            world.step(ticks)
            dt_ms = (time.perf_counter() - t0) / ticks * 1e3
            names = {t.body_id: t.tube_id for t in world.tubes.values()}
            touching = sorted({f"{world._link_name.get(c[3], c[3])}-{names.get(c[2], f'body {c[2]}')}"
                               for c in pb.getContactPoints(bodyA=world.robot_id, physicsClientId=world.client)})
            if touching:
                label += f" (touching: {', '.join(touching)})"
            rows.append((label, dt_ms, awake_tubes(world)))
        return rows
    finally:
        world.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=Path("config/scenes/buffer.yaml"))
    ap.add_argument("--ticks", type=int, default=250)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--thresholds", default="0.02,0.01,0.005", help="contact breaking thresholds [m], comma-separated")
    args = ap.parse_args(argv)
    thresholds = [float(x) for x in args.thresholds.split(",")]
    configured = load_sim_config().contact_breaking_threshold_m
    n_tubes = sum(1 for r in load_scene(args.scene).racks for _ in r.tubes())
    results: dict[float, list[list[tuple[str, float, int]]]] = {t: [] for t in thresholds}
    for _ in range(args.repeats):
        for thr in thresholds:
            results[thr].append(measure(args.scene, thr, args.ticks))
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"physics tick, scene {args.scene} ({n_tubes} tubes), {args.ticks} ticks x {args.repeats} runs per cell, "
          f"python {platform.python_version()}, {stamp}, {os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}; "
          f"config/sim.yaml has {configured} m")
    print()
    head = " | ".join(f"threshold {t} m: ms per tick (median), awake tubes, ratio" for t in thresholds)
    print(f"| TCP pose | {head} |")
    print("|---|" + "---|" * len(thresholds))
    for i, _ in enumerate(POSES):
        cells = []
        ref = None
        label = ""
        for t in thresholds:
            runs = [run[i] for run in results[t]]
            label = max([label] + [r[0] for r in runs], key=len)
            ms = float(np.median([r[1] for r in runs]))
            ref = ms if ref is None else ref
            cells.append(f"{ms:.2f}, {max(r[2] for r in runs)}, {ms / ref:.2f}")
        print(f"| {label} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
