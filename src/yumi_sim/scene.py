"""Scene files: problem files whose racks also stand somewhere in the world (ROS-free).

A scene is a problem file (``shared/spec/problem-format.md``) in which every rack carries
``rack_type`` and ``pose: {xyz: [x, y, z], rpy: [r, p, y]}`` (world frame, metres and
radians: the pose of the rack frame of ``config/racks.yaml``, i.e. the centre of its
bottom face), ``tube_types`` names every type character used, and ``goal`` is optional.

Validation happens once, here; everything wrong raises :class:`~tube_common.errors.SceneError`
with one line naming the source, the rack and the problem: malformed YAML, an unknown tube
type, a grid that does not match its rack type, a rack inside the table, floating, off the
table, out of the robot's reach, overlapping another rack, or tubes too wide for the holes.

Example:
    >>> scene = load_scene(config_dir() / "scenes" / "default.yaml")
    >>> scene.racks[0].rack_type.rows, scene.n_tubes
    (5, 15)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Iterator, Mapping

import numpy as np

from tube_common.config import RackType, TubeType, config_dir, load_rack_types, load_tube_types
from tube_common.errors import ConfigError, ProblemFormatError, SceneError
from tube_common.problem import EMPTY, Problem, parse_problem
from yumi_sim.robot_config import RobotConfig, load_robot_config

__all__ = [
    "SceneRack",
    "Scene",
    "parse_scene",
    "load_scene",
    "default_scene_path",
    "rotation_from_rpy",
    "rack_corners_world_m",
]

#: A rack whose bottom lies this far below the table top is "inside the table" [m].
TABLE_PENETRATION_TOLERANCE_M = 0.001
#: A rack whose lowest point lies this far above the table top "floats" [m].
FLOAT_TOLERANCE_M = 0.005


def default_scene_path() -> Path:
    """``config/scenes/default.yaml``."""
    return config_dir() / "scenes" / "default.yaml"


def rotation_from_rpy(rpy_rad: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of URDF/pybullet fixed-axis roll, pitch, yaw [rad]: Rz @ Ry @ Rx."""
    r, p, y = (float(v) for v in rpy_rad)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


@dataclass(frozen=True)
class SceneRack:
    """One rack standing in the world.

    Attributes:
        name: the rack's name in the problem.
        rack_type: its geometry.
        xyz_world_m: position of the rack frame (centre of the bottom face) in world [m].
        rpy_world_rad: orientation of the rack frame in world [rad].
        state: one string per row, characters ``.1-9`` (row 0 first).
        goal: same shape, ``.1-9*``, or None.
    """

    name: str
    rack_type: RackType
    xyz_world_m: tuple[float, float, float]
    rpy_world_rad: tuple[float, float, float]
    state: tuple[str, ...]
    goal: tuple[str, ...] | None

    def T_world_rack(self) -> np.ndarray:
        """Homogeneous transform (4, 4) rack frame -> world."""
        T = np.eye(4)
        T[:3, :3] = rotation_from_rpy(self.rpy_world_rad)
        T[:3, 3] = self.xyz_world_m
        return T

    def tubes(self) -> Iterator[tuple[int, int, str]]:
        """(row, col, type char) of every tube in ``state``."""
        for r, row in enumerate(self.state):
            for c, ch in enumerate(row):
                if ch != EMPTY:
                    yield r, c, ch


@dataclass(frozen=True)
class Scene:
    """A validated scene.

    Attributes:
        racks: the racks in file order.
        tube_types: type character -> tube geometry, for every character the scene uses.
        problem: the underlying parsed problem (for planners; goals may be None).
        source: where it came from (a path or ``<string>``).
    """

    racks: tuple[SceneRack, ...]
    tube_types: Mapping[str, TubeType]
    problem: Problem
    source: str

    @property
    def n_tubes(self) -> int:
        """Number of tubes in all racks."""
        return sum(1 for rack in self.racks for _ in rack.tubes())

    def rack(self, name: str) -> SceneRack:
        """The rack called ``name``; an unknown name raises SceneError listing the names."""
        for rack in self.racks:
            if rack.name == name:
                return rack
        raise SceneError(f"{self.source}: no rack {name!r}; racks: {', '.join(r.name for r in self.racks)}")


def rack_corners_world_m(rack_type: RackType, T_world_rack: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of a rack's bounding box in world [m]."""
    hx, hy = rack_type.size_x_m / 2.0, rack_type.size_y_m / 2.0
    local = np.array([[sx * hx, sy * hy, z, 1.0] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, rack_type.height_m)])
    return (T_world_rack @ local.T).T[:, :3]


