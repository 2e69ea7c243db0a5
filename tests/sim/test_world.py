"""The pybullet world: tubes stand in their holes, arms hold, grasps, faults, ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.config import config_dir
from tube_common.errors import SceneError, StateError, TubeError
from tube_common.plan import Arm
from yumi_sim.robot_config import load_robot_config
from yumi_sim.scene import load_scene, parse_scene
from yumi_sim.world import JOINT_STATE_NAMES, SimWorld

from sim_kin import solve_tcp_down


@pytest.fixture(scope="module")
def default_scene():
    return load_scene(Path(__file__).resolve().parent / "data" / "world_scene.yaml")


@pytest.fixture
def world(default_scene):
    w = SimWorld(default_scene)
    yield w
    w.close()


def _axis(quat):
    return np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]


def _states(world):
    return {r["name"]: r["state"] for r in world.ground_truth()["racks"]}


@pytest.mark.parametrize("name", ["default", "separation", "clinical_5x6"])
def test_tubes_land_in_the_holes_of_the_grid_and_stay_upright_for_2_s(name):
    scene = load_scene(config_dir() / "scenes" / f"{name}.yaml")
    with SimWorld(scene) as world:
        assert len(world.tubes) == scene.n_tubes
        start = {tid: world.tube_pose_world(tid)[0] for tid in world.tubes}
        for rack in scene.racks:  # each tube stands on the floor of its hole
            T = rack.T_world_rack()
            for r, c, ch in rack.tubes():
                hole = T @ np.append(rack.rack_type.hole_center_in_rack(r, c), 1.0)
                bottom, quat = world.tube_pose_world(f"{rack.name}_{r}_{c}")
                assert np.linalg.norm(bottom - hole[:3]) < 0.001
                assert world.tubes[f"{rack.name}_{r}_{c}"].type_char == ch
        for _ in range(10):  # 2 s in 0.2 s slices
            world.step(50)
            for tid in world.tubes:
                bottom, quat = world.tube_pose_world(tid)
                assert _axis(quat)[2] > np.cos(np.radians(3.0)), tid  # upright within 3 deg
                assert np.linalg.norm(bottom - start[tid]) < 0.002, tid  # stays put within 2 mm
        assert world.sim_time_s == pytest.approx(2.0)
        for rack in scene.racks:
            assert _states(world)[rack.name] == rack.state


def test_ground_truth_yaml_is_a_scene_equal_to_the_input(world, default_scene):
    text = world.ground_truth_yaml()
    again = parse_scene(text, "ground truth")
    assert [r.state for r in again.racks] == [r.state for r in default_scene.racks]
    assert [r.goal for r in again.racks] == [r.goal for r in default_scene.racks]
    assert again.racks[0].xyz_world_m == pytest.approx(default_scene.racks[0].xyz_world_m)
    assert again.racks[0].rpy_world_rad == pytest.approx(default_scene.racks[0].rpy_world_rad)
    assert yaml.safe_load(text)["loose_tubes"] == []


def test_arms_start_at_home_and_hold_a_target(world):
    rc = load_robot_config()
    world.step(25)
    for arm in Arm:
        assert world.arm_q_rad(arm) == pytest.approx(rc.home_rad[arm], abs=1e-3)
    target = np.array(rc.home_rad[Arm.LEFT]) + np.array([0.2, 0.1, -0.1, 0.1, 0.2, -0.1, 0.3])
    world.set_arm_target_rad(Arm.LEFT, target)
    world.step(250)
    assert world.arm_q_rad(Arm.LEFT) == pytest.approx(target, abs=2e-3)
    assert np.all(np.abs(world.arm_dq_rad_s(Arm.LEFT)) < 0.01)
    assert world.arm_q_rad(Arm.RIGHT) == pytest.approx(rc.home_rad[Arm.RIGHT], abs=1e-3)
    torque = world.arm_torque_nm(Arm.LEFT)
    assert torque.shape == (7,) and np.any(np.abs(torque) > 0.1)  # gravity is being held
    q, dq, tau = world.joint_state()
    assert q.shape == dq.shape == tau.shape == (len(JOINT_STATE_NAMES),) == (18,)


def test_targets_are_clipped_to_the_limits_and_bad_input_raises(world):
    world.set_arm_target_rad(Arm.RIGHT, [10.0, 0, 0, 0, 0, 0, 0])
    assert world.arm_target_rad(Arm.RIGHT)[0] == pytest.approx(2.94088)
    with pytest.raises(TubeError, match="7 finite"):
        world.set_arm_target_rad(Arm.RIGHT, [0.0] * 6)
    with pytest.raises(TubeError, match="7 finite"):
        world.set_arm_target_rad(Arm.RIGHT, [float("nan")] * 7)


def test_fingers_move_to_the_commanded_opening(world):
    world.command_fingers(Arm.LEFT, 0.01, 10.0)
    world.step(250)
    assert world.finger_opening_m(Arm.LEFT) == pytest.approx(0.01, abs=5e-4)
    assert world.finger_contact_force_n(Arm.LEFT) == 0.0  # touching nothing
    world.command_fingers(Arm.LEFT, 1.0, 10.0)  # clipped to 50 mm
    world.step(500)
    assert world.finger_opening_m(Arm.LEFT) == pytest.approx(0.05, abs=5e-4)


def _move(world, arm, target, seconds, settle=50):
    q0 = world.arm_target_rad(arm)
    n = int(seconds / world.time_step_s)
    for k in range(1, n + 1):
        s = k / n
        world.set_arm_target_rad(arm, q0 + (np.asarray(target) - q0) * (s * s * (3 - 2 * s)))
        world.step()
    world.step(settle)


def _move_linear(world, arm, to_xyz, seconds, n_waypoints=15):
    """Move the TCP (pointing down) along a straight line to ``to_xyz``, as along a hole axis."""
    start = world.tcp_pose_world(arm)[0]
    q = world.arm_q_rad(arm)
    path = []
    for k in range(1, n_waypoints + 1):
        q = solve_tcp_down(world, arm, start + (np.asarray(to_xyz) - start) * k / n_waypoints, seed_rad=q)
        assert q is not None
        path.append(q)
    for q in path:
        _move(world, arm, q, seconds / n_waypoints, settle=0)
    world.step(50)


def _pick(world, arm, tube_id, lift_m=0.15):
    """Open, go above the tube, descend along its axis, close; returns (above, grasp) TCP points."""
    bottom, _ = world.tube_pose_world(tube_id)
    tt = world.tubes[tube_id].tube_type
    grasp = bottom + [0.0, 0.0, tt.height_m - tt.grasp_below_top_m]
    seed = [0.5, -1.0, -1.5, 0.3, 0.5, 1.0, 0.0] if arm is Arm.RIGHT else [-0.5, -1.0, 1.5, 0.3, -0.5, 1.0, 0.0]
    q_above = solve_tcp_down(world, arm, grasp + [0, 0, lift_m], seed_rad=seed)
    assert q_above is not None
    world.command_fingers(arm, 0.03, 15.0)
    _move(world, arm, q_above, 2.0)
    _move_linear(world, arm, grasp, 1.0)
    world.command_fingers(arm, 0.0, 15.0)
    world.step(150)
    return grasp + [0, 0, lift_m], grasp


def test_pick_lift_and_place_back(world):
    arm, tid = Arm.RIGHT, "main_2_6"
    before = _states(world)["main"]
    above, at = _pick(world, arm, tid)
    assert world.held_tube(arm) == tid
    assert world.finger_contact_force_n(arm) == pytest.approx(15.0)
    tt = world.tubes[tid].tube_type
    assert world.finger_opening_m(arm) == pytest.approx(tt.cap_diameter_m, abs=1.5e-3)
    _move_linear(world, arm, above, 1.0)
    bottom, quat = world.tube_pose_world(tid)
    assert bottom[2] > 0.14 and _axis(quat)[2] > 0.999  # lifted 15 cm, still upright
    gt = world.ground_truth()
    assert gt["racks"][0]["state"][2][6] == "."
    assert gt["loose_tubes"] == [{"id": tid, "type": "1", "xyz": pytest.approx(list(bottom), abs=1e-3), "held_by": "right"}]
    _move_linear(world, arm, at, 1.0)
    world.command_fingers(arm, 0.03, 15.0)
    world.step(100)
    assert world.held_tube(arm) is None
    _move_linear(world, arm, above, 1.0)
    assert _states(world)["main"] == before
    assert world.ground_truth()["loose_tubes"] == []


def test_slip_fault_drops_the_tube(world):
    arm, tid = Arm.RIGHT, "main_2_6"
    above, _ = _pick(world, arm, tid)
    _move_linear(world, arm, above, 1.0)
    # carry it sideways over the table beside the rack, then let it slip
    _move_linear(world, arm, np.asarray(above) + [0.0, -0.15, -0.08], 1.5)
    assert world.release_grasp(arm) == tid
    assert world.held_tube(arm) is None and world.release_grasp(arm) is None
    world.step(150)
    assert world.finger_opening_m(arm) < 0.005  # the fingers close on nothing: what the gripper reports
    world.step(400)
    gt = world.ground_truth()
    loose = [t for t in gt["loose_tubes"] if t["id"] == tid]
    assert loose and loose[0]["held_by"] is None and loose[0]["xyz"][2] < 0.02  # on the table
    assert gt["racks"][0]["state"][2][6] == "."


def test_rack_shift_moves_the_rack_and_its_tubes(world, default_scene):
    xyz, rpy = world.rack_pose_world("main")
    before = {tid: world.tube_pose_world(tid)[0] for tid in world.tubes}
    world.set_rack_pose_world("main", [xyz[0] + 0.02, xyz[1] - 0.01, xyz[2]], [rpy[0], rpy[1], rpy[2] + 0.05])
    world.step(250)
    assert world.rack_pose_world("main")[0] == pytest.approx((xyz[0] + 0.02, xyz[1] - 0.01, xyz[2]))
    moved = [np.linalg.norm(world.tube_pose_world(t)[0] - before[t]) for t in world.tubes]
    assert min(moved) > 0.01
    gt = world.ground_truth()
    assert gt["racks"][0]["state"] == default_scene.racks[0].state  # every tube still in its hole
    assert gt["racks"][0]["pose"]["rpy"][2] == pytest.approx(rpy[2] + 0.05, abs=1e-6)
    with pytest.raises(TubeError, match="no rack"):
        world.rack_pose_world("nope")


def test_two_worlds_are_independent_and_close_is_final(default_scene):
    a, b = SimWorld(default_scene), SimWorld(default_scene)
    try:
        assert a.client != b.client
        a.set_arm_target_rad(Arm.LEFT, np.zeros(7))
        a.step(100)
        b.step(100)
        assert not np.allclose(a.arm_q_rad(Arm.LEFT), b.arm_q_rad(Arm.LEFT), atol=0.05)
    finally:
        a.close()
        b.close()
    a.close()  # idempotent
    with pytest.raises(StateError):
        a.step()


def test_tcp_pose_is_the_tcp_link(world):
    xyz, quat = world.tcp_pose_world(Arm.LEFT)
    assert xyz.shape == (3,) and quat.shape == (4,)
    assert xyz[1] > 0.1  # the left arm is on the robot's left (+y)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(
    yaw=st.floats(-np.pi, np.pi),
    dx=st.floats(-0.04, 0.04),
    dy=st.floats(-0.15, 0.15),
    cells=st.lists(st.sampled_from(".123"), min_size=50, max_size=50),
)
def test_ground_truth_reads_back_any_grid_at_any_pose(yaw, dx, dy, cells):
    rows = ["".join(cells[r * 10:(r + 1) * 10]) for r in range(5)]
    if all(set(r) == {"."} for r in rows):
        rows[0] = "1" + rows[0][1:]
    text = f"""
