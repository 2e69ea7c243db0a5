"""Rack detection on synthetic scenes with known truth, and every way it can fail."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as pb
import pytest

from tube_vision.geometry import make_transform, pose_error, transform_points, wrap_angle, yaw_of
from tube_vision.rack_detect import DetectStatus, detect_racks, estimate_table_z, rack_top_template
from yumi_sim.phoxi import PhoxiSim

from conftest import placement, scan_world

FULL = ("1231231231", "2312312312", "3123123123", "1231231231", "2312312312")
EMPTY = ("." * 10,) * 5

# (x, y, yaw [deg], contents, rack type index, why this row)
POSES = [
    (0.40, 0.00, -90.0, None, 0, "nominal place, mixed contents"),
    (0.32, 0.08, -62.0, None, 0, "shifted and turned by +28 deg"),
    (0.48, -0.09, -118.0, None, 0, "the other way"),
    (0.40, 0.00, -90.0, FULL, 0, "every hole full: the rack top is mostly hidden by caps"),
    (0.36, -0.05, -80.0, EMPTY, 0, "empty rack"),
    (0.42, 0.06, -95.0, None, 1, "the 5 x 6 rack"),
]


@pytest.mark.parametrize("x,y,yaw,rows,kind,why", POSES, ids=[p[-1] for p in POSES])
def test_pose_of_a_known_rack(vision_cfg, sensor_cfg, x, y, yaw, rows, kind, why):
    rack = vision_cfg.rack.rack_types[kind]
    if rows is not None and len(rows[0]) != rack.cols:
        rows = None
    p = placement(vision_cfg, (x, y), yaw, rows, rack_type=rack)
    pw, _ = scan_world(vision_cfg, sensor_cfg, [p], seed=11)
    det = detect_racks(pw, vision_cfg)
    assert det.status is DetectStatus.OK, det.reason
    assert len(det.racks) == 1
    fit = det.racks[0]
    assert fit.rack_type.name == rack.name
    dt, dr = pose_error(fit.T_world_rack, p.T_world_rack)
    assert dt < 0.001, f"{why}: {dt * 1000:.2f} mm"
    assert dr < math.radians(0.5), f"{why}: {math.degrees(dr):.2f} deg"
    assert fit.fitness > vision_cfg.rack.min_fitness and fit.rmse_m < vision_cfg.rack.max_rmse_m
    assert abs(det.table_z_world_m) < 2e-4


def test_symmetric_rack_turned_past_90_deg_resolves_to_the_reference_yaw(vision_cfg, sensor_cfg):
    # The rack is symmetric under a half turn: turned by 170 deg it looks like turned by -10 deg.
    p = placement(vision_cfg, (0.40, 0.0), -90.0 + 170.0)
    pw, _ = scan_world(vision_cfg, sensor_cfg, [p], seed=12)
    det = detect_racks(pw, vision_cfg)
    assert det.ok
    fit = det.racks[0]
    assert not fit.yaw_by_fit
    assert abs(wrap_angle(yaw_of(fit.T_world_rack) - vision_cfg.rack.reference_yaw_rad)) < math.radians(90)
    flipped = p.T_world_rack @ make_transform((0, 0, 0), (0, 0, math.pi))
    dt, dr = pose_error(fit.T_world_rack, flipped)
    assert dt < 0.001 and dr < math.radians(0.5)


def test_two_separate_racks_are_both_found(vision_cfg, sensor_cfg):
    near = placement(vision_cfg, (0.40, 0.12), -90.0, name="a")
    far = placement(vision_cfg, (0.40, -0.14), -90.0, name="b")
    pw, _ = scan_world(vision_cfg, sensor_cfg, [near, far], seed=13)
    det = detect_racks(pw, vision_cfg)
    assert det.ok, det.reason
    assert len(det.racks) == 2
    for truth in (near, far):
        fit = min(det.racks, key=lambda f: np.linalg.norm(f.T_world_rack[:3, 3] - truth.T_world_rack[:3, 3]))
        dt, dr = pose_error(fit.T_world_rack, truth.T_world_rack)
        assert dt < 0.001 and dr < math.radians(0.5)


def test_more_racks_than_allowed_is_several_racks(vision_cfg, sensor_cfg):
    one = dataclasses.replace(vision_cfg, rack=dataclasses.replace(vision_cfg.rack, max_racks=1))
    pw, _ = scan_world(vision_cfg, sensor_cfg, [placement(vision_cfg, (0.40, 0.12), -90.0, name="a"),
                                                 placement(vision_cfg, (0.40, -0.14), -90.0, name="b")], seed=14)
    det = detect_racks(pw, one)
    assert det.status is DetectStatus.SEVERAL_RACKS
    assert "2 racks seen, at most 1" in det.reason


def test_two_overlapping_racks_are_several_racks(vision_cfg, sensor_cfg):
    a = placement(vision_cfg, (0.40, 0.02), -90.0, name="a")
    b = placement(vision_cfg, (0.43, -0.06), -50.0, name="b")
    pw, _ = scan_world(vision_cfg, sensor_cfg, [a, b], seed=15)
    det = detect_racks(pw, vision_cfg)
    assert det.status is DetectStatus.SEVERAL_RACKS, det.reason
    assert det.reason.startswith("several racks:")


def test_empty_table_is_no_rack(vision_cfg, sensor_cfg):
    pw, _ = scan_world(vision_cfg, sensor_cfg, [], seed=16)
    det = detect_racks(pw, vision_cfg)
    assert det.status is DetectStatus.NO_RACK
    assert det.reason.startswith("no rack in the workspace")


def test_cloud_outside_the_workspace_is_no_rack(vision_cfg):
    pts = np.random.default_rng(0).uniform(2.0, 3.0, size=(1000, 3))
    det = detect_racks(pts, vision_cfg)
    assert det.status is DetectStatus.NO_RACK and "workspace box" in det.reason


def test_a_solid_block_of_rack_size_is_a_poor_fit(vision_cfg, sensor_cfg):
    rack = vision_cfg.rack.rack_types[0]

    class Block:
        def __init__(self):
            self.client = pb.connect(pb.DIRECT)
            c = self.client
            pb.createMultiBody(0, -1, pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.6, 0.6, 0.02], physicsClientId=c), [0.2, 0, -0.02], physicsClientId=c)
            half = [rack.size_x_m / 2, rack.size_y_m / 2, rack.height_m / 2]
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
            pb.createMultiBody(0, -1, vis, [0.40, 0.0, rack.height_m / 2], pb.getQuaternionFromEuler([0, 0, -1.2]), physicsClientId=c)

    block = Block()
    try:
        scan = PhoxiSim(block, sensor_cfg).acquire(np.random.default_rng(0))
    finally:
        pb.disconnect(physicsClientId=block.client)
    det = detect_racks(transform_points(sensor_cfg.T_world_sensor, scan.points_sensor), vision_cfg)
    assert det.status is DetectStatus.POOR_FIT, det.reason
    assert "fitness" in det.reason


def test_template_has_no_points_inside_holes(vision_cfg):
    rack = vision_cfg.rack.rack_types[0]
    tpl = rack_top_template(rack, 0.0005)
    assert np.all(tpl[:, 2] == rack.height_m)
    for r in range(rack.rows):
        for c in range(rack.cols):
            hx, hy, _ = rack.hole_center_in_rack(r, c)
            inside = (np.abs(tpl[:, 0] - hx) < rack.hole_x_m / 2 - 1e-4) & (np.abs(tpl[:, 1] - hy) < rack.hole_y_m / 2 - 1e-4)
            assert not inside.any()
    area = len(tpl) * 0.0005**2
    expected = rack.size_x_m * rack.size_y_m - rack.rows * rack.cols * rack.hole_x_m * rack.hole_y_m
    assert abs(area - expected) / expected < 0.1


def test_table_height_estimate():
    rng = np.random.default_rng(1)
    table = np.column_stack([rng.uniform(0, 1, 20000), rng.uniform(0, 1, 20000), rng.normal(0.0123, 0.0002, 20000)])
    clutter = rng.uniform([0, 0, 0.02], [1, 1, 0.2], size=(3000, 3))
    assert abs(estimate_table_z(np.vstack([table, clutter])) - 0.0123) < 1e-4
