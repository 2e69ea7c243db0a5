"""The robot in the cell (``config/robot.yaml``): placement, table, home, chosen dynamic limits.

Read once into a frozen :class:`RobotConfig`; every bad value raises
:class:`~tube_common.errors.ConfigError` naming its key. ROS-free.

Example:
    >>> cfg = load_robot_config()
    >>> cfg.home_rad[Arm.LEFT][1]            # axis 2 of the left arm at home [rad]
    -2.268928
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError
from tube_common.plan import Arm

__all__ = ["TableGeometry", "RobotConfig", "load_robot_config", "repo_root"]


def repo_root() -> Path:
    """The repository's top folder (holds ``urdf/`` and ``config/``)."""
    return Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class TableGeometry:
    """The table: a box whose top face is at ``top_z_world_m``. Lengths in metres, world frame."""

    center_xy_world_m: tuple[float, float]
    size_xy_m: tuple[float, float]
    thickness_m: float
    top_z_world_m: float
    color_rgba: tuple[float, float, float, float]

    def contains_xy(self, x_world_m: float, y_world_m: float) -> bool:
        """True when the point lies over the table top."""
        return (abs(x_world_m - self.center_xy_world_m[0]) <= self.size_xy_m[0] / 2.0
                and abs(y_world_m - self.center_xy_world_m[1]) <= self.size_xy_m[1] / 2.0)


@dataclass(frozen=True)
class RobotConfig:
    """Everything about the YuMi that the URDF does not carry (see ``config/robot.yaml``).

    Attributes:
        urdf_path: absolute path of the URDF.
        base_xyz_world_m, base_rpy_world_rad: where ``yumi_base_link`` stands in ``world``.
        table: the table geometry.
        home_rad: per arm, 7 joint values in chain order [rad].
        acceleration_limits_rad_s2, jerk_limits_rad_s3: chosen limits per chain joint.
        planning_lower_rad, planning_upper_rad: the tighter planning limits per chain joint.
        disabled_collision_pairs: link-name pairs (both arms expanded) that self-collision
            checks skip because their primitives always touch.
        workspace_x_world_m, workspace_y_world_m: (min, max) of the region racks may occupy.
        gripper_max_opening_m, gripper_max_force_n, tcp_from_flange_m: servo gripper facts.
    """

    urdf_path: Path
    base_xyz_world_m: tuple[float, float, float]
    base_rpy_world_rad: tuple[float, float, float]
    table: TableGeometry
    home_rad: Mapping[Arm, tuple[float, ...]]
    acceleration_limits_rad_s2: tuple[float, ...]
    jerk_limits_rad_s3: tuple[float, ...]
    planning_lower_rad: tuple[float, ...]
    planning_upper_rad: tuple[float, ...]
    disabled_collision_pairs: tuple[tuple[str, str], ...]
    workspace_x_world_m: tuple[float, float]
    workspace_y_world_m: tuple[float, float]
    gripper_max_opening_m: float
    gripper_max_force_n: float
    tcp_from_flange_m: float


def _vector(table: Mapping[str, Any], key: str, where: str, n: int, *, positive: bool = False) -> tuple[float, ...]:
    path = f"{where}.{key}" if where else key
    if key not in table:
        raise ConfigError(path, "missing")
    value = table[key]
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ConfigError(path, f"expected a list of {n} numbers, got {value!r}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{path}[{i}]", f"expected a finite number, got {v!r}")
        if positive and v <= 0:
            raise ConfigError(f"{path}[{i}]", f"expected a positive number, got {v!r}")
        out.append(float(v))
    return tuple(out)


def _mapping(table: Any, key: str, where: str = "") -> Mapping[str, Any]:
    path = f"{where}.{key}" if where else key
    value = table.get(key) if isinstance(table, dict) else None
    if not isinstance(value, dict):
        raise ConfigError(path, "missing or not a mapping")
    return value


def _range(table: Mapping[str, Any], key: str, where: str) -> tuple[float, float]:
    lo, hi = _vector(table, key, where, 2)
    if lo >= hi:
        raise ConfigError(f"{where}.{key}", f"expected [min, max] with min < max, got {[lo, hi]}")
    return (lo, hi)


