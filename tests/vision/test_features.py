"""Per-hole voxel grids: points land in their own hole's column and cell, walls stay out."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_vision.features import hole_grids
from tube_vision.geometry import make_transform, transform_points


def test_a_point_lands_in_its_hole_and_cell(vision_cfg):
    rack, grid = vision_cfg.rack.rack_types[0], vision_cfg.grid
    T = make_transform((0.4, 0.05, 0.0), (0.0, 0.0, -1.3))
    r, c = 2, 7
    hx, hy, _ = rack.hole_center_in_rack(r, c)
    p_rack = np.array([[hx + 0.004, hy - 0.002, 0.1005]])
    g = hole_grids(transform_points(T, p_rack), T, rack, grid)
    assert g.shape == (rack.rows * rack.cols, 1, grid.z_cells, grid.xy_cells, grid.xy_cells)
    hit = np.argwhere(g > 0)
    assert len(hit) == 1
    hole, _, iz, iy, ix = hit[0]
    assert hole == r * rack.cols + c
    assert iz == int(0.1005 / grid.z_max_m * grid.z_cells)
    assert ix > grid.xy_cells // 2  # +x in the rack frame
    assert iy < grid.xy_cells // 2  # -y (away from row 0)
    assert math.isclose(float(g[hole, 0, iz, iy, ix]), math.log1p(1.0) / 2.0, rel_tol=1e-6)


def test_wall_tops_and_outside_points_are_not_counted(vision_cfg):
    rack, grid = vision_cfg.rack.rack_types[0], vision_cfg.grid
    T = np.eye(4)
    x_wall = (3 - rack.cols / 2.0) * rack.pitch_x_m  # a wall between two columns
    pts = np.array([
        [x_wall, 0.0, rack.height_m],  # wall top
        [rack.size_x_m, 0.0, 0.05],  # beside the rack
        [0.0, 0.0, grid.z_max_m + 0.01],  # above the column
        [0.0, 0.0, -0.002],  # below the rack bottom
    ])
    assert not hole_grids(pts, T, rack, grid).any()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 4), st.integers(0, 9), st.floats(-math.pi, math.pi), st.floats(0.001, 0.12))
def test_every_hole_keeps_its_own_points(vision_cfg, r, c, yaw, z):
    rack, grid = vision_cfg.rack.rack_types[0], vision_cfg.grid
    T = make_transform((0.35, -0.02, 0.0), (0.0, 0.0, yaw))
    hx, hy, _ = rack.hole_center_in_rack(r, c)
    g = hole_grids(transform_points(T, np.array([[hx, hy, z]])), T, rack, grid)
    holes = np.flatnonzero(g.reshape(len(g), -1).sum(axis=1))
    assert holes.tolist() == [r * rack.cols + c]
