"""Configuration of the combined planner (``config/planner.yaml``), loaded once into frozen dataclasses.

Every bad value raises :class:`tube_common.errors.ConfigError` naming its key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError

__all__ = [
    "GraspConfig",
    "MotionConfig",
    "IKConfig",
    "EffortConfig",
    "PlannerConfig",
    "load_planner_config",
    "OMPL_PLANNERS",
]

#: OMPL geometric planners selectable by ``motion.ompl_planner``.
OMPL_PLANNERS: tuple[str, ...] = ("RRTConnect", "RRT")


@dataclass(frozen=True)
class GraspConfig:
    """How candidate grasps are generated around a tube's axis."""

    n_yaw: int
    height_offsets_m: tuple[float, ...]  # [m]
    tilts_rad: tuple[float, ...]  # [rad]
    clearance_m: float  # [m] per side
    grip_force_n: float  # [N]


@dataclass(frozen=True)
class MotionConfig:
    """Linear segments, the tilt constraint and OMPL settings."""

    linear_length_m: float  # [m]
    lift_clearance_m: float  # [m] held tube's bottom above the tallest tube's top at the end of a lift
    linear_step_m: float  # [m]
    max_tilt_rad: float  # [rad]
    check_step_rad: float  # [rad]
    ompl_planner: str
    ompl_time_s: float  # [s]
    ompl_range_rad: float  # [rad]
    max_config_pairs: int
    simplify_time_s: float  # [s]
    penetration_tolerance_m: float  # [m]


@dataclass(frozen=True)
class IKConfig:
    """Levenberg-Marquardt IK settings."""

    tolerance_m: float  # [m]
    tolerance_rad: float  # [rad]
    max_iterations: int
    restarts: int
    damping: float


@dataclass(frozen=True)
class EffortConfig:
    """Bounds of the backward-update loop."""

    max_task_plans: int
    task_timeout_s: float  # [s]
    total_timeout_s: float  # [s]
    seed: int
    clearing_moves: bool
    footprint_filter: bool
    footprint_task_timeout_s: float  # [s]
    keep_arm: bool


@dataclass(frozen=True)
class PlannerConfig:
    """The whole ``config/planner.yaml``."""

    grasps: GraspConfig
    motion: MotionConfig
    ik: IKConfig
    effort: EffortConfig


def _section(raw: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = raw.get(key)
    if not isinstance(value, dict):
        raise ConfigError(f"planner.{key}", "missing or not a mapping")
    return value


def _number_list(table: Mapping[str, Any], key: str, where: str, lo: float, hi: float) -> tuple[float, ...]:
    value = table.get(key)
    path = f"{where}.{key}"
    if not isinstance(value, list) or not value:
        raise ConfigError(path, f"expected a non-empty list of numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
            raise ConfigError(path, f"each value must be a number in [{lo}, {hi}], got {v!r}")
        out.append(float(v))
    return tuple(out)


def _flag(table: Mapping[str, Any], key: str, where: str) -> bool:
    value = table.get(key)
    if not isinstance(value, bool):
        raise ConfigError(f"{where}.{key}", f"expected true or false, got {value!r}")
    return value


def parse_planner_config(raw: Any) -> PlannerConfig:
    """Validate a parsed ``planner.yaml`` mapping into a :class:`PlannerConfig`."""
    if not isinstance(raw, dict):
        raise ConfigError("planner", "expected a mapping")
    g = _section(raw, "grasps")
    m = _section(raw, "motion")
    k = _section(raw, "ik")
    e = _section(raw, "effort")
    planner = m.get("ompl_planner")
    if planner not in OMPL_PLANNERS:
        raise ConfigError("planner.motion.ompl_planner", f"{planner!r} is not one of {', '.join(OMPL_PLANNERS)}")
    return PlannerConfig(
        grasps=GraspConfig(
            n_yaw=int(require_number(g, "n_yaw", "planner.grasps", minimum=1, maximum=72, integer=True)),
            height_offsets_m=_number_list(g, "height_offsets_m", "planner.grasps", -0.05, 0.05),
            tilts_rad=tuple(math.radians(t) for t in _number_list(g, "tilts_deg", "planner.grasps", -45.0, 45.0)),
            clearance_m=require_number(g, "clearance_m", "planner.grasps", minimum=0.0, maximum=0.02),
            grip_force_n=require_number(g, "grip_force_n", "planner.grasps", minimum=0.0, maximum=20.0),
        ),
        motion=MotionConfig(
            linear_length_m=require_number(m, "linear_length_m", "planner.motion", minimum=0.01, maximum=0.3),
            lift_clearance_m=require_number(m, "lift_clearance_m", "planner.motion", minimum=0.0, maximum=0.1),
            linear_step_m=require_number(m, "linear_step_m", "planner.motion", minimum=0.0005, maximum=0.05),
            max_tilt_rad=math.radians(require_number(m, "max_tilt_deg", "planner.motion", minimum=0.5, maximum=90.0)),
            check_step_rad=require_number(m, "check_step_rad", "planner.motion", minimum=0.001, maximum=0.2),
            ompl_planner=str(planner),
            ompl_time_s=require_number(m, "ompl_time_s", "planner.motion", minimum=0.01, maximum=60.0),
            ompl_range_rad=require_number(m, "ompl_range_rad", "planner.motion", minimum=0.01, maximum=3.0),
            max_config_pairs=int(require_number(m, "max_config_pairs", "planner.motion", minimum=1, maximum=100, integer=True)),
            simplify_time_s=require_number(m, "simplify_time_s", "planner.motion", minimum=0.0, maximum=10.0),
            penetration_tolerance_m=require_number(m, "penetration_tolerance_m", "planner.motion", minimum=0.0, maximum=0.005),
        ),
        ik=IKConfig(
            tolerance_m=require_number(k, "tolerance_m", "planner.ik", minimum=1e-8, maximum=1e-4),
            tolerance_rad=require_number(k, "tolerance_rad", "planner.ik", minimum=1e-8, maximum=math.radians(0.1)),
            max_iterations=int(require_number(k, "max_iterations", "planner.ik", minimum=1, maximum=10000, integer=True)),
            restarts=int(require_number(k, "restarts", "planner.ik", minimum=0, maximum=100, integer=True)),
            damping=require_number(k, "damping", "planner.ik", minimum=0.0, maximum=1.0),
        ),
        effort=EffortConfig(
            max_task_plans=int(require_number(e, "max_task_plans", "planner.effort", minimum=1, maximum=1000, integer=True)),
            task_timeout_s=require_number(e, "task_timeout_s", "planner.effort", minimum=0.01, maximum=3600.0),
            total_timeout_s=require_number(e, "total_timeout_s", "planner.effort", minimum=0.1, maximum=36000.0),
            seed=int(require_number(e, "seed", "planner.effort", minimum=0, maximum=2**31 - 1, integer=True)),
            clearing_moves=_flag(e, "clearing_moves", "planner.effort"),
            footprint_filter=_flag(e, "footprint_filter", "planner.effort"),
            footprint_task_timeout_s=require_number(e, "footprint_task_timeout_s", "planner.effort", minimum=0.01,
                                                    maximum=3600.0),
            keep_arm=_flag(e, "keep_arm", "planner.effort"),
        ),
    )


def load_planner_config(path: Path | None = None) -> PlannerConfig:
    """Load ``config/planner.yaml`` (or ``path``)."""
    path = Path(path) if path is not None else config_dir() / "planner.yaml"
    return parse_planner_config(load_yaml(path))
