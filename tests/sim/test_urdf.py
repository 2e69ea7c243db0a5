"""The YuMi URDF: published kinematics exactly, fingers, reach, no self-collision at home."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import numpy as np
import pybullet as pb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.plan import Arm
from tube_common.robot import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from yumi_sim.robot_config import load_robot_config, repo_root
from yumi_sim.urdf_check import check_yumi_urdf, parse_urdf, read_urdf

# The reference table (shared/reference/yumi.md), typed in independently of the generator.
# name (right arm) -> (origin xyz, origin rpy, lower, upper, velocity)
REFERENCE_R = {
    "yumi_joint_1_r": ((0.05355, -0.0725, 0.41492), (-0.9795, -0.5682, -2.3155), -2.94088, 2.94088, 3.14159),
    "yumi_joint_2_r": ((0.03, 0.0, 0.1), (1.5708, 0, 0), -2.50455, 0.75922, 3.14159),
    "yumi_joint_7_r": ((-0.03, 0.17283, 0.0), (-1.5708, 0, 0), -2.94088, 2.94088, 3.14159),
    "yumi_joint_3_r": ((-0.04188, 0.0, 0.07873), (1.5708, -1.5708, 0), -2.15548, 1.39626, 3.14159),
    "yumi_joint_4_r": ((0.0405, 0.16461, 0.0), (-1.5708, 0, 0), -5.06145, 5.06145, 6.98132),
    "yumi_joint_5_r": ((-0.027, 0, 0.10039), (1.5708, 0, 0), -1.53589, 2.40855, 6.98132),
    "yumi_joint_6_r": ((0.027, 0.029, 0.0), (-1.5708, 0, 0), -3.99680, 3.99680, 6.98132),
}
JOINT1_L = ((0.05355, 0.07250, 0.41492), (0.9781, -0.5716, 2.3180))


@pytest.fixture(scope="module")
def model():
    return read_urdf(load_robot_config().urdf_path)


@pytest.fixture(scope="module")
def bullet():
    cid = pb.connect(pb.DIRECT)
    rid = pb.loadURDF(str(load_robot_config().urdf_path), useFixedBase=True, physicsClientId=cid)
    yield cid, rid
    pb.disconnect(physicsClientId=cid)


def test_committed_urdf_equals_generator_output():
    gen = repo_root() / "urdf" / "generate_yumi_urdf.py"
    code = f"import runpy, sys; m = runpy.run_path({str(gen)!r}); sys.stdout.write(m['render']())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out == (repo_root() / "urdf" / "yumi.urdf").read_text(), "run python urdf/generate_yumi_urdf.py"


def test_structure_is_the_yumi(model):
    assert check_yumi_urdf(model) == []


def test_checker_reports_a_broken_urdf(model):
    text = (repo_root() / "urdf" / "yumi.urdf").read_text()
    broken = parse_urdf(text.replace('name="yumi_joint_4_l" type="revolute"', 'name="yumi_joint_4_l" type="continuous"'))
    assert any("yumi_joint_4_l" in p and "revolute" in p for p in check_yumi_urdf(broken))


@pytest.mark.parametrize("arm", list(Arm))
def test_arm_joints_have_the_published_origins_limits_and_velocities(model, arm):
    joints = model.arm_joints(arm)
    assert [j.name for j in joints] == list(ARM_JOINT_NAMES[arm])
    assert len(joints) == 7
    for j in joints:
        ref_xyz, ref_rpy, lo, hi, vel = REFERENCE_R[j.name[:-1] + "r"]
        if arm is Arm.LEFT and j.name == "yumi_joint_1_l":
            ref_xyz, ref_rpy = JOINT1_L
        assert j.kind == "revolute" and j.axis == (0.0, 0.0, 1.0)
        assert j.xyz == pytest.approx(ref_xyz, abs=1e-9)
        assert j.rpy == pytest.approx(ref_rpy, abs=1e-9)
        assert (j.lower, j.upper, j.velocity) == (lo, hi, vel)  # exactly


def test_fourteen_arm_joints_and_the_finger_travel(model):
    revolute = [j for j in model.joints.values() if j.kind == "revolute"]
    assert len(revolute) == 14
    for arm in Arm:
        drive, mimic = (model.joints[n] for n in FINGER_JOINT_NAMES[arm])
        for j in (drive, mimic):
            assert j.kind == "prismatic" and (j.lower, j.upper) == (0.0, 0.025)
            assert j.axis == (-1.0, 0.0, 0.0)
        assert mimic.mimic == drive.name
        assert drive.xyz == pytest.approx((0.0, -0.0065, 0.0837))
        assert mimic.xyz == pytest.approx((0.0, 0.0065, 0.0837))


def test_tcp_is_the_abb_tool_data_from_the_flange(model):
    for arm in Arm:
        j = model.joints[f"yumi_tcp_{arm.suffix}_joint"]
        assert j.parent == f"yumi_link_7_{arm.suffix}" and j.xyz == pytest.approx((0.0, 0.0, 0.1142))


def test_robot_yaml_placement_matches_the_urdf(model):
    rc = load_robot_config()
    j = model.joints["yumi_base_link_joint"]
    assert j.parent == "world" and j.xyz == pytest.approx(rc.base_xyz_world_m) and j.rpy == pytest.approx(rc.base_rpy_world_rad)


def test_loads_in_pybullet_with_the_limits(bullet):
    cid, rid = bullet
    info = {pb.getJointInfo(rid, j, physicsClientId=cid)[1].decode(): pb.getJointInfo(rid, j, physicsClientId=cid)
            for j in range(pb.getNumJoints(rid, physicsClientId=cid))}
    for arm in Arm:
        for name in ARM_JOINT_NAMES[arm]:
            _, lo, hi, vel = REFERENCE_R[name[:-1] + "r"][1:]
            assert info[name][2] == pb.JOINT_REVOLUTE
            assert (info[name][8], info[name][9], info[name][11]) == pytest.approx((lo, hi, vel), abs=1e-9)
        for name in FINGER_JOINT_NAMES[arm]:
            assert info[name][2] == pb.JOINT_PRISMATIC and (info[name][8], info[name][9]) == (0.0, 0.025)
    total_mass = sum(pb.getDynamicsInfo(rid, j, physicsClientId=cid)[0]
                     for j in range(-1, pb.getNumJoints(rid, physicsClientId=cid)))
    assert 20.0 < total_mass < 45.0  # 15 kg body + two arms; the real YuMi weighs 38 kg


def _link_index(cid, rid):
    return {pb.getJointInfo(rid, j, physicsClientId=cid)[12].decode(): j for j in range(pb.getNumJoints(rid, physicsClientId=cid))}


def _set_arm(cid, rid, arm, q):
    idx = {pb.getJointInfo(rid, j, physicsClientId=cid)[1].decode(): j for j in range(pb.getNumJoints(rid, physicsClientId=cid))}
    for name, v in zip(ARM_JOINT_NAMES[arm], q):
        pb.resetJointState(rid, idx[name], float(v), physicsClientId=cid)


LIMITS = [(v[2], v[3]) for v in REFERENCE_R.values()]
#: Reach bound of the TCP from the shoulder (joint 1 origin) [m]: sum of the link offsets + the tool
#: (0.803 m; sampling finds at most 0.78 m, the wrist at most 0.64 m: ABB states 559 mm reach).
REACH_BOUND_M = sum(math.dist((0, 0, 0), v[0]) for name, v in REFERENCE_R.items() if name != "yumi_joint_1_r") + 0.007 + 0.1142


@settings(max_examples=60, deadline=None, derandomize=True)
@given(arm=st.sampled_from(list(Arm)), u=st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7))
def test_forward_kinematics_is_finite_and_within_reach(bullet, arm, u):
    cid, rid = bullet
    q = [lo + ui * (hi - lo) for (lo, hi), ui in zip(LIMITS, u)]
    _set_arm(cid, rid, arm, q)
    links = _link_index(cid, rid)
    tcp = pb.getLinkState(rid, links[f"yumi_tcp_{arm.suffix}"], computeForwardKinematics=True, physicsClientId=cid)[4]
    shoulder = pb.getLinkState(rid, links[f"yumi_link_1_{arm.suffix}"], computeForwardKinematics=True, physicsClientId=cid)[4]
    assert all(math.isfinite(v) for v in tcp)
    assert math.dist(tcp, shoulder) <= REACH_BOUND_M + 1e-9


def test_home_is_free_of_self_collision_and_clear_of_the_workspace(bullet):
    cid, rid = bullet
    rc = load_robot_config()
    for arm in Arm:
        _set_arm(cid, rid, arm, rc.home_rad[arm])
    links = _link_index(cid, rid)
    names = {v: k for k, v in links.items()}
    names[-1] = "yumi_body"
    disabled = {frozenset(p) for p in rc.disabled_collision_pairs}
    parents = {j: pb.getJointInfo(rid, j, physicsClientId=cid)[16] for j in links.values()}
    shaped = [j for j in [-1, *links.values()] if pb.getCollisionShapeData(rid, j, physicsClientId=cid)]
    checked = 0
    for a, b in itertools.combinations(shaped, 2):
        if parents.get(b) == a or parents.get(a) == b or frozenset((names[a], names[b])) in disabled:
            continue
        checked += 1
        close = pb.getClosestPoints(rid, rid, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=cid)
        assert not close, f"{names[a]} touches {names[b]} at home"
    assert checked > 150
    (x0, _), _ = rc.workspace_x_world_m, rc.workspace_y_world_m
    for arm in Arm:
        tcp = pb.getLinkState(rid, links[f"yumi_tcp_{arm.suffix}"], computeForwardKinematics=True, physicsClientId=cid)[4]
        assert tcp[0] < x0 and tcp[2] > rc.table.top_z_world_m + 0.1  # in front of the body, above the table


def test_disabled_pairs_really_always_touch(bullet):
    """Every disabled pair is in contact over random configurations (else it must be checked)."""
    cid, rid = bullet
    rc = load_robot_config()
    links = _link_index(cid, rid)
    rng = np.random.default_rng(7)
    for _ in range(20):
        for arm in Arm:
            _set_arm(cid, rid, arm, [rng.uniform(lo, hi) for lo, hi in LIMITS])
        for a, b in rc.disabled_collision_pairs:
            if "finger" in a:
                continue  # the two fingers touch only when closed (they are at 0 here)
            assert pb.getClosestPoints(rid, rid, 0.0, linkIndexA=links[a], linkIndexB=links[b], physicsClientId=cid)
