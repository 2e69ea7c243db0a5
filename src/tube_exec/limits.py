"""Joint limits of one YuMi arm, read once from the URDF and ``config/robot.yaml`` (ROS-free).

Position and velocity limits are ABB's and live in ``urdf/yumi.urdf``; acceleration and jerk
limits are chosen values in ``config/robot.yaml``. Nothing here duplicates a number.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError
from tube_common.plan import Arm
from tube_common.robot import ARM_JOINT_NAMES

__all__ = ["ArmLimits", "load_arm_limits"]


def _ro(values) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class ArmLimits:
    """Limits of one arm's 7 joints in chain order (read-only arrays of shape (7,)).

    Attributes:
        lower_rad: lower position limits [rad].
        upper_rad: upper position limits [rad].
        velocity_rad_s: symmetric velocity limits [rad/s].
        acceleration_rad_s2: symmetric acceleration limits [rad/s^2].
        jerk_rad_s3: symmetric jerk limits [rad/s^3].
    """

    lower_rad: np.ndarray
    upper_rad: np.ndarray
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray

    @staticmethod
    def of(lower_rad, upper_rad, velocity_rad_s, acceleration_rad_s2, jerk_rad_s3) -> "ArmLimits":
        """Build from sequences, validating shapes and signs (misuse raises ConfigError)."""
        arrays = [_ro(v) for v in (lower_rad, upper_rad, velocity_rad_s, acceleration_rad_s2, jerk_rad_s3)]
        names = ("lower_rad", "upper_rad", "velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3")
        for name, a in zip(names, arrays):
            if a.shape != (7,) or not np.all(np.isfinite(a)):
                raise ConfigError(f"limits.{name}", f"expected 7 finite values, got {a.tolist()}")
        for name, a in zip(names[2:], arrays[2:]):
            if np.any(a <= 0):
                raise ConfigError(f"limits.{name}", f"expected positive values, got {a.tolist()}")
        if np.any(arrays[0] >= arrays[1]):
            raise ConfigError("limits.lower_rad", "a lower limit is not below its upper limit")
        return ArmLimits(*arrays)

    def contains(self, q_rad, margin_rad: float = 0.0) -> bool:
        """True if every joint of ``q_rad`` (7,) lies within the position limits (+ margin) [rad]."""
        q = np.asarray(q_rad, dtype=float)
        return bool(np.all(q >= self.lower_rad - margin_rad) and np.all(q <= self.upper_rad + margin_rad))


def _urdf_limits(urdf_path: Path, names: tuple[str, ...]) -> tuple[list[float], list[float], list[float]]:
    try:
        root = ET.parse(urdf_path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(str(urdf_path), f"cannot read the URDF: {exc}") from None
    joints = {j.get("name"): j for j in root.iter("joint")}
    lower, upper, vel = [], [], []
    for n in names:
        j = joints.get(n)
        lim = j.find("limit") if j is not None else None
        if lim is None:
            raise ConfigError(f"{urdf_path.name}.{n}", "joint or its <limit> missing")
        try:
            lower.append(float(lim.get("lower")))
            upper.append(float(lim.get("upper")))
            vel.append(float(lim.get("velocity")))
        except (TypeError, ValueError):
            raise ConfigError(f"{urdf_path.name}.{n}.limit", "lower, upper and velocity must be numbers") from None
    return lower, upper, vel


def _vector7(table, key: str, where: str) -> list[float]:
    v = table.get(key) if isinstance(table, dict) else None
    if not isinstance(v, list) or len(v) != 7:
        raise ConfigError(f"{where}.{key}", "expected a list of 7 numbers")
    return [require_number({key: x}, key, where, minimum=1e-9) for x in v]


@lru_cache(maxsize=8)
def _load(arm: Arm, robot_yaml: str) -> ArmLimits:
    path = Path(robot_yaml)
    cfg = load_yaml(path)
    if not isinstance(cfg, dict):
        raise ConfigError(str(path), "expected a mapping")
    urdf_rel = cfg.get("urdf")
    if not isinstance(urdf_rel, str):
        raise ConfigError("robot.urdf", "missing (path of the URDF relative to the repository)")
    urdf = path.resolve().parent.parent / urdf_rel
    lower, upper, vel = _urdf_limits(urdf, ARM_JOINT_NAMES[arm])
    acc = _vector7(cfg, "acceleration_limits_rad_s2", "robot")
    jerk = _vector7(cfg, "jerk_limits_rad_s3", "robot")
    return ArmLimits.of(lower, upper, vel, acc, jerk)


def load_arm_limits(arm: Arm, robot_yaml: Path | None = None) -> ArmLimits:
    """Limits of one arm: URDF positions/velocities plus ``robot.yaml`` accelerations/jerks.

    Args:
        arm: which arm.
        robot_yaml: the robot configuration (default ``config_dir()/robot.yaml``).

    Raises:
        ConfigError: a file or key is missing or malformed (the message names it).
    """
    return _load(arm, str(robot_yaml or config_dir() / "robot.yaml"))
