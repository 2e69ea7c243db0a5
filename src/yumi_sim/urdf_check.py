"""Read the YuMi URDF's joints and check its structure (ROS-free, no pybullet).

:func:`read_urdf` gives the joints as frozen values, so that planners read limits from
the one URDF instead of typing them again; :func:`check_yumi_urdf` lists what is wrong
with a URDF that is meant to be the YuMi of this project (empty list: fine).

Example:
    >>> model = read_urdf(load_robot_config().urdf_path)
    >>> model.arm_velocity_limits_rad_s(Arm.RIGHT)[4]
    6.98132
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

from tube_common.errors import ConfigError
from tube_common.plan import Arm
from tube_common.robot import ARM_JOINT_NAMES, FINGER_JOINT_NAMES

__all__ = ["UrdfJoint", "UrdfModel", "read_urdf", "parse_urdf", "check_yumi_urdf"]


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint. Lengths [m], angles [rad], velocities [rad/s or m/s], effort [N m or N]."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float
    velocity: float
    effort: float
    mimic: str | None


@dataclass(frozen=True)
class UrdfModel:
    """The joints and links of a URDF."""

    name: str
    joints: Mapping[str, UrdfJoint]
    links: tuple[str, ...]

    def arm_joints(self, arm: Arm) -> tuple[UrdfJoint, ...]:
        """The 7 arm joints of ``arm`` in chain order; a missing one raises ConfigError."""
        missing = [n for n in ARM_JOINT_NAMES[arm] if n not in self.joints]
        if missing:
            raise ConfigError("urdf", f"missing arm joints {', '.join(missing)}")
        return tuple(self.joints[n] for n in ARM_JOINT_NAMES[arm])

    def arm_lower_rad(self, arm: Arm) -> tuple[float, ...]:
        """Lower position limits of ``arm`` in chain order [rad]."""
        return tuple(j.lower for j in self.arm_joints(arm))

    def arm_upper_rad(self, arm: Arm) -> tuple[float, ...]:
        """Upper position limits of ``arm`` in chain order [rad]."""
        return tuple(j.upper for j in self.arm_joints(arm))

    def arm_velocity_limits_rad_s(self, arm: Arm) -> tuple[float, ...]:
        """Velocity limits of ``arm`` in chain order [rad/s]."""
        return tuple(j.velocity for j in self.arm_joints(arm))


def _floats(text: str | None, n: int, default: float, where: str) -> tuple[float, ...]:
    if text is None:
        return (default,) * n
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise ConfigError(where, f"expected {n} numbers, got {text!r}") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise ConfigError(where, f"expected {n} finite numbers, got {text!r}")
    return values


def parse_urdf(text: str, source: str = "urdf") -> UrdfModel:
    """Parse URDF text into joints and links.

    Raises:
        ConfigError: malformed XML or a malformed joint (names the joint).
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ConfigError(source, f"malformed XML: {exc}") from None
    if root.tag != "robot":
        raise ConfigError(source, f"root element is <{root.tag}>, expected <robot>")
    joints: dict[str, UrdfJoint] = {}
    for el in root.findall("joint"):
        name = el.get("name", "")
        where = f"{source} joint {name!r}"
        parent, child = el.find("parent"), el.find("child")
        if parent is None or child is None:
            raise ConfigError(where, "needs <parent> and <child>")
        origin = el.find("origin")
        axis = el.find("axis")
        limit = el.find("limit")
        mimic = el.find("mimic")
        joints[name] = UrdfJoint(
            name=name,
            kind=el.get("type", ""),
            parent=parent.get("link", ""),
            child=child.get("link", ""),
            xyz=_floats(origin.get("xyz") if origin is not None else None, 3, 0.0, f"{where} origin xyz"),  # type: ignore[arg-type]
            rpy=_floats(origin.get("rpy") if origin is not None else None, 3, 0.0, f"{where} origin rpy"),  # type: ignore[arg-type]
            axis=_floats(axis.get("xyz") if axis is not None else "1 0 0", 3, 0.0, f"{where} axis"),  # type: ignore[arg-type]
            lower=_floats(limit.get("lower") if limit is not None else None, 1, 0.0, f"{where} lower")[0],
            upper=_floats(limit.get("upper") if limit is not None else None, 1, 0.0, f"{where} upper")[0],
            velocity=_floats(limit.get("velocity") if limit is not None else None, 1, 0.0, f"{where} velocity")[0],
            effort=_floats(limit.get("effort") if limit is not None else None, 1, 0.0, f"{where} effort")[0],
            mimic=mimic.get("joint") if mimic is not None else None,
        )
    links = tuple(el.get("name", "") for el in root.findall("link"))
    return UrdfModel(name=root.get("name", ""), joints=MappingProxyType(joints), links=links)


def read_urdf(path: str | Path) -> UrdfModel:
    """Read and parse a URDF file.

    Raises:
        ConfigError: the file cannot be read or is malformed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read: {exc.strerror}") from None
    return parse_urdf(text, str(path))


def check_yumi_urdf(model: UrdfModel) -> list[str]:
    """Structural problems of a URDF meant as this project's YuMi (one line each; empty: fine).

    Checks: the world -> yumi_base_link -> yumi_body chain; 7 revolute joints per arm about
    local z, chained in order from yumi_body; limits ordered with positive velocities; the
    gripper base, the two prismatic fingers (the second mimicking the first) and the TCP frame.
    """
    problems: list[str] = []
    links = set(model.links)
    for name in ("world", "yumi_base_link", "yumi_body"):
        if name not in links:
            problems.append(f"link {name!r} missing")
    by_child = {j.child: j for j in model.joints.values()}
    if by_child.get("yumi_base_link") is None or by_child["yumi_base_link"].parent != "world":
        problems.append("yumi_base_link is not attached to world")
    if by_child.get("yumi_body") is None or by_child["yumi_body"].parent != "yumi_base_link":
        problems.append("yumi_body is not attached to yumi_base_link")
    for arm in Arm:
        parent = "yumi_body"
        for name in ARM_JOINT_NAMES[arm]:
            j = model.joints.get(name)
            if j is None:
                problems.append(f"joint {name!r} missing")
                break
            if j.kind != "revolute":
                problems.append(f"joint {name!r} is {j.kind}, expected revolute")
            if j.axis != (0.0, 0.0, 1.0):
                problems.append(f"joint {name!r} axis {j.axis}, expected (0, 0, 1)")
            if j.parent != parent:
                problems.append(f"joint {name!r} has parent {j.parent!r}, expected {parent!r}")
            if not (j.lower < j.upper and j.velocity > 0 and j.effort > 0):
                problems.append(f"joint {name!r} limits not ordered or not positive")
            parent = j.child
        s = arm.suffix
        base = f"gripper_{s}_base"
        if base not in by_child or by_child[base].parent != parent:
            problems.append(f"{base!r} is not fixed to the flange {parent!r}")
        drive, mimic = FINGER_JOINT_NAMES[arm]
        for name in (drive, mimic):
            j = model.joints.get(name)
            if j is None or j.kind != "prismatic" or j.parent != base:
                problems.append(f"finger joint {name!r} missing or not prismatic on {base!r}")
            elif not (j.lower == 0.0 and j.upper == 0.025):
                problems.append(f"finger joint {name!r} travel [{j.lower}, {j.upper}], expected [0, 0.025]")
        if mimic in model.joints and model.joints[mimic].mimic != drive:
            problems.append(f"finger joint {mimic!r} does not mimic {drive!r}")
        if f"yumi_tcp_{s}" not in links:
            problems.append(f"TCP link 'yumi_tcp_{s}' missing")
    return problems
