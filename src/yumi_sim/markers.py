"""What the simulated cell looks like, as plain marker values for rviz (ROS-free).

The robot model shows the robot only; these markers show the rest of the cell from the
physics: the table, every rack's floor and hole walls, every tube (transparent body, coloured
cap) where it physically is. The node converts them to ``visualization_msgs/MarkerArray`` on
``/yumi_sim/markers`` (frame ``world``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

__all__ = ["BoxMarker", "CylinderMarker", "MarkerPoses", "read_marker_poses", "static_markers", "tube_markers",
           "rack_box_geometry"]


@dataclass(frozen=True)
class BoxMarker:
    """A box: centre (3,) [m] and orientation quaternion xyzw in world, size (3,) [m], rgba."""

    ns: str
    id: int
    xyz_world_m: tuple[float, float, float]
    quat_world_xyzw: tuple[float, float, float, float]
    size_m: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class CylinderMarker:
    """A cylinder along its local z: centre, orientation (xyzw), diameter and height [m], rgba."""

    ns: str
    id: int
    xyz_world_m: tuple[float, float, float]
    quat_world_xyzw: tuple[float, float, float, float]
    diameter_m: float
    height_m: float
    rgba: tuple[float, float, float, float]


def rack_box_geometry(rack_type) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(centre in the rack frame, full size) [m] of a rack's floor and hole walls."""
    rt = rack_type
    sx, sy = rt.size_x_m, rt.size_y_m
    wall_h = rt.height_m - rt.base_m
    zc = rt.base_m + wall_h / 2.0
    outer = rt.wall_m + rt.border_m
    boxes = [((0.0, 0.0, rt.base_m / 2.0), (sx, sy, rt.base_m))]
    for k in range(rt.rows + 1):
        y = (rt.rows / 2.0 - k) * rt.pitch_y_m
        t = rt.wall_m
        if k in (0, rt.rows):
            t = outer
            y = float(np.copysign(sy / 2.0 - t / 2.0, y))
        boxes.append(((0.0, y, zc), (sx, t, wall_h)))
    for k in range(rt.cols + 1):
        x = (k - rt.cols / 2.0) * rt.pitch_x_m
        t = rt.wall_m
        if k in (0, rt.cols):
            t = outer
            x = float(np.copysign(sx / 2.0 - t / 2.0, x))
        boxes.append(((x, 0.0, zc), (t, sy, wall_h)))
    return boxes


@dataclass(frozen=True)
class MarkerPoses:
    """What the markers need from the physics: rack name -> (T_world_rack (4, 4), quaternion
    xyzw), tube id -> (bottom centre (3,) [m], quaternion xyzw). Read it under the cell lock
    (:func:`read_marker_poses`, one pybullet query per tube) and build the markers outside it."""

    racks: dict[str, tuple[np.ndarray, tuple[float, ...]]]
    tubes: dict[str, tuple[np.ndarray, np.ndarray]]


def read_marker_poses(world) -> MarkerPoses:
    """The present poses of every rack and tube (hold the cell lock)."""
    racks = {rack.name: (world.T_world_rack(rack.name), tuple(pb.getQuaternionFromEuler(world.rack_pose_world(rack.name)[1])))
             for rack in world.scene.racks}
    tubes = {tube_id: world.tube_pose_world(tube_id) for tube_id in world.tubes}
    return MarkerPoses(racks, tubes)


def static_markers(world, poses: MarkerPoses | None = None) -> list[BoxMarker]:
    """The table and the racks at their present poses (call again after a rack moved), from
    ``poses`` (default: read now)."""
    poses = poses if poses is not None else read_marker_poses(world)
    t = world.robot_config.table
    out = [BoxMarker("table", 0, (t.center_xy_world_m[0], t.center_xy_world_m[1], t.top_z_world_m - t.thickness_m / 2.0),
                     (0.0, 0.0, 0.0, 1.0), (t.size_xy_m[0], t.size_xy_m[1], t.thickness_m), t.color_rgba)]
    for rack in world.scene.racks:
        T, quat = poses.racks[rack.name]
        for i, (centre, size) in enumerate(rack_box_geometry(rack.rack_type)):
            c = T[:3, :3] @ np.asarray(centre) + T[:3, 3]
            out.append(BoxMarker(f"rack/{rack.name}", i, tuple(float(v) for v in c), quat, size,  # type: ignore[arg-type]
                                 rack.rack_type.color_rgba))
    return out


def tube_markers(world, poses: MarkerPoses | None = None) -> list[CylinderMarker]:
    """Every tube where the physics has it: body and cap (two markers per tube), from ``poses``
    (default: read now)."""
    poses = poses if poses is not None else read_marker_poses(world)
    out = []
    for i, (tube_id, tube) in enumerate(sorted(world.tubes.items())):
        bottom, quat = poses.tubes[tube_id]
        axis = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]
        tt = tube.tube_type
        body_h = tt.height_m - tt.cap_height_m
        q = tuple(float(v) for v in quat)
        out.append(CylinderMarker("tubes/body", i, tuple(float(v) for v in bottom + axis * body_h / 2.0), q,  # type: ignore[arg-type]
                                  tt.diameter_m, body_h, tt.body_rgba))
        out.append(CylinderMarker("tubes/cap", i, tuple(float(v) for v in bottom + axis * (body_h + tt.cap_height_m / 2.0)),  # type: ignore[arg-type]
                                  q, tt.cap_diameter_m, tt.cap_height_m, tt.cap_rgba))
    return out
