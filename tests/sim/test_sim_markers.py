"""The simulator's rviz markers from poses read under the cell lock (built outside it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb

from yumi_sim.markers import read_marker_poses, static_markers, tube_markers
from yumi_sim.scene import load_scene
from yumi_sim.world import SimWorld


def test_markers_are_built_from_the_poses_read_not_from_the_physics_later():
    scene = load_scene(Path(__file__).resolve().parent / "data" / "world_scene.yaml")
    with SimWorld(scene) as world:
        poses = read_marker_poses(world)
        assert static_markers(world, poses) == static_markers(world)
        assert tube_markers(world, poses) == tube_markers(world)
        assert set(poses.tubes) == set(world.tubes) and set(poses.racks) == {r.name for r in scene.racks}

        tube_id = sorted(world.tubes)[0]
        body = world.tubes[tube_id].body_id
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=world.client)
        pb.resetBasePositionAndOrientation(body, (pos[0], pos[1], pos[2] + 0.2), orn, physicsClientId=world.client)
        before, now = tube_markers(world, poses), tube_markers(world)
        # the first tube's two markers (body, cap) moved 20 cm up; the others are where they were
        assert np.allclose([m.xyz_world_m[2] - 0.2 for m in now[:2]], [m.xyz_world_m[2] for m in before[:2]])
        assert now[2:] == before[2:]
