"""What one physics tick of the simulated cell costs with an arm over a full rack; prints a table.

    .venv/bin/python bench/physics_step.py [--scene config/scenes/buffer.yaml] [--ticks 250]

The right arm's TCP is servoed (pointing down) to poses above the first rack of the scene,
the arm settles for 6 s of simulated time, then ``--ticks`` ticks are timed (wall clock,
``SimWorld.step``). Each pose is measured with the contact breaking threshold of
``config/sim.yaml`` and with bullet's default (0.02 m), in one run, alternating, so the
ratio holds on a noisy machine. "awake" counts the tubes bullet simulates (a sleeping tube's
velocity is exactly zero).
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

BULLET_DEFAULT_M = 0.02
# TCP offsets from the rack frame (bottom centre) [m]: over the rack's middle and 12 cm beside it.
POSES = (
    ("high: 25 cm over the rack", (0.0, 0.0, 0.25)),
    ("low: 13 cm over the rack", (0.0, 0.0, 0.13)),
    ("low: 13 cm up, 12 cm beside it", (0.0, 0.12, 0.13)),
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
            T[:3, 3] = rack[:3, 3] + np.asarray(offset)
            sol = kin.ik(T, world.arm_q_rad(Arm.RIGHT), ik, rng)
            if not sol.success:
                rows.append((label, float("nan"), -1))
                continue
            world.set_arm_target_rad(Arm.RIGHT, sol.q_rad)
            world.step(1500)
            t0 = time.perf_counter()
            world.step(ticks)
            rows.append((label, (time.perf_counter() - t0) / ticks * 1e3, awake_tubes(world)))
        return rows
    finally:
        world.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=Path("config/scenes/buffer.yaml"))
    ap.add_argument("--ticks", type=int, default=250)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    configured = load_sim_config().contact_breaking_threshold_m
    n_tubes = sum(1 for r in load_scene(args.scene).racks for _ in r.tubes())
    results: dict[float, list[list[tuple[str, float, int]]]] = {configured: [], BULLET_DEFAULT_M: []}
    for _ in range(args.repeats):
        for thr in (configured, BULLET_DEFAULT_M):
            results[thr].append(measure(args.scene, thr, args.ticks))
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"physics tick, scene {args.scene} ({n_tubes} tubes), {args.ticks} ticks x {args.repeats} runs per cell, "
          f"python {platform.python_version()}, {stamp}, {os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}")
    print()
    print(f"| TCP pose | ms per tick, threshold {configured} m (median) | awake tubes | "
          f"ms per tick, bullet default {BULLET_DEFAULT_M} m (median) | awake tubes | ratio |")
    print("|---|---|---|---|---|---|")
    for i, (label, _) in enumerate(POSES):
        a = [run[i] for run in results[configured]]
        b = [run[i] for run in results[BULLET_DEFAULT_M]]
        ma, mb = float(np.median([r[1] for r in a])), float(np.median([r[1] for r in b]))
        print(f"| {label} | {ma:.2f} | {max(r[2] for r in a)} | {mb:.2f} | {max(r[2] for r in b)} | {mb / ma:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
