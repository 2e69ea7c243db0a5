"""The planner's own collision world: YuMi, table, racks and tubes in a private pybullet DIRECT client.

It is separate from the simulator: it never steps physics, it only places bodies and asks for
contacts. Each :class:`PlanningWorld` owns its client (no module-level client); trial checks set
the arms, grippers and the held tube, and :meth:`PlanningWorld.saved` restores them afterwards.

Collision groups keep the check to what matters: the robot collides with the environment, with
itself (minus the always-touching pairs of ``config/robot.yaml``) and with a held tube; the
environment (table, racks, tubes) never collides with itself; a held tube ignores the gripper
that holds it.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from tube_common.config import RackType, TubeType, config_dir, load_rack_types, load_yaml, require_number
from tube_common.errors import ConfigError, SceneError
from tube_common.plan import Arm, HoleRef
from tube_common.robot import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from tube_planner_daemon.transforms import (
    make_transform,
    matrix_to_quaternion_xyzw,
    rpy_to_matrix,
    translation,
)

__all__ = [
    "CellConfig",
    "RackPlacement",
    "Contact",
    "PlanningWorld",
    "load_cell_config",
    "rack_placements_from_problem",
    "rack_boxes",
]

_GROUP_ENV = 1
_GROUP_ROBOT = 2
_GROUP_HELD = 4


@dataclass(frozen=True)
class CellConfig:
    """What the planner needs of ``config/robot.yaml``.

    Attributes:
        urdf_path: the robot description.
        home_rad: home configuration per arm (7,) [rad].
        lower_rad, upper_rad: planning joint limits per arm (7,) [rad].
        table_center_xy_m, table_size_xy_m, table_thickness_m, table_top_z_m: the table box [m].
        disabled_pairs: link-name pairs excluded from self-collision.
    """

    urdf_path: Path
    home_rad: Mapping[Arm, tuple[float, ...]]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    table_center_xy_m: tuple[float, float]
    table_size_xy_m: tuple[float, float]
    table_thickness_m: float
    table_top_z_m: float
    disabled_pairs: tuple[tuple[str, str], ...]


def _vector(table: Mapping[str, Any], key: str, where: str, n: int) -> tuple[float, ...]:
    value = table.get(key)
    if not isinstance(value, list) or len(value) != n:
        raise ConfigError(f"{where}.{key}", f"expected a list of {n} numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where}.{key}", f"expected finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def load_cell_config(path: Path | None = None) -> CellConfig:
    """Read the parts of ``config/robot.yaml`` the planner uses (validated once)."""
    path = Path(path) if path is not None else config_dir() / "robot.yaml"
    raw = load_yaml(path)
    if not isinstance(raw, dict):
        raise ConfigError(str(path), "expected a mapping")
    urdf = raw.get("urdf")
    if not isinstance(urdf, str):
        raise ConfigError("robot.urdf", "missing")
    urdf_path = Path(urdf)
    if not urdf_path.is_absolute():
        urdf_path = path.resolve().parent.parent / urdf_path
    home = raw.get("home_rad")
    if not isinstance(home, dict):
        raise ConfigError("robot.home_rad", "missing")
    limits = raw.get("planning_limits_rad")
    if not isinstance(limits, dict):
        raise ConfigError("robot.planning_limits_rad", "missing")
    table = raw.get("table")
    if not isinstance(table, dict):
        raise ConfigError("robot.table", "missing")
    pairs = []
    for i, pair in enumerate(raw.get("disabled_collision_pairs") or []):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(p, str) for p in pair)):
            raise ConfigError(f"robot.disabled_collision_pairs[{i}]", f"expected two link names, got {pair!r}")
        for arm in Arm:
            pairs.append((pair[0].replace("{s}", arm.suffix), pair[1].replace("{s}", arm.suffix)))
    cfg = CellConfig(
        urdf_path=urdf_path,
        home_rad={arm: _vector(home, arm.value, "robot.home_rad", 7) for arm in Arm},
        lower_rad=_vector(limits, "lower", "robot.planning_limits_rad", 7),
        upper_rad=_vector(limits, "upper", "robot.planning_limits_rad", 7),
        table_center_xy_m=_vector(table, "center_xy_world_m", "robot.table", 2),  # type: ignore[arg-type]
        table_size_xy_m=_vector(table, "size_xy_m", "robot.table", 2),  # type: ignore[arg-type]
        table_thickness_m=require_number(table, "thickness_m", "robot.table", minimum=0.001),
        table_top_z_m=require_number(table, "top_z_world_m", "robot.table"),
        disabled_pairs=tuple(pairs),
    )
    if not cfg.urdf_path.exists():
        raise ConfigError("robot.urdf", f"{cfg.urdf_path} does not exist")
    return cfg


@dataclass(frozen=True)
class RackPlacement:
    """A rack of a known type at a pose in the world.

    Attributes:
        name: rack name (as in the problem format).
        rack_type: its geometry.
        T_world_rack: (4, 4) pose of the rack frame (bottom centre of the footprint) [m].
    """

    name: str
    rack_type: RackType
    T_world_rack: np.ndarray = field(compare=False)

    def T_world_hole(self, row: int, col: int) -> np.ndarray:
        """Pose of a hole's floor centre, z up the hole axis (4, 4) [m]."""
        return self.T_world_rack @ translation(self.rack_type.hole_center_in_rack(row, col))


