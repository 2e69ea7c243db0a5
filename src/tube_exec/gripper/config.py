"""Gripper bus configuration (``config/gripper.yaml``), loaded once into frozen dataclasses."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError
from tube_common.plan import Arm

__all__ = [
    "BusConfig",
    "GripperTiming",
    "GripThresholds",
    "GripperConfig",
    "INTERFACES",
    "load_gripper_config",
    "gripper_config_from_dict",
]

#: python-can interfaces this project supports.
INTERFACES = ("socketcand", "socketcan")


@dataclass(frozen=True)
class BusConfig:
    """Where the CAN bus is.

    Attributes:
        interface: ``socketcand`` (TCP to a socketcand server, the simulator) or
            ``socketcan`` (a Linux CAN interface, real hardware).
        channel: bus name (``can0``).
        host: socketcand server address.
        port: socketcand server TCP port (0 lets a server pick a free one).
        connect_timeout_s: give up reaching the socketcand server after this [s].
    """

    interface: str
    channel: str
    host: str
    port: int
    connect_timeout_s: float


@dataclass(frozen=True)
class GripperTiming:
    """Periods and timeouts [s]; see ``config/gripper.yaml`` for what each one does."""

    status_period_s: float
    heartbeat_period_s: float
    heartbeat_timeout_s: float
    ack_timeout_s: float
    command_timeout_s: float
    motion_timeout_s: float


@dataclass(frozen=True)
class GripThresholds:
    """How motion end and a held object are recognised (units in the names)."""

    width_tolerance_m: float
    object_width_tolerance_m: float
    stall_margin_m: float
    min_object_width_m: float
    squeeze_m: float
    settle_speed_mps: float
    settle_time_s: float


@dataclass(frozen=True)
class GripperConfig:
    """Everything ``config/gripper.yaml`` holds.

    Attributes:
        bus: the bus.
        nodes: CAN node id per arm.
        timing: periods and timeouts.
        grip: motion-end and object-detection thresholds.
        handshake_holdoff_s: simulator's socketcand server: quiet time after a client's
            rawmode ``< ok >`` so that the client's handshake read sees it alone [s].
        max_clients: simulator's socketcand server: connection limit.
    """

    bus: BusConfig
    nodes: Mapping[Arm, int]
    timing: GripperTiming
    grip: GripThresholds
    handshake_holdoff_s: float
    max_clients: int

    def node(self, arm: Arm) -> int:
        """CAN node id of ``arm``'s gripper."""
        return self.nodes[arm]


def _table(d: Any, key: str, where: str) -> Mapping[str, Any]:
    path = f"{where}.{key}" if where else key
    if not isinstance(d, Mapping) or key not in d:
        raise ConfigError(path, "missing")
    value = d[key]
    if not isinstance(value, Mapping):
        raise ConfigError(path, f"expected a table, got {value!r}")
    return value


def _string(d: Mapping[str, Any], key: str, where: str) -> str:
    if key not in d:
        raise ConfigError(f"{where}.{key}", "missing")
    value = d[key]
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}.{key}", f"expected a non-empty string, got {value!r}")
    return value


