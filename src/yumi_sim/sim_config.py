"""The simulator's configuration (``config/sim.yaml``), validated once into a frozen value (no pybullet)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError

__all__ = ["SimConfig", "parse_sim_config", "load_sim_config"]


@dataclass(frozen=True)
class SimConfig:
    """``config/sim.yaml``, validated (see the file for meanings and units)."""

    time_step_s: float
    substeps: int
    gravity_m_s2: float
    solver_iterations: int
    contact_breaking_threshold_m: float
    arm_position_gain: float
    arm_velocity_gain: float
    finger_max_speed_m_s: float
    finger_default_force_n: float
    finger_initial_opening_m: float
    finger_friction: float
    grasp_min_finger_force_n: float
    grasp_constraint_max_force_n: float
    grasp_release_margin_m: float
    tube_friction: float
    tube_rolling_friction: float
    rack_friction: float
    table_friction: float
    restitution: float
    max_tilt_in_hole_rad: float
    probe_above_bottom_m: float
    lean_report_deg: float  # [deg] the tube watch reports a tube in a hole tilted more than this
    joint_states_rate_hz: float
    rtf_log_period_s: float
    max_catch_up_s: float
    realtime_priority: int = 0


def _section(raw: Any, key: str) -> Mapping[str, Any]:
    value = raw.get(key) if isinstance(raw, dict) else None
    if not isinstance(value, dict):
        raise ConfigError(f"sim.{key}", "missing or not a mapping")
    return value


def parse_sim_config(raw: Any) -> SimConfig:
    """Validate the mapping of ``config/sim.yaml``; a bad value raises ConfigError naming its key."""
    ph, arm, fi, gr, co, gt, no = (_section(raw, k) for k in
                                   ("physics", "arm", "fingers", "grasp", "contact", "ground_truth", "node"))
    n = require_number
    return SimConfig(
        time_step_s=n(ph, "time_step_s", "sim.physics", minimum=1e-4, maximum=0.02),
        substeps=int(n(ph, "substeps", "sim.physics", minimum=1, maximum=50, integer=True)),
        gravity_m_s2=n(ph, "gravity_m_s2", "sim.physics", minimum=0.0, maximum=20.0),
        solver_iterations=int(n(ph, "solver_iterations", "sim.physics", minimum=1, maximum=1000, integer=True)),
        contact_breaking_threshold_m=n(ph, "contact_breaking_threshold_m", "sim.physics", minimum=1e-4, maximum=0.05),
        arm_position_gain=n(arm, "position_gain", "sim.arm", minimum=0.0, maximum=10.0),
        arm_velocity_gain=n(arm, "velocity_gain", "sim.arm", minimum=0.0, maximum=10.0),
        finger_max_speed_m_s=n(fi, "max_speed_m_s", "sim.fingers", minimum=1e-4, maximum=2.0),
        finger_default_force_n=n(fi, "default_force_n", "sim.fingers", minimum=0.0, maximum=200.0),
        finger_initial_opening_m=n(fi, "initial_opening_m", "sim.fingers", minimum=0.0, maximum=0.05),
        finger_friction=n(fi, "friction", "sim.fingers", minimum=0.0, maximum=5.0),
        grasp_min_finger_force_n=n(gr, "min_finger_force_n", "sim.grasp", minimum=0.01, maximum=100.0),
        grasp_constraint_max_force_n=n(gr, "constraint_max_force_n", "sim.grasp", minimum=0.1, maximum=1000.0),
        grasp_release_margin_m=n(gr, "release_margin_m", "sim.grasp", minimum=0.0, maximum=0.01),
        tube_friction=n(co, "tube_friction", "sim.contact", minimum=0.0, maximum=5.0),
        tube_rolling_friction=n(co, "tube_rolling_friction", "sim.contact", minimum=0.0, maximum=1.0),
        rack_friction=n(co, "rack_friction", "sim.contact", minimum=0.0, maximum=5.0),
        table_friction=n(co, "table_friction", "sim.contact", minimum=0.0, maximum=5.0),
        restitution=n(co, "restitution", "sim.contact", minimum=0.0, maximum=1.0),
        max_tilt_in_hole_rad=n(gt, "max_tilt_in_hole_rad", "sim.ground_truth", minimum=0.0, maximum=1.5),
        probe_above_bottom_m=n(gt, "probe_above_bottom_m", "sim.ground_truth", minimum=0.0, maximum=0.05),
        lean_report_deg=n(gt, "lean_report_deg", "sim.ground_truth", minimum=0.5, maximum=45.0),
        joint_states_rate_hz=n(no, "joint_states_rate_hz", "sim.node", minimum=200.0, maximum=2000.0),
        rtf_log_period_s=n(no, "rtf_log_period_s", "sim.node", minimum=0.1, maximum=3600.0),
        max_catch_up_s=n(no, "max_catch_up_s", "sim.node", minimum=0.004, maximum=10.0),
        realtime_priority=int(n(no, "realtime_priority", "sim.node", minimum=0, maximum=99))
        if "realtime_priority" in no else 0,
    )


@lru_cache(maxsize=4)
def load_sim_config(path: Path | None = None) -> SimConfig:
    """Load ``config/sim.yaml`` (or ``path``) once; bad values raise ConfigError naming the key."""
    return parse_sim_config(load_yaml(Path(path) if path is not None else config_dir() / "sim.yaml"))
