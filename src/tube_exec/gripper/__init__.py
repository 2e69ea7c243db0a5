"""The servo grippers over CAN: frame codec, configuration, and the python-can client.

Protocol: ``docs/can_protocol.md``. The simulator's end is :mod:`yumi_sim.can_gripper`.
"""

from tube_exec.gripper.client import (
    FAULT_DEVICE,
    FAULT_HEARTBEAT,
    FAULT_OBJECT_LOST,
    CanGripper,
    GripperCounters,
    GripperFault,
    GripperOutcome,
    GripperResult,
    GripperStatus,
    open_bus,
)
from tube_exec.gripper.config import GripperConfig, gripper_config_from_dict, load_gripper_config

__all__ = [
    "FAULT_DEVICE",
    "FAULT_HEARTBEAT",
    "FAULT_OBJECT_LOST",
    "CanGripper",
    "GripperConfig",
    "GripperCounters",
    "GripperFault",
    "GripperOutcome",
    "GripperResult",
    "GripperStatus",
    "gripper_config_from_dict",
    "load_gripper_config",
    "open_bus",
]
