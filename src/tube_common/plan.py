"""Plan values shared by the planner daemon and the executive (ROS-free, immutable).

A :class:`MovePlan` is one pick-and-place of one tube, already solved down to joint space:
an ordered tuple of steps that the executive runs one after the other. Joint values are in
radians, in kinematic-chain order of one arm (7 values: ABB axes 1, 2, 7, 3, 4, 5, 6), see
``tube_common.robot.ARM_JOINT_NAMES``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Mapping, Union

from tube_common.errors import TubeError

__all__ = [
    "Arm",
    "HoleRef",
    "JointPathStep",
    "GripperStep",
    "Step",
    "GraspSpec",
    "MovePlan",
    "move_plan_to_dict",
    "move_plan_from_dict",
]


class Arm(str, Enum):
    """One of the YuMi's two arms. The value is the suffix-free name used in messages."""

    LEFT = "left"
    RIGHT = "right"

    @property
    def suffix(self) -> str:
        """URDF joint-name suffix: ``l`` or ``r``."""
        return self.value[0]

    @property
    def egm_unit(self) -> str:
        """ABB mechanical unit name: ``rob_l`` or ``rob_r``."""
        return f"rob_{self.suffix}"


@dataclass(frozen=True, order=True)
class HoleRef:
    """A hole of a named rack; row 0 is the first line of the rack's grid, column 0 its first character."""

    rack: str
    row: int
    col: int

    def __str__(self) -> str:
        return f"{self.rack}[{self.row},{self.col}]"


@dataclass(frozen=True)
class JointPathStep:
    """Move one arm through joint-space waypoints.

    Attributes:
        name: what the step does: ``approach``, ``descend_pick``, ``lift``, ``transit``,
            ``descend_place``, ``retreat`` or ``home``.
        arm: which arm moves; the other arm holds still.
        waypoints_rad: N >= 2 waypoints of 7 joint values each [rad]; the first is where the
            arm is expected to be when the step starts.
        linear: True for the straight pick-up / place-down segments along the hole axis
            (the executive may move these more slowly).
    """

    name: str
    arm: Arm
    waypoints_rad: tuple[tuple[float, ...], ...]
    linear: bool = False

    def __post_init__(self) -> None:
        if len(self.waypoints_rad) < 2:
            raise TubeError(f"step {self.name}: a joint path needs at least 2 waypoints")
        for i, q in enumerate(self.waypoints_rad):
            if len(q) != 7:
                raise TubeError(f"step {self.name}: waypoint {i} has {len(q)} values, expected 7")
            if not all(math.isfinite(v) for v in q):
                raise TubeError(f"step {self.name}: waypoint {i} is not finite")


@dataclass(frozen=True)
class GripperStep:
    """Drive one gripper.

    Attributes:
        name: ``open``, ``grip`` or ``release``.
        arm: whose gripper.
        command: ``open`` (to ``width_m``) or ``grip`` (close until ``force_n`` on an object
            expected to be ``width_m`` wide).
        width_m: target opening, or the expected object width for ``grip`` [m].
        force_n: grip force [N] (ignored for ``open``).
        expect_object: after this step the fingers must hold an object (True), or must not (False).
    """

    name: str
    arm: Arm
    command: str
    width_m: float
    force_n: float = 0.0
    expect_object: bool = False

    def __post_init__(self) -> None:
        if self.command not in ("open", "grip"):
            raise TubeError(f"step {self.name}: gripper command {self.command!r} is not open or grip")
        if not (math.isfinite(self.width_m) and 0.0 <= self.width_m <= 0.05):
            raise TubeError(f"step {self.name}: width {self.width_m!r} m outside 0..0.05 m")
        if not (math.isfinite(self.force_n) and 0.0 <= self.force_n <= 20.0):
            raise TubeError(f"step {self.name}: force {self.force_n!r} N outside 0..20 N")


Step = Union[JointPathStep, GripperStep]