racks:
  - name: r
    rack_type: rack_5x10
    pose: {{xyz: [{0.40 + dx}, {dy}, 0.0], rpy: [0.0, 0.0, {yaw}]}}
    state: [{", ".join(repr(r) for r in rows)}]
tube_types: {{"1": blue_cap_16x100, "2": red_cap_13x75, "3": purple_cap_15x90}}
"""
    try:
        scene = parse_scene(text, "random")
    except SceneError:
        return  # this pose leaves the workspace: refused, nothing to build
    with SimWorld(scene) as world:
        world.step(25)
        assert world.ground_truth()["racks"][0]["state"] == tuple(rows)


def _watched(world, every=25):
    """Make ``world.step`` sample the tube watch every ``every`` ticks, as the tube_watch component does."""
    plain, count = world.step, [0]

    def step(n=1):
        for _ in range(int(n)):
            plain(1)
            count[0] += 1
            if count[0] % every == 0:
                world.watch_tubes("the test's motion")

    world.step = step
    world.watch_tubes()  # the starting picture


def test_the_tube_watch_sees_nothing_in_a_clean_pick_and_place(world):
    _watched(world)
    arm, tid = Arm.RIGHT, "main_2_6"
    above, at = _pick(world, arm, tid)
    _move_linear(world, arm, above, 1.0)
    _move_linear(world, arm, at, 1.0)
    world.command_fingers(arm, 0.03, 15.0)
    world.step(100)
    _move_linear(world, arm, above, 1.0)
    assert world.tube_events == () and world.ground_truth()["tube_events"] == []


def test_the_tube_watch_reports_a_slipped_tube_and_where_it_came_from(world):
    arm, tid = Arm.RIGHT, "main_2_6"
    above, _ = _pick(world, arm, tid)
    _watched(world)
    _move_linear(world, arm, above, 1.0)
    _move_linear(world, arm, np.asarray(above) + [0.0, -0.15, -0.08], 1.5)
    assert world.tube_events == ()
    world.release_grasp(arm)
    world.step(400)
    (event,) = world.tube_events
    assert (event.tube_id, event.type_char, event.came_from, event.during) == (tid, "1", "the right gripper", "the test's motion")
    assert event.xyz_world_m[2] < 0.3 and "came out of the right gripper without being held" in event.message()
    assert world.ground_truth()["tube_events"] == [event.to_dict()]


def test_the_tube_watch_names_the_link_that_knocks_a_tube_over(world):
    # the closed fingers swept sideways along row 2 at cap height, from main_2_6 past main_2_9
    arm, tid = Arm.RIGHT, "main_2_9"
    bottom, _ = world.tube_pose_world("main_2_6")
    tt = world.tubes["main_2_6"].tube_type
    cap = bottom + [0.0, 0.0, tt.height_m - 0.01]
    seed = [0.5, -1.0, -1.5, 0.3, 0.5, 1.0, 0.0]
    start = cap + [0.0, 0.04, 0.0]
    q = solve_tcp_down(world, arm, start + [0, 0, 0.1], seed_rad=seed)
    assert q is not None
    world.command_fingers(arm, 0.0, 15.0)
    _move(world, arm, q, 2.0)
    _move_linear(world, arm, start, 1.0)
    _watched(world)
    _move_linear(world, arm, cap + [0.0, -0.06, 0.0], 0.6)
    world.step(500)
    events = {e.tube_id: e for e in world.tube_events if e.kind == "out"}
    assert tid in events, [e.message() for e in world.tube_events]
    e = events[tid]
    assert e.came_from == "main[2,9]" and e.tilt_deg > 15 and e.during == "the test's motion"
    assert (e.touched_by or "").startswith("gripper_r_finger"), e.message()
    assert 0.0 <= e.touched_ago_s < 1.0
    assert world.ground_truth()["racks"][0]["state"][2][9] == "."


def test_the_tube_watch_reports_a_tube_leaning_in_its_hole_once(world):
    world.watch_tubes()
    tid = "main_2_6"
    pos, _ = pb.getBasePositionAndOrientation(world.tubes[tid].body_id, physicsClientId=world.client)
    lean = pb.getQuaternionFromEuler([0.12, 0.0, 0.0])  # about 7 deg: resting on something, as on a neighbour's cap
    pb.resetBasePositionAndOrientation(world.tubes[tid].body_id, pos, lean, physicsClientId=world.client)
    (event,) = world.watch_tubes("leaning")
    assert (event.kind, event.tube_id, event.came_from) == ("lean", tid, "main[2,6]")
    assert event.tilt_deg == pytest.approx(6.9, abs=0.2) and "leans 7 deg in main[2,6]" in event.message()
    assert world.watch_tubes() == ()  # still leaning: reported once


def _awake_tubes(world):
    """Tubes bullet simulates: a sleeping body's velocity is exactly zero."""
    return sorted(tid for tid, t in world.tubes.items()
                  if any(v != 0.0 for v in sum(pb.getBaseVelocity(t.body_id, physicsClientId=world.client), ())))