def rack_placements_from_problem(problem: Any) -> tuple[RackPlacement, ...]:
    """Rack placements of a parsed scene (``tube_common.problem.Problem`` whose racks carry ``pose``).

    Each rack needs ``rack_type`` and ``pose: {xyz: [x, y, z], rpy: [r, p, y]}`` (world frame,
    metres and radians; ``pose_world`` is accepted as well).

    Raises:
        SceneError: a rack has no type, an unknown type, or no valid pose.
    """
    types = load_rack_types()
    out = []
    for rack in problem.racks:
        if rack.rack_type is None or rack.rack_type not in types:
            raise SceneError(f"rack {rack.name!r}: rack_type {rack.rack_type!r} is not one of {', '.join(sorted(types))}")
        pose = rack.raw.get("pose", rack.raw.get("pose_world"))
        if not isinstance(pose, dict):
            raise SceneError(f"rack {rack.name!r}: missing pose {{xyz: [..], rpy: [..]}}")
        try:
            xyz = _vector(pose, "xyz", f"rack {rack.name}.pose", 3)
            rpy = _vector(pose, "rpy", f"rack {rack.name}.pose", 3) if "rpy" in pose else (0.0, 0.0, 0.0)
        except ConfigError as exc:
            raise SceneError(str(exc)) from None
        rt = types[rack.rack_type]
        if len(rack.state) != rt.rows or any(len(r) != rt.cols for r in rack.state):
            raise SceneError(f"rack {rack.name!r}: state is not {rt.rows}x{rt.cols} as {rt.name} requires")
        T = make_transform(rpy_to_matrix(rpy), xyz)
        T.setflags(write=False)
        out.append(RackPlacement(rack.name, rt, T))
    return tuple(out)



def rack_boxes(rt: RackType) -> list[tuple[list[float], list[float]]]:
    """A rack as boxes in its own frame: (half extents, centre) [m] of the floor and every wall."""
    half_x, half_y = rt.size_x_m / 2, rt.size_y_m / 2
    wall_h = rt.height_m - rt.base_m
    boxes: list[tuple[list[float], list[float]]] = [([half_x, half_y, rt.base_m / 2], [0.0, 0.0, rt.base_m / 2])]
    zc = rt.base_m + wall_h / 2
    inner_y = rt.rows * rt.pitch_y_m / 2
    for k in range(rt.rows + 1):  # walls parallel to x, between rows
        y = inner_y - k * rt.pitch_y_m
        if k in (0, rt.rows):
            thick = rt.wall_m / 2 + rt.border_m + rt.wall_m / 2
            y = math.copysign(half_y - thick / 2, y)
        else:
            thick = rt.wall_m
        boxes.append(([half_x, thick / 2, wall_h / 2], [0.0, y, zc]))
    inner_x = rt.cols * rt.pitch_x_m / 2
    for k in range(rt.cols + 1):  # walls parallel to y, between columns
        x = -inner_x + k * rt.pitch_x_m
        if k in (0, rt.cols):
            thick = rt.wall_m / 2 + rt.border_m + rt.wall_m / 2
            x = math.copysign(half_x - thick / 2, x)
        else:
            thick = rt.wall_m
        boxes.append(([thick / 2, half_y, wall_h / 2], [x, 0.0, zc]))
    return boxes


