"""recognise(): the committed model on scenes with known truth, the problem-format output,
goal patterns from a scanned rack, and every bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tube_common.problem import parse_problem
from tube_vision.classifier import load_classifier
from tube_vision.geometry import make_transform, pose_error
from tube_vision.recognise import EMPTY_CLOUD, RecognitionStatus, goal_from_recognition, recognise

from conftest import placement, scan_world

GOAL_LIKE = ("1111..2222", "1111..2222", "1111..2222", "333....333", "333....333")


@pytest.fixture(scope="module")
def model(vision_cfg):
    return load_classifier(vision_cfg.model_path, vision_cfg)


def _check_rack(rec_rack, truth_rows):
    wrong = [(r, c) for r, row in enumerate(rec_rack.rows) for c, ch in enumerate(row) if ch not in ("?", truth_rows[r][c])]
    assert not wrong, f"confidently wrong holes: {wrong}"


@pytest.mark.parametrize("xy,yaw,rows,seed", [
    ((0.40, 0.0), -90.0, None, 31),
    ((0.33, 0.07), -70.0, GOAL_LIKE, 32),
    ((0.46, -0.06), -112.0, ("." * 10,) * 5, 33),
])
def test_recognises_a_known_scene(vision_cfg, sensor_cfg, model, xy, yaw, rows, seed):
    p = placement(vision_cfg, xy, yaw, rows)
    _, scan = scan_world(vision_cfg, sensor_cfg, [p], seed=seed)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.ok, rec.reason
    (rack,) = rec.racks
    assert rack.name == "main" and rack.rack_type == p.rack_type.name
    dt, dr = pose_error(rack.T_world_rack, p.T_world_rack)
    assert dt < 0.001 and dr < math.radians(0.5)
    _check_rack(rack, p.rows)
    n_unknown = len(rack.unknown_holes)
    assert n_unknown <= 1
    assert rack.rows == p.rows or n_unknown
    assert set(rec.timings_s) >= {"detect", "classify", "total"}


def test_state_yaml_is_the_problem_format_with_pose_and_confidence(vision_cfg, sensor_cfg, model):
    p = placement(vision_cfg, (0.38, 0.03), -84.0)
    _, scan = scan_world(vision_cfg, sensor_cfg, [p], seed=34)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    text = rec.to_state_yaml()
    problem = parse_problem(text, "<state_yaml>", require_goal=False, allow_unknown=True)
    rack = problem.racks[0]
    assert rack.name == "main" and rack.rack_type == "rack_5x10"
    assert rack.state == rec.racks[0].rows
    pose = rack.raw["pose"]
    T = make_transform(pose["xyz"], pose["rpy"])
    dt, dr = pose_error(T, p.T_world_rack)
    assert dt < 0.001 and dr < math.radians(0.5)
    conf = [[float(v) for v in line.split()] for line in rack.raw["confidence"]]
    assert len(conf) == 5 and all(len(row) == 10 for row in conf)
    assert all(0.0 <= v <= 1.0 for row in conf for v in row)
    assert dict(problem.tube_types) == {c: t.name for c, t in vision_cfg.tube_types.items()}


def test_low_confidence_holes_are_unknown_never_guessed(vision_cfg, sensor_cfg, model):
    p = placement(vision_cfg)
    _, scan = scan_world(vision_cfg, sensor_cfg, [p], seed=35)
    strict = dataclasses.replace(vision_cfg, confidence_threshold=1.0)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, strict, model)
    assert rec.ok
    rack = rec.racks[0]
    for r in range(5):
        for c in range(10):
            assert (rack.rows[r][c] == "?") == (rack.confidence[r][c] < 1.0)
    if rack.unknown_holes:
        assert "unknown" in rec.reason


def test_goal_pattern_from_a_scanned_rack(vision_cfg, sensor_cfg, model):
    p = placement(vision_cfg, rows=GOAL_LIKE)
    _, scan = scan_world(vision_cfg, sensor_cfg, [p], seed=36)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    rows, why = goal_from_recognition(rec, "main")
    assert why == "" and rows == GOAL_LIKE
    rows, why = goal_from_recognition(rec, "elsewhere")
    assert rows is None and "no rack 'elsewhere'" in why
    strict = dataclasses.replace(vision_cfg, confidence_threshold=1.0)
    rec2 = recognise(scan.points_sensor, scan.T_world_sensor, strict, model)
    if rec2.racks[0].unknown_holes:
        rows, why = goal_from_recognition(rec2, "main")
        assert rows is None and "unknown" in why


def test_two_racks_take_the_names_of_their_anchors(vision_cfg, sensor_cfg, model):
    # as in config/scenes/separation.yaml: `source` nearer the robot, `target` behind it
    src = placement(vision_cfg, (0.345, 0.0), -90.0, name="source")
    dst = placement(vision_cfg, (0.455, 0.0), -90.0, rows=("." * 10,) * 5, name="target")
    _, scan = scan_world(vision_cfg, sensor_cfg, [dst, src], seed=41)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.ok, rec.reason
    assert sorted(r.name for r in rec.racks) == ["source", "target"]
    for truth in (src, dst):
        got = rec.rack(truth.name)
        dt, _ = pose_error(got.T_world_rack, truth.T_world_rack)
        assert dt < 0.001
        _check_rack(got, truth.rows)


def test_empty_cloud(vision_cfg, sensor_cfg, model):
    rec = recognise(np.zeros((0, 3), np.float32), sensor_cfg.T_world_sensor, vision_cfg, model)
    assert rec.status is RecognitionStatus.BAD_INPUT and rec.reason == EMPTY_CLOUD
    assert rec.to_state_yaml() == ""


@pytest.mark.parametrize("points,text", [
    (np.zeros((10, 2)), "(N, 3)"),
    (np.array([["a", "b", "c"]]), "(N, 3)"),
    (np.zeros(3), "(N, 3)"),
])
def test_malformed_clouds(vision_cfg, sensor_cfg, model, points, text):
    rec = recognise(points, sensor_cfg.T_world_sensor, vision_cfg, model)
    assert rec.status is RecognitionStatus.BAD_INPUT and text in rec.reason


def test_bad_calibration(vision_cfg, model):
    T = np.eye(4)
    T[0, 0] = 2.0
    rec = recognise(np.ones((10, 3)), T, vision_cfg, model)
    assert rec.status is RecognitionStatus.BAD_INPUT and "T_world_sensor" in rec.reason


def test_nan_points_are_rejected_or_dropped_as_configured(vision_cfg, sensor_cfg, model):
    p = placement(vision_cfg)
    _, scan = scan_world(vision_cfg, sensor_cfg, [p], seed=37)
    pts = scan.points_sensor.copy()
    pts[::1000] = np.nan
    n_nan = len(pts[::1000])
    rec = recognise(pts, scan.T_world_sensor, vision_cfg, model)
    assert rec.status is RecognitionStatus.BAD_INPUT
    assert f"{n_nan} non-finite" in rec.reason
    drop = dataclasses.replace(vision_cfg, non_finite_points="drop")
    rec = recognise(pts, scan.T_world_sensor, drop, model)
    assert rec.ok
    _check_rack(rec.racks[0], p.rows)
    all_nan = np.full((100, 3), np.nan, np.float32)
    assert recognise(all_nan, scan.T_world_sensor, drop, model).reason == EMPTY_CLOUD


def test_no_rack_and_overlapping_racks(vision_cfg, sensor_cfg, model):
    _, scan = scan_world(vision_cfg, sensor_cfg, [], seed=38)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.status is RecognitionStatus.NO_RACK and rec.racks == ()
    a = placement(vision_cfg, (0.40, 0.02), -90.0, name="a")
    b = placement(vision_cfg, (0.43, -0.06), -50.0, name="b")
    _, scan = scan_world(vision_cfg, sensor_cfg, [a, b], seed=39)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.status is RecognitionStatus.SEVERAL_RACKS


def test_recognises_the_simulator_default_scene(vision_cfg, sensor_cfg, model):
    world_mod = pytest.importorskip("yumi_sim.world")
    from yumi_sim.phoxi import PhoxiSim
    from yumi_sim.scene import default_scene_path, load_scene

    with world_mod.SimWorld(load_scene(default_scene_path())) as world:
        scan = PhoxiSim(world, sensor_cfg).acquire(np.random.default_rng(40))
        truth = world.ground_truth()["racks"][0]
        T_true = world.T_world_rack("main")
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.ok, rec.reason
    dt, dr = pose_error(rec.racks[0].T_world_rack, T_true)
    assert dt < 0.001 and dr < math.radians(0.5)
    _check_rack(rec.racks[0], tuple(truth["state"]))


def test_recognises_the_simulator_separation_scene(vision_cfg, sensor_cfg, model):
    world_mod = pytest.importorskip("yumi_sim.world")
    from yumi_sim.phoxi import PhoxiSim
    from yumi_sim.scene import load_scene

    from tube_common.config import config_dir

    with world_mod.SimWorld(load_scene(config_dir() / "scenes" / "separation.yaml")) as world:
        scan = PhoxiSim(world, sensor_cfg).acquire(np.random.default_rng(44))
        truth = {r["name"]: tuple(r["state"]) for r in world.ground_truth()["racks"]}
        poses = {name: world.T_world_rack(name) for name in truth}
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.ok, rec.reason
    assert sorted(r.name for r in rec.racks) == sorted(truth)
    for name, rows in truth.items():
        got = rec.rack(name)
        assert pose_error(got.T_world_rack, poses[name])[0] < 0.001
        _check_rack(got, rows)


def test_rack_names_pick_the_nearest_free_anchor(vision_cfg):
    from tube_vision.rack_detect import RackFit
    from tube_vision.recognise import rack_names

    rack = vision_cfg.rack.rack_types[0]

    def fit(x, y):
        return RackFit(rack, make_transform((x, y, 0.0)), 1.0, 0.0, False, 1000)

    assert rack_names([fit(0.30, 0.2)], vision_cfg) == (["main"], "")  # one rack is `main` wherever it stands
    # anchors: source (0.345, 0), target (0.455, 0)
    assert rack_names([fit(0.46, 0.01), fit(0.35, -0.01)], vision_cfg) == (["target", "source"], "")
    assert rack_names([fit(0.34, 0.0), fit(0.45, 0.0)], vision_cfg) == (["source", "target"], "")
    # both a little off towards the back: still clear
    assert rack_names([fit(0.37, 0.0), fit(0.48, 0.0)], vision_cfg) == (["source", "target"], "")
    # side by side across the robot, both halfway between the anchors: either naming fits as well
    names, why = rack_names([fit(0.40, -0.10), fit(0.40, 0.13)], vision_cfg)
    assert names is None and why.startswith("ambiguous rack names: racks at (0.400, -0.100), (0.400, 0.130) m")
    # one rack at the middle between the anchors, the other far off: refused too
    names, why = rack_names([fit(0.40, 0.0), fit(0.40, 0.3)], vision_cfg)
    assert names is None and "within 0.030 m" in why


def test_holes_hidden_under_an_arm_are_unknown(vision_cfg, sensor_cfg, model):
    """A plate 0.2 m above the rack's middle hides some holes: they must be '?', never 'empty'."""
    import pybullet as pb

    from tube_vision.synthetic import SyntheticCell
    from yumi_sim.phoxi import PhoxiSim

    p = placement(vision_cfg, (0.40, 0.0), -90.0)
    with SyntheticCell([p], dict(vision_cfg.tube_types)) as cell:
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.02, 0.02, 0.005], physicsClientId=cell.client)
        pb.createMultiBody(0, -1, vis, [0.40, 0.0, 0.2], physicsClientId=cell.client)
        scan = PhoxiSim(cell, sensor_cfg).acquire(np.random.default_rng(42))
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.ok, rec.reason
    rack = rec.racks[0]
    _check_rack(rack, p.rows)
    assert len(rack.unknown_holes) >= 4
    assert "unseen" in rec.reason


