"""ABB EGM protocol for the YuMi: the schema (``abb_egm.proto``) and its one codec (ROS-free)."""

from tube_exec.egm.codec import (
    N_JOINTS,
    MciState,
    MotorState,
    RapidState,
    RobotCodec,
    RobotFrame,
    SensorCodec,
    SensorFrame,
    chain_rad_to_wire_deg,
    decode_robot,
    decode_sensor,
    encode_robot,
    encode_sensor,
    wire_deg_to_chain_rad,
)

__all__ = [
    "N_JOINTS",
    "MciState",
    "MotorState",
    "RapidState",
    "RobotCodec",
    "RobotFrame",
    "SensorCodec",
    "SensorFrame",
    "chain_rad_to_wire_deg",
    "decode_robot",
    "decode_sensor",
    "encode_robot",
    "encode_sensor",
    "wire_deg_to_chain_rad",
]