def parse_robot_config(raw: Any, source: str = "robot.yaml") -> RobotConfig:
    """Validate the mapping read from ``config/robot.yaml``.

    Raises:
        ConfigError: naming the first bad key.
    """
    if not isinstance(raw, dict):
        raise ConfigError(source, "expected a mapping")
    urdf = raw.get("urdf")
    if not isinstance(urdf, str) or not urdf:
        raise ConfigError("urdf", "missing or not a path")
    urdf_path = (repo_root() / urdf).resolve()
    if not urdf_path.is_file():
        raise ConfigError("urdf", f"no such file {urdf_path}")
    base = _mapping(raw, "base_pose_world")
    table_raw = _mapping(raw, "table")
    color = _vector(table_raw, "color_rgba", "table", 4)
    if not all(0.0 <= c <= 1.0 for c in color):
        raise ConfigError("table.color_rgba", "each of r, g, b, a must lie in [0, 1]")
    table = TableGeometry(
        center_xy_world_m=_vector(table_raw, "center_xy_world_m", "table", 2),  # type: ignore[arg-type]
        size_xy_m=_vector(table_raw, "size_xy_m", "table", 2, positive=True),  # type: ignore[arg-type]
        thickness_m=require_number(table_raw, "thickness_m", "table", minimum=0.005, maximum=0.5),
        top_z_world_m=require_number(table_raw, "top_z_world_m", "table", minimum=-2.0, maximum=2.0),
        color_rgba=color,  # type: ignore[arg-type]
    )
    home_raw = _mapping(raw, "home_rad")
    lower = _vector(_mapping(raw, "planning_limits_rad"), "lower", "planning_limits_rad", 7)
    upper = _vector(_mapping(raw, "planning_limits_rad"), "upper", "planning_limits_rad", 7)
    for i, (lo, hi) in enumerate(zip(lower, upper)):
        if lo >= hi:
            raise ConfigError(f"planning_limits_rad.lower[{i}]", f"{lo} is not below upper {hi}")
    home: dict[Arm, tuple[float, ...]] = {}
    for arm in Arm:
        q = _vector(home_raw, arm.value, "home_rad", 7)
        for i, (v, lo, hi) in enumerate(zip(q, lower, upper)):
            if not lo <= v <= hi:
                raise ConfigError(f"home_rad.{arm.value}[{i}]", f"{v} outside the planning limits [{lo}, {hi}]")
        home[arm] = q
    pairs_raw = raw.get("disabled_collision_pairs", [])
    if not isinstance(pairs_raw, list):
        raise ConfigError("disabled_collision_pairs", "expected a list of [link, link] pairs")
    pairs: list[tuple[str, str]] = []
    for i, pair in enumerate(pairs_raw):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(s, str) for s in pair)):
            raise ConfigError(f"disabled_collision_pairs[{i}]", f"expected [link, link], got {pair!r}")
        for arm in Arm:
            a, b = (s.replace("{s}", arm.suffix) for s in pair)
            if (a, b) not in pairs:
                pairs.append((a, b))
    ws = _mapping(raw, "workspace_world_m")
    grip = _mapping(raw, "gripper")
    return RobotConfig(
        urdf_path=urdf_path,
        base_xyz_world_m=_vector(base, "xyz", "base_pose_world", 3),  # type: ignore[arg-type]
        base_rpy_world_rad=_vector(base, "rpy", "base_pose_world", 3),  # type: ignore[arg-type]
        table=table,
        home_rad=MappingProxyType(home),
        acceleration_limits_rad_s2=_vector(raw, "acceleration_limits_rad_s2", "", 7, positive=True),
        jerk_limits_rad_s3=_vector(raw, "jerk_limits_rad_s3", "", 7, positive=True),
        planning_lower_rad=lower,
        planning_upper_rad=upper,
        disabled_collision_pairs=tuple(pairs),
        workspace_x_world_m=_range(ws, "x", "workspace_world_m"),
        workspace_y_world_m=_range(ws, "y", "workspace_world_m"),
        gripper_max_opening_m=require_number(grip, "max_opening_m", "gripper", minimum=0.001, maximum=0.2),
        gripper_max_force_n=require_number(grip, "max_force_n", "gripper", minimum=0.1, maximum=500.0),
        tcp_from_flange_m=require_number(grip, "tcp_from_flange_m", "gripper", minimum=0.0, maximum=0.5),
    )


@lru_cache(maxsize=4)
def load_robot_config(path: Path | None = None) -> RobotConfig:
    """Load ``config/robot.yaml`` (or ``path``) once.

    Raises:
        ConfigError: the file is missing, malformed, or a value is invalid (names the key).
    """
    path = Path(path) if path is not None else config_dir() / "robot.yaml"
    return parse_robot_config(load_yaml(path), str(path))