def test_rack_partly_hidden_at_its_end_is_a_clear_failure(vision_cfg, sensor_cfg, model):
    """With one end of the rack hidden its position along the rows is ambiguous: say so, never guess."""
    import pybullet as pb

    from tube_vision.synthetic import SyntheticCell
    from yumi_sim.phoxi import PhoxiSim

    p = placement(vision_cfg, (0.40, 0.0), -90.0)
    with SyntheticCell([p], dict(vision_cfg.tube_types)) as cell:
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.06, 0.03, 0.005], physicsClientId=cell.client)
        pb.createMultiBody(0, -1, vis, [0.40, 0.075, 0.2], physicsClientId=cell.client)
        scan = PhoxiSim(cell, sensor_cfg).acquire(np.random.default_rng(43))
    rec = recognise(scan.points_sensor, scan.T_world_sensor, vision_cfg, model)
    assert rec.status is RecognitionStatus.POOR_FIT
    assert "partly hidden" in rec.reason


def test_physical_consistency_rules(vision_cfg, model):
    from tube_vision.recognise import _physically_consistent

    rack, g = vision_cfg.rack.rack_types[0], vision_cfg.grid
    dz = g.z_max_m / g.z_cells
    grids = np.zeros((4, 1, g.z_cells, g.xy_cells, g.xy_cells), np.float32)
    layer = lambda z: int(z / dz)  # noqa: E731
    blue_top = rack.base_m + vision_cfg.tube_types["1"].height_m
    grids[0, 0, layer(blue_top), 2:6, 2:6] = np.log1p(5.0) / 2  # a blue cap top
    grids[1, 0, layer(blue_top), 2:6, 2:6] = np.log1p(5.0) / 2  # the same column...
    grids[2, 0, layer(rack.base_m), :, :] = np.log1p(3.0) / 2  # an empty hole's floor
    # grids[3]: nothing at all
    c = model.classes
    idx = np.array([c.index("blue_cap_16x100"), c.index("red_cap_13x75"), c.index("empty"), c.index("empty")])
    ok = _physically_consistent(grids, idx, model, rack, vision_cfg)
    assert ok.tolist() == [True, False, True, False]  # ...called red: wrong height; the last one unseen
    idx[2] = c.index("empty")
    grids[2, 0, layer(0.09), 3, 3] = np.log1p(10.0) / 2  # ten points over the rack top: not empty
    assert not _physically_consistent(grids, idx, model, rack, vision_cfg)[2]
