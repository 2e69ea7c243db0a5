"""Names of the YuMi's joints, in kinematic-chain order, shared by every component.

URDF joint names follow ABB axis numbers, so ``yumi_joint_7_*`` is the third joint of the chain
(see ``shared/reference/yumi.md``). Everything in this project that holds 7 values for one arm
holds them in chain order: axes 1, 2, 7, 3, 4, 5, 6.
"""

from __future__ import annotations

from tube_common.plan import Arm

__all__ = ["ARM_AXIS_ORDER", "ARM_JOINT_NAMES", "FINGER_JOINT_NAMES", "ALL_ARM_JOINT_NAMES"]

#: ABB axis numbers in kinematic-chain order.
ARM_AXIS_ORDER: tuple[int, ...] = (1, 2, 7, 3, 4, 5, 6)

#: URDF joint names per arm, in chain order.
ARM_JOINT_NAMES: dict[Arm, tuple[str, ...]] = {
    arm: tuple(f"yumi_joint_{axis}_{arm.suffix}" for axis in ARM_AXIS_ORDER) for arm in Arm
}

#: Prismatic finger joints per arm; the second mimics the first.
FINGER_JOINT_NAMES: dict[Arm, tuple[str, str]] = {
    arm: (f"gripper_{arm.suffix}_joint", f"gripper_{arm.suffix}_joint_m") for arm in Arm
}

ALL_ARM_JOINT_NAMES: tuple[str, ...] = ARM_JOINT_NAMES[Arm.LEFT] + ARM_JOINT_NAMES[Arm.RIGHT]