@pytest.mark.parametrize("threshold_m,wakes", [(0.02, True), (0.005, False)], ids=["0.02-as-configured", "0.005"])
def test_the_contact_threshold_decides_whether_an_arm_beside_a_full_rack_wakes_its_tubes(threshold_m, wakes):
    """The right TCP 13 cm above the rack's floor, 12 cm beside it, touching nothing.

    Bullet widens every broadphase box by the contact breaking threshold. At the configured 2 cm
    (bullet's default) the tubes' boxes overlap across the rack walls, the rack's tubes form one
    island, and the arm's boxes near it join that island and keep every tube awake (4-5x the cost
    of a tick, bench/physics_step.py). At 5 mm they stay asleep; config/sim.yaml says why 2 cm is
    kept all the same.
    """
    import dataclasses

    from yumi_sim.sim_config import load_sim_config

    cfg = dataclasses.replace(load_sim_config(), contact_breaking_threshold_m=threshold_m)
    scene = load_scene(config_dir() / "scenes" / "buffer.yaml")
    world = SimWorld(scene, config=cfg)
    try:
        world.step(250)
        assert len(world.tubes) == 24 and _awake_tubes(world) == []
        before = _states(world)
        rack = world.T_world_rack(scene.racks[0].name)
        target = rack[:3, 3] + [0.0, 0.12, 0.13]
        q_low = solve_tcp_down(world, Arm.RIGHT, target)
        q_high = solve_tcp_down(world, Arm.RIGHT, target + [0.0, 0.0, 0.15], seed_rad=q_low)
        assert q_low is not None and q_high is not None
        _move(world, Arm.RIGHT, q_high, 2.0, settle=100)  # over the rack's side, then straight down
        _move(world, Arm.RIGHT, q_low, 1.0)
        world.step(1000)
        assert np.linalg.norm(world.tcp_pose_world(Arm.RIGHT)[0] - target) < 2e-3
        assert pb.getContactPoints(bodyA=world.robot_id, physicsClientId=world.client) == ()
        awake = _awake_tubes(world)
        assert (len(awake) == 24) if wakes else (awake == []), awake
        assert _states(world) == before
    finally:
        world.close()
