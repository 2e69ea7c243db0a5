"""Fixtures of the vision tests: configs and seeded scans of synthetic cells with known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tube_vision.config import load_vision_config
from tube_vision.geometry import make_transform, transform_points
from tube_vision.sensor import load_sensor_config
from tube_vision.synthetic import RackPlacement, SyntheticCell
from yumi_sim.phoxi import PhoxiSim


@pytest.fixture(scope="session")
def vision_cfg():
    return load_vision_config()


@pytest.fixture(scope="session")
def sensor_cfg():
    return load_sensor_config()


def placement(cfg, xy=(0.40, 0.0), yaw_deg=-90.0, rows=None, name="main", rack_type=None):
    """A rack placement; default contents: a mix of every configured type and empty holes."""
    rack = rack_type if rack_type is not None else cfg.rack.rack_types[0]
    if rows is None:
        chars = sorted(cfg.tube_types)
        rng = np.random.default_rng(7)
        grid = [["." if rng.random() < 0.4 else str(rng.choice(chars)) for _ in range(rack.cols)] for _ in range(rack.rows)]
        rows = tuple("".join(r) for r in grid)
    T = make_transform((xy[0], xy[1], 0.0), (0.0, 0.0, math.radians(yaw_deg)))
    return RackPlacement(name, rack, T, tuple(rows))


def scan_world(cfg, sensor, placements, seed=0, noise=True):
    """Points in the world frame (N, 3) and in the sensor frame of one scan of a synthetic cell."""
    with SyntheticCell(placements, dict(cfg.tube_types)) as cell:
        scan = PhoxiSim(cell, sensor).acquire(np.random.default_rng(seed), noise=noise)
    return transform_points(sensor.T_world_sensor, scan.points_sensor), scan