def _triple(value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise SceneError(f"{where}: expected a list of 3 numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SceneError(f"{where}: expected 3 finite numbers, got {value!r}")
        out.append(float(v))
    return (out[0], out[1], out[2])


def _pose(raw: Mapping[str, Any], where: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    pose = raw.get("pose")
    if pose is None:
        raise SceneError(f"{where}: missing 'pose' ({{xyz: [x, y, z], rpy: [r, p, y]}} in world, m and rad)")
    if not isinstance(pose, Mapping):
        raise SceneError(f"{where} pose: expected {{xyz: [x, y, z], rpy: [r, p, y]}}, got {pose!r}")
    unknown = set(pose) - {"xyz", "rpy"}
    if unknown:
        raise SceneError(f"{where} pose: unknown keys {', '.join(sorted(map(str, unknown)))} (expected xyz, rpy)")
    xyz = _triple(pose.get("xyz"), f"{where} pose.xyz")
    rpy = _triple(pose.get("rpy", [0.0, 0.0, 0.0]), f"{where} pose.rpy")
    return xyz, rpy


def _check_placement(rack: SceneRack, robot: RobotConfig, where: str) -> None:
    corners = rack_corners_world_m(rack.rack_type, rack.T_world_rack())
    table = robot.table
    bottom = corners[::2]  # z = 0 corners
    low = float(corners[:, 2].min())
    if low < table.top_z_world_m - TABLE_PENETRATION_TOLERANCE_M:
        raise SceneError(
            f"{where}: pose puts the rack inside the table (lowest point z = {low:.3f} m, "
            f"table top z = {table.top_z_world_m:.3f} m)"
        )
    if low > table.top_z_world_m + FLOAT_TOLERANCE_M:
        raise SceneError(
            f"{where}: pose makes the rack float {low - table.top_z_world_m:.3f} m above the table top "
            f"(z = {table.top_z_world_m:.3f} m); set pose.xyz z to the table top"
        )
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(rack.T_world_rack()[2, 2])))))
    if tilt > 0.5:
        raise SceneError(f"{where}: the rack is tilted {tilt:.1f} deg; it must stand flat (roll = pitch = 0)")
    for x, y in bottom[:, :2]:
        if not table.contains_xy(float(x), float(y)):
            raise SceneError(f"{where}: corner ({x:.3f}, {y:.3f}) m lies off the table")
    (x0, x1), (y0, y1) = robot.workspace_x_world_m, robot.workspace_y_world_m
    for x, y in bottom[:, :2]:
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise SceneError(
                f"{where}: out of reach: corner ({x:.3f}, {y:.3f}) m lies outside the robot's workspace "
                f"x [{x0}, {x1}] y [{y0}, {y1}] m (config/robot.yaml workspace_world_m)"
            )


def _footprints_overlap(a: SceneRack, b: SceneRack) -> bool:
    """Separating-axis test of the two racks' footprints in the table plane."""
    polys = []
    for rack in (a, b):
        c = rack_corners_world_m(rack.rack_type, rack.T_world_rack())[::2, :2]
        polys.append(np.array([c[0], c[1], c[3], c[2]]))
    for poly in polys:
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = polys[0] @ axis, polys[1] @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def _scene_error(source: str, exc: Exception) -> SceneError:
    text = str(exc)
    return SceneError(text if text.startswith(source) else f"{source}: {text}")


def parse_scene(text: str, source: str = "<string>", *, robot: RobotConfig | None = None) -> Scene:
    """Parse and validate a scene's text.

    Args:
        text: the scene YAML.
        source: where it came from (prefixes every error message).
        robot: the robot configuration (default: ``config/robot.yaml``) for the table and reach.

    Returns:
        The validated scene.

    Raises:
        SceneError: one line naming the source, the rack and the problem.
    """
    try:
        problem = parse_problem(text, source, require_goal=False)
        robot = robot if robot is not None else load_robot_config()
        rack_types = load_rack_types()
        tube_types_all = load_tube_types()
    except (ProblemFormatError, ConfigError) as exc:
        raise _scene_error(source, exc) from None
    racks: list[SceneRack] = []
    used: set[str] = set()
    for rp in problem.racks:
        where = f"{source}: rack {rp.name!r}"
        if rp.rack_type is None:
            raise SceneError(f"{where}: missing 'rack_type' (known: {', '.join(sorted(rack_types))})")
        xyz, rpy = _pose(rp.raw, where)
        rack = SceneRack(rp.name, rack_types[rp.rack_type], xyz, rpy, rp.state, rp.goal)
        for r, c, ch in rack.tubes():
            used.add(ch)
            if ch not in problem.tube_types:
                named = ", ".join(sorted(problem.tube_types)) or "none"
                raise SceneError(
                    f"{where} state row {r} col {c}: unknown tube type {ch!r} (tube_types names: {named})"
                )
        _check_placement(rack, robot, where)
        racks.append(rack)
    for i, a in enumerate(racks):
        for b in racks[i + 1:]:
            if _footprints_overlap(a, b):
                raise SceneError(f"{source}: racks {a.name!r} and {b.name!r} overlap on the table")
    tube_types = {ch: tube_types_all[problem.tube_types[ch]] for ch in sorted(problem.tube_types)}
    for rack in racks:
        for ch in sorted({ch for _, _, ch in rack.tubes()}):
            tube = tube_types[ch]
            widest = max(tube.diameter_m, tube.cap_diameter_m)
            if widest >= min(rack.rack_type.hole_x_m, rack.rack_type.hole_y_m):
                raise SceneError(
                    f"{source}: rack {rack.name!r}: tube type {ch!r} ({tube.name}, {widest * 1000:.1f} mm) does not "
                    f"fit the {rack.rack_type.hole_x_m * 1000:.1f} x {rack.rack_type.hole_y_m * 1000:.1f} mm holes"
                )
    return Scene(racks=tuple(racks), tube_types=MappingProxyType(tube_types), problem=problem, source=source)


def load_scene(path: str | Path, *, robot: RobotConfig | None = None) -> Scene:
    """Read and validate a scene file.

    Raises:
        SceneError: the file cannot be read, or any problem :func:`parse_scene` finds.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SceneError(f"{path}: cannot read: {why}") from None
    return parse_scene(text, str(path), robot=robot)