@dataclass(frozen=True)
class Contact:
    """One contact found by a collision check: what touched what, and how deep [m]."""

    a: str
    b: str
    depth_m: float

    def __str__(self) -> str:
        return f"{self.a} <-> {self.b} ({self.depth_m * 1000:.1f} mm)"


class PlanningWorld:
    """A private pybullet DIRECT world for collision checks only.

    Args:
        cell: the robot cell configuration.
        racks: the racks in the world.
        penetration_tolerance_m: contacts shallower than this are not collisions [m].
    """

    def __init__(self, cell: CellConfig, racks: Sequence[RackPlacement], penetration_tolerance_m: float = 2e-4) -> None:
        import pybullet as pb

        self._pb = pb
        self.cell = cell
        self.racks = {r.name: r for r in racks}
        self.tolerance_m = float(penetration_tolerance_m)
        self._cid = pb.connect(pb.DIRECT)
        c = self._cid
        flags = pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        self.robot = pb.loadURDF(str(cell.urdf_path), useFixedBase=True, flags=flags, physicsClientId=c)
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {"world": -1}
        for i in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, i, physicsClientId=c)
            self._joint_index[info[1].decode()] = i
            self._link_index[info[12].decode()] = i
        self._link_name = {v: k for k, v in self._link_index.items()}
        self._arm_joints = {arm: [self._joint_index[n] for n in ARM_JOINT_NAMES[arm]] for arm in Arm}
        self._finger_joints = {arm: [self._joint_index[n] for n in FINGER_JOINT_NAMES[arm]] for arm in Arm}
        self._gripper_links = {
            arm: [self._link_index[n] for n in (f"gripper_{arm.suffix}_base", f"gripper_{arm.suffix}_finger_r",
                                                f"gripper_{arm.suffix}_finger_l", f"yumi_link_7_{arm.suffix}")]
            for arm in Arm
        }
        for link in range(-1, pb.getNumJoints(self.robot, physicsClientId=c)):
            pb.setCollisionFilterGroupMask(self.robot, link, _GROUP_ROBOT, _GROUP_ENV | _GROUP_ROBOT | _GROUP_HELD,
                                           physicsClientId=c)
        for a, b in cell.disabled_pairs:
            if a in self._link_index and b in self._link_index:
                pb.setCollisionFilterPair(self.robot, self.robot, self._link_index[a], self._link_index[b], 0,
                                          physicsClientId=c)
        self._names: dict[int, str] = {self.robot: "robot"}
        self._add_table()
        self._rack_bodies = {name: self._add_rack(r) for name, r in self.racks.items()}
        self._tube_bodies: dict[HoleRef, int] = {}
        self._tube_types: dict[HoleRef, TubeType] = {}
        self._pool: dict[str, list[int]] = {}
        self._spots: dict[int, int] = {}
        self._held_bodies: dict[tuple[Arm, str], int] = {}
        self._held: tuple[Arm, int, np.ndarray] | None = None
        self.q = {arm: np.asarray(cell.home_rad[arm], dtype=float) for arm in Arm}
        self.width_m = {arm: 0.0 for arm in Arm}
        for arm in Arm:
            self.set_arm(arm, self.q[arm])
            self.set_gripper(arm, 0.0)
        self._disable_home_self_contacts()

    # ------------------------------------------------------------------ building
    def _static_body(self, shape: int, T: np.ndarray, name: str, group: int = _GROUP_ENV,
                     mask: int = _GROUP_ROBOT | _GROUP_HELD) -> int:
        pb = self._pb
        body = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=T[:3, 3].tolist(),
                                  baseOrientation=matrix_to_quaternion_xyzw(T[:3, :3]), physicsClientId=self._cid)
        pb.setCollisionFilterGroupMask(body, -1, group, mask, physicsClientId=self._cid)
        self._names[body] = name
        return body

    def _add_table(self) -> None:
        pb, c = self._pb, self._cid
        sx, sy = self.cell.table_size_xy_m
        t = self.cell.table_thickness_m
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[sx / 2, sy / 2, t / 2], physicsClientId=c)
        cx, cy = self.cell.table_center_xy_m
        self.table = self._static_body(shape, translation((cx, cy, self.cell.table_top_z_m - t / 2)), "table")

    def _add_rack(self, rack: RackPlacement) -> int:
        pb, c = self._pb, self._cid
        boxes = rack_boxes(rack.rack_type)
        shape = pb.createCollisionShapeArray(
            shapeTypes=[pb.GEOM_BOX] * len(boxes),
            halfExtents=[b[0] for b in boxes],
            collisionFramePositions=[b[1] for b in boxes],
            physicsClientId=c,
        )
        return self._static_body(shape, np.asarray(rack.T_world_rack), f"rack {rack.name}")

    def _tube_shape(self, tube: TubeType, shrink_m: float = 0.0) -> int:
        pb = self._pb
        radius = max(tube.diameter_m, tube.cap_diameter_m) / 2 - shrink_m
        return pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=tube.height_m - 2 * shrink_m,
                                       physicsClientId=self._cid)

    def _disable_home_self_contacts(self) -> None:
        """Pairs of robot links already touching at home are structural (shoulder covers): skip them."""
        pb, c = self._pb, self._cid
        pb.performCollisionDetection(physicsClientId=c)
        for pt in pb.getContactPoints(bodyA=self.robot, bodyB=self.robot, physicsClientId=c):
            if pt[8] < -self.tolerance_m:
                pb.setCollisionFilterPair(self.robot, self.robot, pt[3], pt[4], 0, physicsClientId=c)

    def close(self) -> None:
        """Disconnect the private client."""
        if self._cid is not None:
            self._pb.disconnect(physicsClientId=self._cid)
            self._cid = None

    def __enter__(self) -> "PlanningWorld":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ state
    def hole_pose(self, hole: HoleRef) -> np.ndarray:
        """World pose of a hole's floor centre (4, 4) [m]."""
        rack = self.racks.get(hole.rack)
        if rack is None:
            raise SceneError(f"no rack {hole.rack!r}; racks are {', '.join(sorted(self.racks))}")
        return rack.T_world_hole(hole.row, hole.col)

    def _park(self, body: int) -> None:
        """Move an unused body far away from everything (each body has its own parking spot)."""
        spot = self._spots.setdefault(body, len(self._spots))
        self._pb.resetBasePositionAndOrientation(body, [100.0 + 0.5 * spot, 0.0, -50.0], [0, 0, 0, 1],
                                                 physicsClientId=self._cid)

    def _tube_body(self, tube: TubeType) -> int:
        """A tube body from the pool of its type (bodies are reused, never removed: pybullet
        would hand a removed body's id, with its collision filters, to the next new body)."""
        pool = self._pool.setdefault(tube.name, [])
        if pool:
            return pool.pop()
        return self._static_body(self._tube_shape(tube), translation((0.0, 0.0, -50.0)), "tube")

    def set_tubes(self, occupancy: Mapping[HoleRef, TubeType]) -> None:
        """Make the tubes in the world exactly ``occupancy`` (hole -> tube type)."""
        pb, c = self._pb, self._cid
        for hole in list(self._tube_bodies):
            if occupancy.get(hole) != self._tube_types[hole]:
                body = self._tube_bodies.pop(hole)
                self._park(body)
                self._pool.setdefault(self._tube_types.pop(hole).name, []).append(body)
        for hole, tube in occupancy.items():
            if hole in self._tube_bodies:
                continue
            body = self._tube_body(tube)
            T = self.hole_pose(hole) @ translation((0.0, 0.0, tube.height_m / 2))
            pb.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), matrix_to_quaternion_xyzw(T[:3, :3]),
                                               physicsClientId=c)
            self._names[body] = f"tube at {hole}"
            self._tube_bodies[hole] = body
            self._tube_types[hole] = tube

    @property
    def tubes(self) -> Mapping[HoleRef, TubeType]:
        """The tubes now in the world."""
        return dict(self._tube_types)

    def set_arm(self, arm: Arm, q_rad: Sequence[float]) -> None:
        """Place an arm's 7 joints [rad] (the held tube follows on the next check)."""
        pb, c = self._pb, self._cid
        q = np.asarray(q_rad, dtype=float)
        for j, v in zip(self._arm_joints[arm], q):
            pb.resetJointState(self.robot, j, float(v), physicsClientId=c)
        self.q[arm] = q.copy()

    def set_gripper(self, arm: Arm, width_m: float) -> None:
        """Open an arm's fingers to a total width [m] (0 closed, 0.05 fully open)."""
        pb, c = self._pb, self._cid
        half = min(max(width_m / 2.0, 0.0), 0.025)
        for j in self._finger_joints[arm]:
            pb.resetJointState(self.robot, j, half, physicsClientId=c)
        self.width_m[arm] = 2.0 * half

    def attach(self, arm: Arm, tube: TubeType, T_tcp_tube: np.ndarray) -> None:
        """Hold a tube in an arm's gripper at a fixed pose relative to the TCP."""
        self.detach()
        key = (arm, tube.name)
        body = self._held_bodies.get(key)
        if body is None:
            pb, c = self._pb, self._cid
            # Slightly slimmer and shorter than the real tube: touching the hole walls or floor while
            # sliding out along the axis is not a collision.
            shape = self._tube_shape(tube, shrink_m=0.0008)
            body = self._static_body(shape, translation((0.0, 0.0, -50.0)), f"tube held by the {arm.value} arm",
                                     group=_GROUP_HELD, mask=_GROUP_ENV | _GROUP_ROBOT)
            for link in self._gripper_links[arm]:
                pb.setCollisionFilterPair(body, self.robot, -1, link, 0, physicsClientId=c)
            self._held_bodies[key] = body
        T_tcp_center = np.asarray(T_tcp_tube) @ translation((0.0, 0.0, tube.height_m / 2))
        self._held = (arm, body, T_tcp_center)

    def detach(self) -> None:
        """Let go of a held tube (it leaves the world)."""
        if self._held is not None:
            self._park(self._held[1])
            self._held = None

    @property
    def held_arm(self) -> Arm | None:
        """The arm holding a tube, if any."""
        return None if self._held is None else self._held[0]

    @contextlib.contextmanager
    def saved(self) -> Iterator["PlanningWorld"]:
        """Restore arms and grippers after trial checks (the held tube is left as it is)."""
        q = {arm: self.q[arm].copy() for arm in Arm}
        w = dict(self.width_m)
        try:
            yield self
        finally:
            for arm in Arm:
                self.set_arm(arm, q[arm])
                self.set_gripper(arm, w[arm])

    # ------------------------------------------------------------------ checks
    def _place_held(self, T_world_tcp: np.ndarray | None) -> None:
        if self._held is None:
            return
        arm, body, T_tcp_center = self._held
        if T_world_tcp is None:
            ls = self._pb.getLinkState(self.robot, self._link_index[f"yumi_tcp_{arm.suffix}"],
                                       computeForwardKinematics=True, physicsClientId=self._cid)
            R = np.array(self._pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            T_world_tcp = make_transform(R, ls[4])
        T = T_world_tcp @ T_tcp_center
        self._pb.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), matrix_to_quaternion_xyzw(T[:3, :3]),
                                                 physicsClientId=self._cid)

    def contacts(self, T_world_tcp_held: np.ndarray | None = None, first_only: bool = True) -> list[Contact]:
        """Collisions of the robot (and a held tube) in the present configuration.

        Args:
            T_world_tcp_held: the holding arm's TCP pose when the caller knows it (saves an FK).
            first_only: stop at the first collision.

        Returns:
            The contacts deeper than the tolerance; empty when the configuration is free.
        """
        pb, c = self._pb, self._cid
        self._place_held(T_world_tcp_held)
        pb.performCollisionDetection(physicsClientId=c)
        out = []
        for pt in pb.getContactPoints(physicsClientId=c):
            if pt[8] < -self.tolerance_m:
                out.append(Contact(self._describe(pt[1], pt[3]), self._describe(pt[2], pt[4]), -float(pt[8])))
                if first_only:
                    break
        return out

    def in_collision(self, T_world_tcp_held: np.ndarray | None = None) -> bool:
        """True when the robot or the held tube touches anything (see :meth:`contacts`)."""
        return bool(self.contacts(T_world_tcp_held, first_only=True))

    def _describe(self, body: int, link: int) -> str:
        if body == self.robot:
            return self._link_name.get(link, f"link {link}")
        return self._names.get(body, f"body {body}")