@dataclass(frozen=True)
class GraspSpec:
    """A grasp of a tube, in the tube's frame (origin at the tube's bottom centre, z up its axis).

    Attributes:
        grasp_id: index into the tube type's candidate grasps.
        yaw_rad: rotation of the gripper about the tube axis [rad].
        height_m: height of the finger centre above the tube's bottom [m].
        tilt_rad: tilt of the approach direction from vertical [rad].
        width_m: finger opening to approach with [m].
    """

    grasp_id: int
    yaw_rad: float
    height_m: float
    tilt_rad: float
    width_m: float


@dataclass(frozen=True)
class MovePlan:
    """One planned move of one tube, from hole to hole, with every step solved."""

    tube_type: str
    from_hole: HoleRef
    to_hole: HoleRef
    arm: Arm
    grasp: GraspSpec
    steps: tuple[Step, ...]
    info: Mapping[str, Any] = field(default_factory=dict)


def _step_to_dict(step: Step) -> dict[str, Any]:
    if isinstance(step, JointPathStep):
        return {
            "kind": "joint_path",
            "name": step.name,
            "arm": step.arm.value,
            "linear": step.linear,
            "waypoints_rad": [list(q) for q in step.waypoints_rad],
        }
    return {
        "kind": "gripper",
        "name": step.name,
        "arm": step.arm.value,
        "command": step.command,
        "width_m": step.width_m,
        "force_n": step.force_n,
        "expect_object": step.expect_object,
    }


def _step_from_dict(d: Mapping[str, Any]) -> Step:
    kind = d.get("kind")
    if kind == "joint_path":
        return JointPathStep(
            name=str(d["name"]),
            arm=Arm(d["arm"]),
            waypoints_rad=tuple(tuple(float(v) for v in q) for q in d["waypoints_rad"]),
            linear=bool(d.get("linear", False)),
        )
    if kind == "gripper":
        return GripperStep(
            name=str(d["name"]),
            arm=Arm(d["arm"]),
            command=str(d["command"]),
            width_m=float(d["width_m"]),
            force_n=float(d.get("force_n", 0.0)),
            expect_object=bool(d.get("expect_object", False)),
        )
    raise TubeError(f"unknown step kind {kind!r}; expected joint_path or gripper")


def move_plan_to_dict(move: MovePlan) -> dict[str, Any]:
    """Plain-JSON form of a move (the plan format's move, extended with arm, grasp and steps)."""
    return {
        "type": move.tube_type,
        "from": {"rack": move.from_hole.rack, "row": move.from_hole.row, "col": move.from_hole.col},
        "to": {"rack": move.to_hole.rack, "row": move.to_hole.row, "col": move.to_hole.col},
        "arm": move.arm.value,
        "grasp": {
            "id": move.grasp.grasp_id,
            "yaw_rad": move.grasp.yaw_rad,
            "height_m": move.grasp.height_m,
            "tilt_rad": move.grasp.tilt_rad,
            "width_m": move.grasp.width_m,
        },
        "steps": [_step_to_dict(s) for s in move.steps],
        "info": dict(move.info),
    }


def move_plan_from_dict(d: Mapping[str, Any]) -> MovePlan:
    """Inverse of :func:`move_plan_to_dict`; a malformed dict raises :class:`TubeError`."""
    try:
        g = d["grasp"]
        return MovePlan(
            tube_type=str(d["type"]),
            from_hole=HoleRef(str(d["from"]["rack"]), int(d["from"]["row"]), int(d["from"]["col"])),
            to_hole=HoleRef(str(d["to"]["rack"]), int(d["to"]["row"]), int(d["to"]["col"])),
            arm=Arm(d["arm"]),
            grasp=GraspSpec(
                grasp_id=int(g["id"]),
                yaw_rad=float(g["yaw_rad"]),
                height_m=float(g["height_m"]),
                tilt_rad=float(g["tilt_rad"]),
                width_m=float(g["width_m"]),
            ),
            steps=tuple(_step_from_dict(s) for s in d["steps"]),
            info=dict(d.get("info", {})),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise TubeError(f"malformed move plan: {exc!r}") from None
