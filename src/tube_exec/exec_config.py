"""Configuration of EGM and of the executive, loaded once into frozen dataclasses (ROS-free).

``config/egm.yaml`` (ports, cycle, the controller emulator's behaviour) and
``config/executive.yaml`` (timing scales, loop, fault thresholds, execution). Every bad value
raises :class:`~tube_common.errors.ConfigError` naming its key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError
from tube_common.plan import Arm

__all__ = [
    "SupervisionConfig",
    "ControllerConfig",
    "EgmConfig",
    "TimingConfig",
    "LoopConfig",
    "FaultConfig",
    "ExecutionConfig",
    "ExecutiveConfig",
    "load_egm_config",
    "load_executive_config",
    "parse_egm_config",
    "parse_executive_config",
]


def _table(raw: Any, key: str, where: str) -> Mapping[str, Any]:
    v = raw.get(key) if isinstance(raw, Mapping) else None
    if not isinstance(v, Mapping):
        raise ConfigError(f"{where}.{key}" if where else key, "missing or not a mapping")
    return v


@dataclass(frozen=True)
class SupervisionConfig:
    """Motor supervision of the controller emulator (see ``config/egm.yaml``)."""

    torque_fraction: float
    torque_cycles: int
    blocked_error_rad: float
    blocked_speed_rad_s: float
    blocked_cycles: int
    back_off_rad: float


@dataclass(frozen=True)
class ControllerConfig:
    """The controller emulator's session behaviour."""

    comm_timeout_s: float
    final_messages: int
    convergence_rad: float
    max_reference_speed_factor: float
    supervision: SupervisionConfig


@dataclass(frozen=True)
class EgmConfig:
    """``config/egm.yaml``."""

    sensor_host: str
    sensor_ports: Mapping[Arm, int]
    sample_time_s: float
    controller: ControllerConfig


def parse_egm_config(raw: Any, where: str = "egm") -> EgmConfig:
    """Validate a parsed ``egm.yaml``; raises ConfigError naming the key."""
    if not isinstance(raw, Mapping):
        raise ConfigError(where, "expected a mapping")
    host = raw.get("sensor_host")
    if not isinstance(host, str) or not host:
        raise ConfigError(f"{where}.sensor_host", "expected a host name or address")
    ports_t = _table(raw, "sensor_ports", where)
    ports = {arm: int(require_number(ports_t, arm.value, f"{where}.sensor_ports", minimum=0, maximum=65535, integer=True)) for arm in Arm}
    c = _table(raw, "controller", where)
    cw = f"{where}.controller"
    s = _table(c, "supervision", cw)
    sw = f"{cw}.supervision"
    sup = SupervisionConfig(
        torque_fraction=require_number(s, "torque_fraction", sw, minimum=0.01),
        torque_cycles=int(require_number(s, "torque_cycles", sw, minimum=1, integer=True)),
        blocked_error_rad=require_number(s, "blocked_error_rad", sw, minimum=1e-6),
        blocked_speed_rad_s=require_number(s, "blocked_speed_rad_s", sw, minimum=0.0),
        blocked_cycles=int(require_number(s, "blocked_cycles", sw, minimum=1, integer=True)),
        back_off_rad=require_number(s, "back_off_rad", sw, minimum=0.0, maximum=0.1),
    )
    ctrl = ControllerConfig(
        comm_timeout_s=require_number(c, "comm_timeout_s", cw, minimum=0.004),
        final_messages=int(require_number(c, "final_messages", cw, minimum=0, integer=True)),
        convergence_rad=require_number(c, "convergence_rad", cw, minimum=0.0),
        max_reference_speed_factor=require_number(c, "max_reference_speed_factor", cw, minimum=1.0),
        supervision=sup,
    )
    return EgmConfig(host, ports, require_number(raw, "sample_time_s", where, minimum=0.004, maximum=0.1), ctrl)


def load_egm_config(path: Path | None = None) -> EgmConfig:
    """Read ``config/egm.yaml`` (or ``path``)."""
    return parse_egm_config(load_yaml(path or config_dir() / "egm.yaml"))


