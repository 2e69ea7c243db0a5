"""A minimal pybullet cell for offline vision work: table, racks and tubes built from config.

Geometry follows ``config/racks.yaml`` and ``config/tubes.yaml``: a rack is a floor slab
(``base_m``) plus the wall grid between square hole cells up to ``height_m``; a tube is a
transparent body cylinder (base link) with an opaque cap (link 0), standing on the hole floor.
It exposes the pybullet ``client`` that :class:`yumi_sim.phoxi.PhoxiSim` renders, like the full
simulator does, without the robot, physics stepping or any ROS part.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import pybullet as pb

from tube_common.config import RackType, TubeType
from tube_common.errors import SceneError
from tube_vision.geometry import make_transform, quaternion_from_matrix

__all__ = ["RackPlacement", "LooseTubePlacement", "BoxPlacement", "SyntheticCell", "rack_wall_boxes", "lying_tube_pose"]


@dataclass(frozen=True)
class RackPlacement:
    """One rack to build: its name, type, pose ``T_world_rack`` (4, 4) and rows of type characters."""

    name: str
    rack_type: RackType
    T_world_rack: np.ndarray
    rows: tuple[str, ...]


@dataclass(frozen=True)
class LooseTubePlacement:
    """A tube outside any hole: its type character and pose ``T_world_tube`` (4, 4).

    The tube frame has its origin at the centre of the tube's bottom and z along the tube
    towards the cap (as for a tube standing in a hole); see :func:`lying_tube_pose`.
    """

    type_char: str
    T_world_tube: np.ndarray


@dataclass(frozen=True)
class BoxPlacement:
    """An opaque box standing on the table (e.g. something that is neither rack nor tube).

    Attributes:
        center_xy_world_m: centre of its footprint [m].
        size_m: (x, y, z) size [m]; it stands on the table (z = 0).
        yaw_rad: rotation about the vertical [rad].
    """

    center_xy_world_m: tuple[float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0


def lying_tube_pose(bottom_xy_world_m: Sequence[float], yaw_rad: float, radius_m: float, support_z_world_m: float = 0.0) -> np.ndarray:
    """Pose ``T_world_tube`` of a tube lying on a horizontal surface.

    Args:
        bottom_xy_world_m: where the centre of the tube's bottom is, in the plane [m].
        yaw_rad: direction from the bottom to the cap, about the vertical [rad].
        radius_m: the tube's body radius [m] (its axis lies this high above the surface).
        support_z_world_m: height of the surface it lies on [m] (0: the table).
    """
    # tube z (axis) -> world (cos yaw, sin yaw, 0): pitch +90 deg, then the yaw
    T = make_transform((0.0, 0.0, 0.0), (0.0, 0.0, float(yaw_rad))) @ make_transform((0.0, 0.0, 0.0), (0.0, np.pi / 2.0, 0.0))
    T[:3, 3] = (float(bottom_xy_world_m[0]), float(bottom_xy_world_m[1]), float(support_z_world_m) + float(radius_m))
    return T


def rack_wall_boxes(rack: RackType) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The rack as boxes ``(centre_xyz_rack_m, half_extents_m)``: floor slab, then walls."""
    sx, sy, h, base = rack.size_x_m, rack.size_y_m, rack.height_m, rack.base_m
    wall_h = h - base
    zc = base + wall_h / 2.0
    boxes = [((0.0, 0.0, base / 2.0), (sx / 2.0, sy / 2.0, base / 2.0))]
    outer_x = rack.wall_m / 2.0 + rack.border_m  # thickness of the outermost x walls beyond the grid line
    for c in range(rack.cols + 1):
        x = (c - rack.cols / 2.0) * rack.pitch_x_m
        if c == 0:
            boxes.append(((x - rack.border_m / 2.0, 0.0, zc), (outer_x / 2.0 + rack.wall_m / 4.0, sy / 2.0, wall_h / 2.0)))
        elif c == rack.cols:
            boxes.append(((x + rack.border_m / 2.0, 0.0, zc), (outer_x / 2.0 + rack.wall_m / 4.0, sy / 2.0, wall_h / 2.0)))
        else:
            boxes.append(((x, 0.0, zc), (rack.wall_m / 2.0, sy / 2.0, wall_h / 2.0)))
    for r in range(rack.rows + 1):
        y = (rack.rows / 2.0 - r) * rack.pitch_y_m
        if r == 0:
            boxes.append(((0.0, y + rack.border_m / 2.0, zc), (sx / 2.0, outer_x / 2.0 + rack.wall_m / 4.0, wall_h / 2.0)))
        elif r == rack.rows:
            boxes.append(((0.0, y - rack.border_m / 2.0, zc), (sx / 2.0, outer_x / 2.0 + rack.wall_m / 4.0, wall_h / 2.0)))
        else:
            boxes.append(((0.0, y, zc), (sx / 2.0, rack.wall_m / 2.0, wall_h / 2.0)))
    return boxes