def gripper_config_from_dict(d: Any, where: str = "gripper") -> GripperConfig:
    """Validate a parsed ``gripper.yaml``.

    Args:
        d: the parsed YAML document.
        where: key prefix for error messages.

    Raises:
        ConfigError: naming the first missing or invalid key.
    """
    if not isinstance(d, Mapping):
        raise ConfigError(where, f"expected a table, got {d!r}")
    bus_t = _table(d, "bus", where)
    bw = f"{where}.bus"
    interface = _string(bus_t, "interface", bw)
    if interface not in INTERFACES:
        raise ConfigError(f"{bw}.interface", f"{interface!r} is not one of {', '.join(INTERFACES)}")
    bus = BusConfig(
        interface=interface,
        channel=_string(bus_t, "channel", bw),
        host=_string(bus_t, "host", bw),
        port=int(require_number(bus_t, "port", bw, minimum=0, maximum=65535, integer=True)),
        connect_timeout_s=require_number(bus_t, "connect_timeout_s", bw, minimum=0.01, maximum=60.0),
    )
    nodes_t = _table(d, "nodes", where)
    nodes = {
        arm: int(require_number(nodes_t, arm.value, f"{where}.nodes", minimum=1, maximum=127, integer=True))
        for arm in Arm
    }
    if nodes[Arm.LEFT] == nodes[Arm.RIGHT]:
        raise ConfigError(f"{where}.nodes", f"left and right share node id {nodes[Arm.LEFT]}")
    extra = sorted(set(nodes_t) - {a.value for a in Arm})
    if extra:
        raise ConfigError(f"{where}.nodes.{extra[0]}", "unknown arm; expected left and right")
    tw = f"{where}.timing"
    timing_t = _table(d, "timing", where)
    timing = GripperTiming(
        **{
            k: require_number(timing_t, k, tw, minimum=1e-3, maximum=60.0)
            for k in GripperTiming.__dataclass_fields__
        }
    )
    if timing.heartbeat_timeout_s <= timing.heartbeat_period_s:
        raise ConfigError(
            f"{tw}.heartbeat_timeout_s",
            f"{timing.heartbeat_timeout_s} s must exceed heartbeat_period_s {timing.heartbeat_period_s} s",
        )
    if timing.ack_timeout_s <= timing.status_period_s:
        raise ConfigError(
            f"{tw}.ack_timeout_s", f"{timing.ack_timeout_s} s must exceed status_period_s {timing.status_period_s} s"
        )
    if timing.command_timeout_s <= timing.motion_timeout_s:
        raise ConfigError(
            f"{tw}.command_timeout_s",
            f"{timing.command_timeout_s} s must exceed motion_timeout_s {timing.motion_timeout_s} s",
        )
    gw = f"{where}.grip"
    grip_t = _table(d, "grip", where)
    grip = GripThresholds(
        width_tolerance_m=require_number(grip_t, "width_tolerance_m", gw, minimum=1e-5, maximum=0.01),
        object_width_tolerance_m=require_number(grip_t, "object_width_tolerance_m", gw, minimum=1e-5, maximum=0.02),
        stall_margin_m=require_number(grip_t, "stall_margin_m", gw, minimum=1e-5, maximum=0.01),
        min_object_width_m=require_number(grip_t, "min_object_width_m", gw, minimum=0.0, maximum=0.05),
        squeeze_m=require_number(grip_t, "squeeze_m", gw, minimum=0.0, maximum=0.02),
        settle_speed_mps=require_number(grip_t, "settle_speed_mps", gw, minimum=1e-5, maximum=1.0),
        settle_time_s=require_number(grip_t, "settle_time_s", gw, minimum=0.0, maximum=1.0),
    )
    if grip.stall_margin_m >= grip.squeeze_m:
        raise ConfigError(
            f"{gw}.stall_margin_m",
            f"{grip.stall_margin_m} m must be below squeeze_m {grip.squeeze_m} m (an object of the expected width must stall the fingers)",
        )
    sim_t = _table(d, "sim", where)
    return GripperConfig(
        bus=bus,
        nodes=MappingProxyType(nodes),
        timing=timing,
        grip=grip,
        handshake_holdoff_s=require_number(sim_t, "handshake_holdoff_s", f"{where}.sim", minimum=0.0, maximum=5.0),
        max_clients=int(require_number(sim_t, "max_clients", f"{where}.sim", minimum=1, maximum=64, integer=True)),
    )


def load_gripper_config(path: Path | None = None) -> GripperConfig:
    """Load and validate ``gripper.yaml`` (default: the configuration folder's).

    Raises:
        ConfigError: the file is missing, malformed, or a value is invalid (the key is named).
    """
    path = Path(path) if path is not None else config_dir() / "gripper.yaml"
    return gripper_config_from_dict(load_yaml(path), where=path.stem)
