"""The simulated PhoXi: geometry of the back-projection, the noise model, files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as pb
import pytest

from tube_common.errors import TubeError
from tube_vision.geometry import invert_transform, transform_points
from yumi_sim.phoxi import PhoxiSim, load_scan, save_scan

from conftest import placement, scan_world


class _Boxes:
    """A pybullet world with a table and 20 x 20 x 50 mm boxes at known places."""

    PLACES = [(0.40, 0.0), (0.25, 0.20), (0.55, -0.20), (0.30, -0.25), (0.50, 0.22)]

    def __init__(self):
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.createMultiBody(0, -1, pb.createVisualShape(pb.GEOM_BOX, halfExtents=[1, 1, 0.01], physicsClientId=c), [0.4, 0, -0.01], physicsClientId=c)
        for x, y in self.PLACES:
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.01, 0.01, 0.025], physicsClientId=c)
            pb.createMultiBody(0, -1, vis, [x, y, 0.025], physicsClientId=c)

    def close(self):
        pb.disconnect(physicsClientId=self.client)


@pytest.fixture(scope="module")
def boxes():
    world = _Boxes()
    yield world
    world.close()


def test_back_projection_puts_surfaces_where_they_are(boxes, sensor_cfg):
    scan = PhoxiSim(boxes, sensor_cfg).acquire(np.random.default_rng(0), noise=False)
    assert scan.points_sensor.dtype == np.float32 and scan.points_sensor.shape[1] == 3
    pw = transform_points(sensor_cfg.T_world_sensor, scan.points_sensor)
    table = pw[np.abs(pw[:, 2]) < 0.002]
    assert abs(float(np.median(table[:, 2]))) < 1e-4
    top = pw[np.abs(pw[:, 2] - 0.05) < 0.0005]
    for x, y in _Boxes.PLACES:
        face = top[(np.abs(top[:, 0] - x) < 0.015) & (np.abs(top[:, 1] - y) < 0.015)]
        assert len(face) > 300
        # a 20 mm square sampled by ~0.7 mm pixels: centroid within 0.35 mm, extent within 1.5 px
        assert abs(face[:, 0].mean() - x) < 0.00035 and abs(face[:, 1].mean() - y) < 0.00035
        assert abs(np.ptp(face[:, 0]) - 0.02) < 0.0015 and abs(np.ptp(face[:, 1]) - 0.02) < 0.0015


def test_points_lie_within_the_scanning_range(boxes, sensor_cfg):
    scan = PhoxiSim(boxes, sensor_cfg).acquire(np.random.default_rng(1), noise=False)
    z = scan.points_sensor[:, 2]
    assert z.min() >= sensor_cfg.range_min_m and z.max() <= sensor_cfg.range_max_m


def test_depth_noise_is_a_few_tenths_of_a_millimetre(boxes, sensor_cfg):
    pw = transform_points(sensor_cfg.T_world_sensor, PhoxiSim(boxes, sensor_cfg).acquire(np.random.default_rng(2)).points_sensor)
    table = pw[(np.abs(pw[:, 2]) < 0.003) & (pw[:, 0] > 0.3) & (pw[:, 0] < 0.5) & (np.abs(pw[:, 1]) < 0.1)]
    sigma = float(np.std(table[:, 2]))
    assert 0.5 * sensor_cfg.noise.depth_sigma_m < sigma < 2.0 * sensor_cfg.noise.depth_sigma_m


def test_same_seed_same_scan_other_seed_other_noise(boxes, sensor_cfg):
    cam = PhoxiSim(boxes, sensor_cfg)
    a = cam.scan(np.random.default_rng(5))
    b = cam.scan(np.random.default_rng(5))
    c = cam.scan(np.random.default_rng(6))
    assert isinstance(a, np.ndarray) and a.dtype == np.float32 and a.shape[1] == 3
    assert np.array_equal(a, b)
    assert len(a) != len(c) or not np.array_equal(a, c)


def test_transparent_bodies_lose_points_caps_do_not(vision_cfg, sensor_cfg):
    rows = ("1" * 10,) + ("." * 10,) * 4
    p = placement(vision_cfg, rows=rows)
    ideal, _ = scan_world(vision_cfg, sensor_cfg, [p], noise=False)
    noisy, _ = scan_world(vision_cfg, sensor_cfg, [p], seed=3)
    tube = vision_cfg.tube_types["1"]
    rack = p.rack_type

    def zones(pw):
        pr = transform_points(invert_transform(p.T_world_rack), pw)
        top = rack.base_m + tube.height_m
        near_row0 = np.abs(pr[:, 1] - rack.hole_center_in_rack(0, 0)[1]) < tube.diameter_m / 2
        body = near_row0 & (pr[:, 2] > rack.height_m + 0.003) & (pr[:, 2] < top - tube.cap_height_m - 0.003)
        # pybullet renders cylinders about 1 mm larger than asked (all round): a 2 mm window
        cap = near_row0 & (np.abs(pr[:, 2] - top) < 0.002)
        return int(body.sum()), int(cap.sum())

    body_ideal, cap_ideal = zones(ideal)
    body_noisy, cap_noisy = zones(noisy)
    assert body_ideal > 200 and cap_ideal > 1000
    assert body_noisy < 0.3 * body_ideal  # most points on the transparent bodies are lost
    assert cap_noisy > 0.9 * cap_ideal  # the opaque caps keep theirs


@pytest.mark.parametrize("suffix", [".npz", ".ply"])
def test_scan_files(tmp_path, boxes, sensor_cfg, suffix):
    full = PhoxiSim(boxes, sensor_cfg).acquire(np.random.default_rng(0))
    scan = dataclasses.replace(full, points_sensor=full.points_sensor[::100], intensity=full.intensity[::100])
    path = tmp_path / f"scan{suffix}"
    save_scan(path, scan)
    if suffix == ".npz":
        back = load_scan(path)
        assert np.array_equal(back.points_sensor, scan.points_sensor)
        assert np.allclose(back.T_world_sensor, scan.T_world_sensor)
        assert back.frame_id == sensor_cfg.frame_id
    else:
        head = path.read_text().split("end_header")[0]
        assert f"element vertex {len(scan.points_sensor)}" in head


def test_scan_file_errors(tmp_path, boxes, sensor_cfg):
    scan = PhoxiSim(boxes, sensor_cfg).acquire(np.random.default_rng(0), noise=False)
    with pytest.raises(TubeError, match="unknown suffix"):
        save_scan(tmp_path / "scan.txt", scan)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(TubeError, match="cannot read"):
        load_scan(bad)