class SyntheticCell:
    """A pybullet DIRECT world with a table top at z = 0 and the given racks and tubes.

    Args:
        racks: what to build.
        tube_types: type character -> tube type (geometry and colours).
        table_size_xy_m: size of the table top [m], centred at ``table_center_xy_m``.
    """

    def __init__(
        self,
        racks: Sequence[RackPlacement],
        tube_types: Mapping[str, TubeType],
        *,
        table_center_xy_m: Sequence[float] = (0.2, 0.0),
        table_size_xy_m: Sequence[float] = (1.0, 1.2),
        loose_tubes: Sequence[LooseTubePlacement] = (),
        boxes: Sequence[BoxPlacement] = (),
    ) -> None:
        self.client = pb.connect(pb.DIRECT)
        self._tube_types = dict(tube_types)
        c = self.client
        half = [table_size_xy_m[0] / 2.0, table_size_xy_m[1] / 2.0, 0.02]
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.55, 0.45, 0.35, 1], physicsClientId=c)
        pb.createMultiBody(0, -1, vis, [table_center_xy_m[0], table_center_xy_m[1], -0.02], physicsClientId=c)
        self.rack_bodies: dict[str, int] = {}
        self.tube_bodies: dict[str, list[int]] = {}
        self.loose_tube_bodies: list[int] = []
        self.box_bodies: list[int] = []
        for placement in racks:
            self._add_rack(placement)
        for loose in loose_tubes:
            if loose.type_char not in self._tube_types:
                raise SceneError(f"loose tube: no tube type for {loose.type_char!r}")
            self.loose_tube_bodies.append(self._add_tube(np.asarray(loose.T_world_tube, dtype=float), self._tube_types[loose.type_char]))
        for box in boxes:
            self.box_bodies.append(self._add_box(box))

    def _add_rack(self, placement: RackPlacement) -> None:
        c, rack = self.client, placement.rack_type
        if len(placement.rows) != rack.rows or any(len(r) != rack.cols for r in placement.rows):
            raise SceneError(f"rack {placement.name!r}: contents must be {rack.rows} rows of {rack.cols} holes")
        boxes = rack_wall_boxes(rack)
        vis = pb.createVisualShapeArray(
            [pb.GEOM_BOX] * len(boxes),
            halfExtents=[list(b[1]) for b in boxes],
            visualFramePositions=[list(b[0]) for b in boxes],
            physicsClientId=c,
        )
        T = np.asarray(placement.T_world_rack, dtype=float)
        body = pb.createMultiBody(0, -1, vis, T[:3, 3].tolist(), quaternion_from_matrix(T), physicsClientId=c)
        pb.changeVisualShape(body, -1, rgbaColor=list(rack.color_rgba), physicsClientId=c)
        self.rack_bodies[placement.name] = body
        self.tube_bodies[placement.name] = []
        for r, row in enumerate(placement.rows):
            for col, ch in enumerate(row):
                if ch == ".":
                    continue
                if ch not in self._tube_types:
                    raise SceneError(f"rack {placement.name!r} row {r}: no tube type for {ch!r}")
                hx, hy, hz = rack.hole_center_in_rack(r, col)
                self.tube_bodies[placement.name].append(self._add_tube(T @ make_transform((hx, hy, hz)), self._tube_types[ch]))

    def _add_box(self, box: BoxPlacement) -> int:
        c = self.client
        sx, sy, sz = (float(v) for v in box.size_m)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[sx / 2.0, sy / 2.0, sz / 2.0], rgbaColor=[0.3, 0.6, 0.3, 1.0], physicsClientId=c)
        T = make_transform((box.center_xy_world_m[0], box.center_xy_world_m[1], sz / 2.0), (0.0, 0.0, float(box.yaw_rad)))
        return pb.createMultiBody(0, -1, vis, T[:3, 3].tolist(), quaternion_from_matrix(T), physicsClientId=c)

    def _add_tube(self, T_world_tube: np.ndarray, tube: TubeType) -> int:
        c = self.client
        body_len = tube.height_m - tube.cap_height_m
        vis_body = pb.createVisualShape(
            pb.GEOM_CYLINDER, radius=tube.diameter_m / 2.0, length=body_len,
            visualFramePosition=[0, 0, body_len / 2.0], rgbaColor=list(tube.body_rgba), physicsClientId=c,
        )
        vis_cap = pb.createVisualShape(
            pb.GEOM_CYLINDER, radius=tube.cap_diameter_m / 2.0, length=tube.cap_height_m,
            visualFramePosition=[0, 0, tube.cap_height_m / 2.0], rgbaColor=list(tube.cap_rgba), physicsClientId=c,
        )
        return pb.createMultiBody(
            0, -1, vis_body, T_world_tube[:3, 3].tolist(), quaternion_from_matrix(T_world_tube),
            linkMasses=[0.0], linkCollisionShapeIndices=[-1], linkVisualShapeIndices=[vis_cap],
            linkPositions=[[0, 0, body_len]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[pb.JOINT_FIXED], linkJointAxis=[[0, 0, 1]],
            physicsClientId=c,
        )

    def close(self) -> None:
        """Disconnect the pybullet client."""
        if self.client is not None and self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> "SyntheticCell":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
