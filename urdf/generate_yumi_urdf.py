"""Write ``urdf/yumi.urdf``: the ABB YuMi IRB 14000 with servo grippers, from the reference numbers.

Run ``python urdf/generate_yumi_urdf.py`` after changing anything below; ``tests/sim`` checks
that the committed URDF equals this script's output, so the two never drift apart.

Kinematics (joint origins, axes, position and velocity limits) are the published numbers of
``shared/reference/yumi.md`` exactly. Everything else is our own estimate and marked as such:
collision/visual geometry are primitives (cylinders, spheres, boxes; standard URDF, so
robot_state_publisher and rviz read it too) sized to the real links; masses and inertias are
plausible estimates (ABB publishes neither); effort limits are estimates used as the simulated
motors' maximum torque.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

URDF_PATH = Path(__file__).resolve().parent / "yumi.urdf"

#: Published right-arm joints in chain order: (axis, xyz [m], rpy [rad], lower, upper [rad], vel [rad/s]).
ARM_JOINTS_R = (
    (1, (0.05355, -0.0725, 0.41492), (-0.9795, -0.5682, -2.3155), -2.94088, 2.94088, 3.14159),
    (2, (0.03, 0.0, 0.1), (1.5708, 0.0, 0.0), -2.50455, 0.75922, 3.14159),
    (7, (-0.03, 0.17283, 0.0), (-1.5708, 0.0, 0.0), -2.94088, 2.94088, 3.14159),
    (3, (-0.04188, 0.0, 0.07873), (1.5708, -1.5708, 0.0), -2.15548, 1.39626, 3.14159),
    (4, (0.0405, 0.16461, 0.0), (-1.5708, 0.0, 0.0), -5.06145, 5.06145, 6.98132),
    (5, (-0.027, 0.0, 0.10039), (1.5708, 0.0, 0.0), -1.53589, 2.40855, 6.98132),
    (6, (0.027, 0.029, 0.0), (-1.5708, 0.0, 0.0), -3.99680, 3.99680, 6.98132),
)
#: Left arm: identical except joint 1's origin.
JOINT1_L = ((0.05355, 0.07250, 0.41492), (0.9781, -0.5716, 2.3180))

#: Estimated motor torque limits per chain joint [N m] (not published; used as sim motor max force
#: and, times config/egm.yaml's torque_fraction, as the motor-supervision threshold). Chosen so that
#: the planned motions at robot.yaml's accelerations need at most ~65 % of them: measured peaks on
#: the small scene's plan were 50, 77, 68, 21, 3.4, 2.8, 0.2 N m with the simulator's PD servo.
EFFORT_NM = (110.0, 120.0, 105.0, 45.0, 15.0, 10.0, 8.0)
#: Estimated link masses [kg], link_1 .. link_7 (the original model's 2 kg placeholders, refined).
LINK_MASS_KG = (1.8, 1.6, 1.3, 1.1, 0.9, 0.6, 0.3)
#: Link radii of the collision capsules [m], sized to the real YuMi links (estimates from drawings).
LINK_RADIUS_M = (0.050, 0.045, 0.042, 0.040, 0.036, 0.034, 0.030)

GRIPPER_BASE_XYZ = (0.0, 0.0, 0.007)
GRIPPER_BASE_RPY = (0.0, 0.0, math.pi)
FINGER_XYZ = ((0.0, -0.0065, 0.0837), (0.0, 0.0065, 0.0837))
FINGER_RPY = ((0.0, 0.0, 0.0), (0.0, 0.0, math.pi))
FINGER_TRAVEL_M = 0.025
FINGER_VEL_M_S = 2.0
FINGER_EFFORT_N = 20.0
TCP_FROM_FLANGE_M = 0.1142  # ABB tool data of the servo gripper
# Finger pad (estimate): a box in the finger frame, inner face on the finger's x = 0 plane.
FINGER_PAD_SIZE_M = (0.008, 0.016, 0.034)  # x (thickness), y (width), z (length)
FINGER_PAD_CENTER_M = (-0.004, 0.0065, 0.017)  # in the finger frame (centred between the fingers)
GRIPPER_BODY_SIZE_M = (0.075, 0.040, 0.078)  # in gripper_base, z from 0.002 to 0.080

#: Visual materials, name -> rgba (declared once at the top of the URDF).
MATERIALS = {"yumi_grey": "0.86 0.86 0.84 1", "yumi_dark": "0.30 0.30 0.32 1", "gripper_dark": "0.22 0.22 0.24 1"}
ARM_GREY, JOINT_DARK, GRIPPER_DARK = "yumi_grey", "yumi_dark", "gripper_dark"


#: A negligible inertial for frame-only links: without one, pybullet would give them 1 kg.
_TINY_INERTIAL = ('    <inertial><mass value="1e-06"/>'
                  '<inertia ixx="1e-09" ixy="0" ixz="0" iyy="1e-09" iyz="0" izz="1e-09"/></inertial>\n')


def _f(values) -> str:
    return " ".join(f"{v:.6g}" if abs(v) > 1e-12 else "0" for v in values)


def _rpy_z_to(vec: np.ndarray) -> tuple[float, float, float]:
    """rpy that turns the local z axis onto ``vec`` (URDF cylinders lie along z)."""
    v = vec / np.linalg.norm(vec)
    pitch = math.atan2(math.hypot(v[0], v[1]), v[2])
    yaw = math.atan2(v[1], v[0])
    # R = Rz(yaw) Ry(pitch) maps z to v; as URDF rpy (fixed-axis x, y, z): roll 0, pitch, yaw.
    return (0.0, pitch, yaw)


def _capsule(end: tuple[float, float, float], radius: float, start=(0.0, 0.0, 0.0)) -> list[tuple[str, str]]:
    """A capsule from ``start`` to ``end`` as (origin xml, geometry xml) parts: cylinder + spheres."""
    a = np.asarray(start, float)
    b = np.asarray(end, float)
    parts = [(f'<origin xyz="{_f(a)}" rpy="0 0 0"/>', f'<sphere radius="{radius:.6g}"/>')]
    length = float(np.linalg.norm(b - a))
    if length > 1e-9:
        mid = (a + b) / 2.0
        parts.append((f'<origin xyz="{_f(mid)}" rpy="{_f(_rpy_z_to(b - a))}"/>',
                      f'<cylinder radius="{radius:.6g}" length="{length:.6g}"/>'))
        parts.append((f'<origin xyz="{_f(b)}" rpy="0 0 0"/>', f'<sphere radius="{radius:.6g}"/>'))
    return parts


def _inertial(mass: float, com, ixx: float, iyy: float, izz: float, indent: str) -> str:
    return (f'{indent}<inertial>  <!-- estimate -->\n'
            f'{indent}  <origin xyz="{_f(com)}" rpy="0 0 0"/>\n'
            f'{indent}  <mass value="{mass:.6g}"/>\n'
            f'{indent}  <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>\n'
            f'{indent}</inertial>\n')


def _link(name: str, shapes: list[tuple[str, str]], color: str, mass: float, com, inertia, *,
          visual_only: list[tuple[str, str]] | None = None) -> str:
    out = [f'  <link name="{name}">\n', _inertial(mass, com, *inertia, "    ")]
    for origin, geom in shapes + (visual_only or []):
        out.append(f'    <visual>\n      {origin}\n      <geometry>{geom}</geometry>\n'
                   f'      <material name="{color}"/>\n    </visual>\n')
    for origin, geom in shapes:
        out.append(f'    <collision>\n      {origin}\n      <geometry>{geom}</geometry>\n    </collision>\n')
    out.append("  </link>\n")
    return "".join(out)


def _joint(name: str, kind: str, parent: str, child: str, xyz, rpy, *, axis=None, limit=None,
           mimic: str | None = None) -> str:
    out = [f'  <joint name="{name}" type="{kind}">\n',
           f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n',
           f'    <origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/>\n']
    if axis is not None:
        out.append(f'    <axis xyz="{_f(axis)}"/>\n')
    if limit is not None:
        lo, hi, vel, effort = limit
        out.append(f'    <limit lower="{lo:.6g}" upper="{hi:.6g}" velocity="{vel:.6g}" effort="{effort:.6g}"/>\n')
    if mimic is not None:
        out.append(f'    <mimic joint="{mimic}" multiplier="1" offset="0"/>\n')
    out.append("  </joint>\n")
    return "".join(out)


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    side = mass * (3.0 * radius**2 + length**2) / 12.0
    return (side, side, 0.5 * mass * radius**2)


def _box_inertia(mass: float, size) -> tuple[float, float, float]:
    x, y, z = size
    return (mass * (y * y + z * z) / 12.0, mass * (x * x + z * z) / 12.0, mass * (x * x + y * y) / 12.0)


def _arm(side: str) -> str:
    joints = list(ARM_JOINTS_R)
    if side == "l":
        axis, _, _, lo, hi, vel = joints[0]
        joints[0] = (axis, JOINT1_L[0], JOINT1_L[1], lo, hi, vel)
    out = []
    parent = "yumi_body"
    for i, (axis, xyz, rpy, lo, hi, vel) in enumerate(joints):
        link = f"yumi_link_{i + 1}_{side}"
        out.append(_joint(f"yumi_joint_{axis}_{side}", "revolute", parent, link, xyz, rpy,
                          axis=(0, 0, 1), limit=(lo, hi, vel, EFFORT_NM[i])))
        radius = LINK_RADIUS_M[i]
        if i + 1 < len(joints):
            end = joints[i + 1][1]
        else:
            end = (0.0, 0.0, GRIPPER_BASE_XYZ[2])  # the flange
        # Collision capsule from this joint to the next; the first link's capsule starts a
        # radius above its joint so that it does not sink into the torso.
        start = (0.0, 0.0, 0.0)
        shapes = _capsule(end, radius, start)
        length = float(np.linalg.norm(end))
        com = tuple(0.5 * np.asarray(end, float))
        inertia = _cylinder_inertia(LINK_MASS_KG[i], radius, max(length, radius))
        out.append(_link(link, shapes, ARM_GREY if i % 2 == 0 else JOINT_DARK,
                         LINK_MASS_KG[i], com, inertia))
        parent = link
    flange = f"yumi_link_7_{side}"
    base = f"gripper_{side}_base"
    out.append(_joint(f"yumi_link_7_{side}_joint", "fixed", flange, base, GRIPPER_BASE_XYZ, GRIPPER_BASE_RPY))
    body_center = (0.0, 0.0, 0.002 + GRIPPER_BODY_SIZE_M[2] / 2.0)
    body = [(f'<origin xyz="{_f(body_center)}" rpy="0 0 0"/>', f'<box size="{_f(GRIPPER_BODY_SIZE_M)}"/>')]
    out.append(_link(base, body, GRIPPER_DARK, 0.2, body_center, _box_inertia(0.2, GRIPPER_BODY_SIZE_M)))
    for k, suffix in enumerate(("", "_m")):
        name = f"gripper_{side}_joint{suffix}"
        finger = f"gripper_{side}_finger_{'r' if k == 0 else 'l'}"
        out.append(_joint(name, "prismatic", base, finger, FINGER_XYZ[k], FINGER_RPY[k], axis=(-1, 0, 0),
                          limit=(0.0, FINGER_TRAVEL_M, FINGER_VEL_M_S, FINGER_EFFORT_N),
                          mimic=f"gripper_{side}_joint" if k == 1 else None))
        pad = [(f'<origin xyz="{_f(FINGER_PAD_CENTER_M)}" rpy="0 0 0"/>', f'<box size="{_f(FINGER_PAD_SIZE_M)}"/>')]
        out.append(_link(finger, pad, JOINT_DARK, 0.01, FINGER_PAD_CENTER_M, _box_inertia(0.01, FINGER_PAD_SIZE_M)))
    tcp = f"yumi_tcp_{side}"
    out.append(_joint(f"yumi_tcp_{side}_joint", "fixed", flange, tcp, (0.0, 0.0, TCP_FROM_FLANGE_M), (0, 0, 0)))
    out.append(f'  <link name="{tcp}">  <!-- TCP between the fingertips (ABB tool data, orientation = flange) -->\n'
               + _TINY_INERTIAL + "  </link>\n")
    return "".join(out)


#: Torso (estimate): boxes in the yumi_body frame, (centre xyz, size xyz) [m].
BODY_BOXES_M = (
    ((-0.060, 0.0, 0.050), (0.30, 0.36, 0.10)),   # the wide foot with the controller
    ((-0.080, 0.0, 0.235), (0.22, 0.22, 0.27)),   # the chest, set back and narrower
    ((-0.035, 0.0, 0.385), (0.12, 0.10, 0.05)),   # the neck between the shoulders
)


def render() -> str:
    """The URDF text (deterministic)."""
    body = [(f'<origin xyz="{_f(c)}" rpy="0 0 0"/>', f'<box size="{_f(s)}"/>') for c, s in BODY_BOXES_M]
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- ABB YuMi IRB 14000 with servo grippers. GENERATED by urdf/generate_yumi_urdf.py: edit that.\n"
        "     Kinematics (origins, axes, position/velocity limits) are the published numbers\n"
        "     (shared/reference/yumi.md). Geometry is primitives sized to the real links; masses,\n"
        "     inertias and effort limits are ESTIMATES (not ABB data). -->\n",
        '<robot name="yumi">\n',
        *(f'  <material name="{n}"><color rgba="{c}"/></material>\n' for n, c in MATERIALS.items()),
        '  <link name="world"/>\n',
        _joint("yumi_base_link_joint", "fixed", "world", "yumi_base_link", (0, 0, 0), (0, 0, 0)),
        '  <link name="yumi_base_link">\n' + _TINY_INERTIAL + "  </link>\n",
        _joint("yumi_body_joint", "fixed", "yumi_base_link", "yumi_body", (0, 0, 0), (0, 0, 0)),
        _link("yumi_body", body, ARM_GREY, 15.0, (-0.05, 0.0, 0.15), (0.35, 0.3, 0.3)),
        _arm("l"),
        _arm("r"),
        "</robot>\n",
    ]
    return "".join(parts)


def main() -> int:
    URDF_PATH.write_text(render(), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
