"""Tubes outside the holes (issue 7): lying on the table, lying across a rack top, other objects,
and no false positives with tubes standing in the racks. Scans come from the simulated PhoXi."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_exec.conversions import observation_from_state_yaml
from tube_vision.classifier import load_classifier
from tube_vision.geometry import make_transform, pose_error, transform_points, wrap_angle
from tube_vision.loose import LooseDetection, find_loose_objects
from tube_vision.rack_detect import detect_racks
from tube_vision.recognise import recognise
from tube_vision.synthetic import BoxPlacement, LooseTubePlacement, SyntheticCell, lying_tube_pose
from yumi_sim.phoxi import PhoxiSim

from conftest import placement

# columns 3..6 empty: room for a tube lying across the rack top
OPEN_MIDDLE = ("111....222", "1.2....3.3", "333....111", "2.1....2.2", "111....333")


@pytest.fixture(scope="module")
def model(vision_cfg):
    return load_classifier(vision_cfg.model_path, vision_cfg)


def _scan(cfg, sensor, racks, loose=(), boxes=(), seed=0):
    with SyntheticCell(racks, dict(cfg.tube_types), loose_tubes=loose, boxes=boxes) as cell:
        return PhoxiSim(cell, sensor).acquire(np.random.default_rng(seed))


def _lying(cfg, ch, bottom_xy, yaw, support_z=0.0):
    t = cfg.tube_types[ch]
    return LooseTubePlacement(ch, lying_tube_pose(bottom_xy, yaw, t.diameter_m / 2.0, support_z))


def _centre(cfg, lt):
    T = lt.T_world_tube
    return T[:3, 3] + T[:3, 2] * cfg.tube_types[lt.type_char].height_m / 2.0


def _check(cfg, found, truth):
    """found: a LooseTube; truth: the LooseTubePlacement."""
    centre = _centre(cfg, truth)
    assert np.linalg.norm(np.asarray(found.xyz_world_m) - centre) < 0.01, (found, centre)
    axis = truth.T_world_tube[:3, 2]
    yaw_true = math.atan2(axis[1], axis[0])
    if found.cap_end_known:
        assert abs(wrap_angle(found.yaw_rad - yaw_true)) < math.radians(3.0), found
    else:
        assert abs(wrap_angle(2.0 * (found.yaw_rad - yaw_true))) < math.radians(6.0), found
    assert abs(found.length_m - cfg.tube_types[truth.type_char].height_m) < 0.006, found
    assert found.type_char == truth.type_char


def test_a_tube_lying_on_the_table_beside_the_rack_is_found_and_reported(vision_cfg, sensor_cfg, model):
    rack = placement(vision_cfg)
    tube = _lying(vision_cfg, "1", (0.30, 0.15), 0.3)
    rec = recognise(*_fields(_scan(vision_cfg, sensor_cfg, [rack], [tube], seed=51)), vision_cfg, model)
    assert rec.ok, rec.reason
    assert len(rec.loose_tubes) == 1 and not rec.unexpected_objects, rec.reason
    (found,) = rec.loose_tubes
    _check(vision_cfg, found, tube)
    assert found.on == "table" and found.cap_end_known
    assert "1 tube(s) outside the holes" in rec.reason and "on the table" in rec.reason
    # the racks' answers are those of the same scan without the lying tube
    plain = recognise(*_fields(_scan(vision_cfg, sensor_cfg, [rack], seed=51)), vision_cfg, model)
    assert plain.ok and not plain.loose_tubes and plain.reason == ""
    assert rec.racks[0].rows == plain.racks[0].rows
    dt, dr = pose_error(rec.racks[0].T_world_rack, plain.racks[0].T_world_rack)
    assert dt < 0.0005 and dr < math.radians(0.2)
    # the state YAML carries them at the top level, and the executive counts them
    doc = yaml.safe_load(rec.to_state_yaml())
    assert len(doc["loose_tubes"]) == 1
    entry = doc["loose_tubes"][0]
    assert entry["type"] == "1" and entry["on"] == "table" and len(entry["xyz"]) == 3
    assert abs(entry["length_m"] - 0.1) < 0.006 and isinstance(entry["yaw_rad"], float)
    obs = observation_from_state_yaml(True, rec.reason, rec.to_state_yaml())
    assert obs.ok and obs.loose_tubes == 1 and obs.racks["main"] == rec.racks[0].rows
    assert yaml.safe_load(plain.to_state_yaml())["loose_tubes"] == []


def _fields(scan):
    return scan.points_sensor, scan.T_world_sensor


def test_a_tube_lying_across_the_rack_top_is_found(vision_cfg, sensor_cfg, model):
    rack = placement(vision_cfg, rows=OPEN_MIDDLE)
    top = rack.rack_type.height_m
    tube = _lying(vision_cfg, "2", (0.39, 0.035), -math.pi / 2.0 - 0.2, support_z=top)
    rec = recognise(*_fields(_scan(vision_cfg, sensor_cfg, [rack], [tube], seed=52)), vision_cfg, model)
    assert rec.ok, rec.reason
    assert len(rec.loose_tubes) == 1 and not rec.unexpected_objects, rec.reason
    (found,) = rec.loose_tubes
    _check(vision_cfg, found, tube)
    assert found.on == "main" and "on rack main" in rec.reason
    # holes under it are not claimed to hold a tube
    truth_rows = rack.rows
    for r, row in enumerate(rec.racks[0].rows):
        for c, ch in enumerate(row):
            assert ch in ("?", truth_rows[r][c]), (r, c, rec.racks[0].rows)


@pytest.mark.parametrize("ch,bottom_xy,yaw,seed", [
    ("2", (0.52, -0.17), 2.4, 53),
    ("3", (0.25, -0.12), -0.9, 54),
])
def test_each_type_lying_anywhere_in_the_workspace(vision_cfg, sensor_cfg, ch, bottom_xy, yaw, seed):
    rack = placement(vision_cfg, (0.42, 0.02), -80.0)
    tube = _lying(vision_cfg, ch, bottom_xy, yaw)
    scan = _scan(vision_cfg, sensor_cfg, [rack], [tube], seed=seed)
    det = detect_racks(transform_points(scan.T_world_sensor, scan.points_sensor), vision_cfg)
    assert det.ok, det.reason
    found = find_loose_objects(det.points_world, det.table_z_world_m, [(f.rack_type, f.T_world_rack) for f in det.racks], vision_cfg)
    assert len(found.tubes) == 1 and not found.unexpected, found
    _check(vision_cfg, found.tubes[0], tube)


def test_something_neither_rack_nor_tube_is_reported_as_unexpected(vision_cfg, sensor_cfg, model):
    rack = placement(vision_cfg)
    box = BoxPlacement((0.28, -0.22), (0.05, 0.035, 0.03), 0.4)
    rec = recognise(*_fields(_scan(vision_cfg, sensor_cfg, [rack], boxes=[box], seed=55)), vision_cfg, model)
    assert rec.ok, rec.reason
    assert not rec.loose_tubes
    (obj,) = rec.unexpected_objects
    assert np.hypot(obj.center_xyz_world_m[0] - 0.28, obj.center_xyz_world_m[1] + 0.22) < 0.01
    assert abs(obj.size_m[0] - 0.05) < 0.006 and abs(obj.size_m[1] - 0.035) < 0.006 and abs(obj.size_m[2] - 0.03) < 0.004
    assert rec.reason.startswith("1 unexpected object(s), neither rack nor tube: ")
    assert rec.reason.endswith(" x 30 mm at (0.280, -0.220) m")
    doc = yaml.safe_load(rec.to_state_yaml())
    assert doc["loose_tubes"] == []
    (entry,) = doc["unexpected_objects"]
    assert entry["on"] == "table" and entry["hole"] is None and entry["what"] == obj.describe()
    # the executive sees it (and stops before anything moves, tests/arrange)
    obs = observation_from_state_yaml(True, rec.reason, rec.to_state_yaml())
    assert obs.ok and obs.unexpected_objects == (obj.describe(),)


def test_no_false_positives_with_tubes_standing_in_the_racks(vision_cfg, sensor_cfg):
    """10 seeded scans, 15 racks of random fill and pose (every other scan two racks side by side)."""
    rng = np.random.default_rng(2026)
    chars = sorted(vision_cfg.tube_types)

    def rows_of(rt):
        fill = rng.uniform(0.2, 1.0)
        return tuple("".join(str(rng.choice(chars)) if rng.random() < fill else "." for _ in range(rt.cols)) for _ in range(rt.rows))

    big, small = vision_cfg.rack.rack_types[0], vision_cfg.rack.rack_types[-1]
    for k in range(10):
        if k % 2 == 0:
            xy = (0.40 + rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08))
            racks = [placement(vision_cfg, xy, -90.0 + rng.uniform(-30.0, 30.0), rows_of(big))]
        else:
            dx, dy, yaw = rng.uniform(-0.002, 0.002), rng.uniform(-0.05, 0.05), -90.0 + rng.uniform(-2.0, 2.0)
            racks = [placement(vision_cfg, (0.345 + dx, dy), yaw, rows_of(big), name="source"),
                     placement(vision_cfg, (0.455 + dx, dy), yaw, rows_of(small), name="target", rack_type=small)]
        scan = _scan(vision_cfg, sensor_cfg, racks, seed=100 + k)
        det = detect_racks(transform_points(scan.T_world_sensor, scan.points_sensor), vision_cfg)
        assert det.ok and len(det.racks) == len(racks), det.reason
        found = find_loose_objects(det.points_world, det.table_z_world_m, [(f.rack_type, f.T_world_rack) for f in det.racks], vision_cfg)
        assert found.tubes == () and found.unexpected == (), (k, [r.rows for r in racks], found)


def test_empty_input_finds_nothing(vision_cfg):
    assert find_loose_objects(np.zeros((0, 3)), 0.0, [], vision_cfg) == LooseDetection()


def _cylinder_points(rng, tube, bottom_xy, yaw, sensor_dir=np.array([0.0, 0.0, 1.0])):
    """Points on the upper half of a lying tube: dense on the cap, sparse (6 %) on the body."""
    pts = []
    for z0, z1, r, density in ((0.0, tube.height_m - tube.cap_height_m, tube.diameter_m / 2.0, 0.08),
                               (tube.height_m - tube.cap_height_m, tube.height_m, tube.cap_diameter_m / 2.0, 1.5)):
        n = int(density * (z1 - z0) * math.pi * r * 1e6)
        s = rng.uniform(z0, z1, n)
        phi = rng.uniform(-math.pi / 2.0, math.pi / 2.0, n)  # the half facing up
        pts.append(np.stack([r * np.sin(phi), s, r * np.cos(phi)], axis=1))
    local = np.concatenate(pts)  # x across, y along the axis (bottom at 0), z up from the axis
    c, si = math.cos(yaw), math.sin(yaw)
    R = np.array([[-si, c, 0.0], [c, si, 0.0], [0.0, 0.0, 1.0]])  # local y -> (cos yaw, sin yaw)
    world = local @ R.T
    world += np.array([bottom_xy[0], bottom_xy[1], tube.diameter_m / 2.0])
    return world + rng.normal(0.0, 0.0003, world.shape)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(ch=st.sampled_from(["1", "2", "3"]), x=st.floats(0.2, 0.6), y=st.floats(-0.3, 0.3), yaw=st.floats(-math.pi, math.pi),
       seed=st.integers(0, 2**31 - 1))
def test_property_size_pose_and_type_of_an_ideal_lying_tube(vision_cfg, ch, x, y, yaw, seed):
    rng = np.random.default_rng(seed)
    tube = vision_cfg.tube_types[ch]
    pts = _cylinder_points(rng, tube, (x, y), yaw)
    stray = rng.uniform([0.12, -0.45, 0.005], [0.75, 0.45, 0.12], (30, 3))  # isolated stray points are noise
    found = find_loose_objects(np.concatenate([pts, stray]), 0.0, [], vision_cfg)
    assert len(found.tubes) == 1 and not found.unexpected, found
    t = found.tubes[0]
    centre = np.array([x + math.cos(yaw) * tube.height_m / 2.0, y + math.sin(yaw) * tube.height_m / 2.0])
    assert np.linalg.norm(np.asarray(t.xyz_world_m[:2]) - centre) < 0.003
    assert abs(t.length_m - tube.height_m) < 0.003
    assert t.cap_end_known and abs(wrap_angle(t.yaw_rad - yaw)) < math.radians(2.0)
    assert t.type_char == ch and t.on == "table"


def test_a_cluster_too_long_for_any_tube_is_unexpected(vision_cfg):
    rng = np.random.default_rng(3)
    tube = vision_cfg.tube_types["1"]
    a = _cylinder_points(rng, tube, (0.3, 0.0), 0.0)
    b = _cylinder_points(rng, tube, (0.3 + tube.height_m, 0.0), 0.0)  # two tubes end to end: 200 mm
    found = find_loose_objects(np.concatenate([a, b]), 0.0, [], vision_cfg)
    assert not found.tubes and len(found.unexpected) == 1
    assert abs(found.unexpected[0].size_m[0] - 2 * tube.height_m) < 0.005


def test_a_tube_knocked_over_in_the_simulator_matches_its_ground_truth(vision_cfg, sensor_cfg, model):
    """The full simulator: a tube leaves its hole, falls on the table and settles under physics."""
    import pybullet as pb

    from tube_vision.geometry import quaternion_from_matrix
    from yumi_sim.scene import default_scene_path, load_scene
    from yumi_sim.world import SimWorld

    with SimWorld(load_scene(default_scene_path())) as world:
        tid = sorted(world.tubes)[0]
        tube = world.tubes[tid]
        T = make_transform((0.30, 0.16, tube.tube_type.diameter_m / 2.0 + 0.001), (0.0, 0.0, 0.4))
        T = T @ make_transform((0.0, 0.0, 0.0), (0.0, math.pi / 2.0, 0.0))
        body_centre = T[:3, 3] + T[:3, 2] * tube.body_height_m / 2.0
        pb.resetBasePositionAndOrientation(tube.body_id, body_centre.tolist(), quaternion_from_matrix(T), physicsClientId=world.client)
        world.step(250)
        truth = world.ground_truth()
        scan = PhoxiSim(world, sensor_cfg).acquire(np.random.default_rng(56))
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.ok, rec.reason
    assert len(rec.loose_tubes) == len(truth["loose_tubes"]) == 1
    (found,), (gt,) = rec.loose_tubes, truth["loose_tubes"]
    assert found.type_char == gt["type"] and found.cap_end_known
    assert np.linalg.norm(np.asarray(found.bottom_xyz_world_m) - np.asarray(gt["xyz"])) < 0.01
    # the racks' contents are the truth's, with the hole it left empty (or unknown)
    for r, row in enumerate(rec.racks[0].rows):
        for c, ch in enumerate(row):
            assert ch in ("?", truth["racks"][0]["state"][r][c])


def test_a_tube_standing_on_the_table_is_a_loose_tube_upright(vision_cfg, sensor_cfg):
    rack = placement(vision_cfg)
    tube = LooseTubePlacement("3", make_transform((0.27, -0.2, 0.0)))
    scan = _scan(vision_cfg, sensor_cfg, [rack], [tube], seed=57)
    det = detect_racks(transform_points(scan.T_world_sensor, scan.points_sensor), vision_cfg)
    assert det.ok, det.reason
    found = find_loose_objects(det.points_world, det.table_z_world_m, [(f.rack_type, f.T_world_rack) for f in det.racks], vision_cfg)
    assert len(found.tubes) == 1 and not found.unexpected, found
    (t,) = found.tubes
    assert t.upright and t.type_char == "3" and t.on == "table"
    assert np.hypot(t.xyz_world_m[0] - 0.27, t.xyz_world_m[1] + 0.2) < 0.01
    assert np.linalg.norm(np.asarray(t.bottom_xyz_world_m) - [0.27, -0.2, 0.0]) < 0.01
    assert "type 3 upright" in t.describe() and t.to_dict()["upright"] is True


def test_a_tube_sticking_out_of_its_hole_is_unexpected_over_that_hole(vision_cfg, sensor_cfg, model):
    rack = placement(vision_cfg, rows=OPEN_MIDDLE)
    rt = rack.rack_type
    hx, hy, hz = rt.hole_center_in_rack(2, 4)
    raised = LooseTubePlacement("1", rack.T_world_rack @ make_transform((hx, hy, hz + 0.012)))
    rec = recognise(*_fields(_scan(vision_cfg, sensor_cfg, [rack], [raised], seed=58)), vision_cfg, model)
    assert rec.ok, rec.reason
    assert not rec.loose_tubes, rec.reason  # not counted as a tube outside the racks
    (obj,) = rec.unexpected_objects
    assert obj.hole == (2, 4) and obj.on == "main"
    assert "over hole (2, 4) of rack main (a tube not seated?)" in rec.reason
    assert rec.racks[0].rows[2][4] in ("?", "1")