@dataclass(frozen=True)
class TimingConfig:
    """Scales of the limits TOPP-RA may use (fractions in (0, 1])."""

    velocity_scale: float
    acceleration_scale: float
    linear_velocity_scale: float


@dataclass(frozen=True)
class LoopConfig:
    """The real-time loop."""

    structure: str
    switch_interval_s: float
    command_queue: int
    latency_samples: int
    realtime_priority: int = 0


@dataclass(frozen=True)
class FaultConfig:
    """Thresholds of the fault monitor."""

    egm_timeout_s: float = 0.05
    stale_reads: int = 5
    tracking_tolerance_rad: float = 0.05
    tracking_lag_cycles: int = 8
    start_tolerance_rad: float = 0.01
    gripper_poll_s: float = 0.02


@dataclass(frozen=True)
class ExecutionConfig:
    """When a step is done, and when it is overdue."""

    settle_tolerance_rad: float
    settle_timeout_s: float
    step_timeout_factor: float
    release_above_seat_m: float


@dataclass(frozen=True)
class ExecutiveConfig:
    """``config/executive.yaml``."""

    timing: TimingConfig
    loop: LoopConfig
    faults: FaultConfig
    execution: ExecutionConfig


def parse_executive_config(raw: Any, where: str = "executive") -> ExecutiveConfig:
    """Validate a parsed ``executive.yaml``; raises ConfigError naming the key."""
    if not isinstance(raw, Mapping):
        raise ConfigError(where, "expected a mapping")
    t, tw = _table(raw, "timing", where), f"{where}.timing"
    timing = TimingConfig(
        velocity_scale=require_number(t, "velocity_scale", tw, minimum=0.01, maximum=1.0),
        acceleration_scale=require_number(t, "acceleration_scale", tw, minimum=0.01, maximum=1.0),
        linear_velocity_scale=require_number(t, "linear_velocity_scale", tw, minimum=0.01, maximum=1.0),
    )
    lp, lw = _table(raw, "loop", where), f"{where}.loop"
    structure = lp.get("structure")
    if structure not in ("thread", "process"):
        raise ConfigError(f"{lw}.structure", f"expected thread or process, got {structure!r}")
    loop = LoopConfig(
        structure=structure,
        switch_interval_s=require_number(lp, "switch_interval_s", lw, minimum=1e-5, maximum=0.1),
        command_queue=int(require_number(lp, "command_queue", lw, minimum=1, maximum=1024, integer=True)),
        latency_samples=int(require_number(lp, "latency_samples", lw, minimum=16, integer=True)),
        realtime_priority=int(require_number(lp, "realtime_priority", lw, minimum=0, maximum=99, integer=True)),
    )
    f, fw = _table(raw, "faults", where), f"{where}.faults"
    faults = FaultConfig(
        egm_timeout_s=require_number(f, "egm_timeout_s", fw, minimum=0.004),
        stale_reads=int(require_number(f, "stale_reads", fw, minimum=1, integer=True)),
        tracking_tolerance_rad=require_number(f, "tracking_tolerance_rad", fw, minimum=1e-4),
        tracking_lag_cycles=int(require_number(f, "tracking_lag_cycles", fw, minimum=1, maximum=256, integer=True)),
        start_tolerance_rad=require_number(f, "start_tolerance_rad", fw, minimum=1e-5),
        gripper_poll_s=require_number(f, "gripper_poll_s", fw, minimum=0.001),
    )
    e, ew = _table(raw, "execution", where), f"{where}.execution"
    execution = ExecutionConfig(
        settle_tolerance_rad=require_number(e, "settle_tolerance_rad", ew, minimum=1e-5),
        settle_timeout_s=require_number(e, "settle_timeout_s", ew, minimum=0.0),
        step_timeout_factor=require_number(e, "step_timeout_factor", ew, minimum=1.0),
        release_above_seat_m=require_number(e, "release_above_seat_m", ew, minimum=0.0, maximum=0.1),
    )
    return ExecutiveConfig(timing, loop, faults, execution)


def load_executive_config(path: Path | None = None) -> ExecutiveConfig:
    """Read ``config/executive.yaml`` (or ``path``)."""
    return parse_executive_config(load_yaml(path or config_dir() / "executive.yaml"))
