"""Per-hole input of the tube classifier: a voxel grid over each hole's column (rack frame).

For every hole the points inside the hole cell (shrunk by ``inset_m``), from the rack bottom
up to ``z_max_m``, are counted in an ``xy_cells x xy_cells x z_cells`` grid; the classifier
sees ``log1p(count) / 2`` so that dense and sparse scans look alike. ROS-free, numpy only.
"""

from __future__ import annotations

import numpy as np

from tube_common.config import RackType
from tube_vision.config import GridSpec
from tube_vision.geometry import invert_transform, transform_points

__all__ = ["hole_grids"]


def hole_grids(points_world: np.ndarray, T_world_rack: np.ndarray, rack: RackType, grid: GridSpec) -> np.ndarray:
    """Voxel grids of all holes of one rack.

    Args:
        points_world: finite cloud (N, 3) in the world frame [m].
        T_world_rack: (4, 4) fitted rack pose.
        rack: the rack's geometry.
        grid: the grid layout (must equal the model's).

    Returns:
        float32 array (rows * cols, 1, z_cells, xy_cells, xy_cells), holes in row-major order;
        grid axes are (z up, y towards row 0, x towards higher columns) in the rack frame.
    """
    n = grid.xy_cells
    out = np.zeros((rack.rows * rack.cols, grid.z_cells, n, n), dtype=np.float32)
    # cheap pre-crop in the world: a disc around the rack centre
    c = np.asarray(T_world_rack)[:3, 3]
    radius = 0.5 * float(np.hypot(rack.size_x_m, rack.size_y_m)) + 0.01
    near = points_world[np.sum((points_world[:, :2] - c[:2]) ** 2, axis=1) < radius * radius]
    p = transform_points(invert_transform(T_world_rack), near)
    col_f = p[:, 0] / rack.pitch_x_m + (rack.cols - 1) / 2.0
    row_f = (rack.rows - 1) / 2.0 - p[:, 1] / rack.pitch_y_m
    col = np.round(col_f).astype(np.int64)
    row = np.round(row_f).astype(np.int64)
    dx = (col_f - col) * rack.pitch_x_m  # [m] offset from the hole centre along x
    dy = (row - row_f) * rack.pitch_y_m  # [m] offset along y (towards row 0)
    half_x = rack.hole_x_m / 2.0 - grid.inset_m
    half_y = rack.hole_y_m / 2.0 - grid.inset_m
    keep = (
        (row >= 0) & (row < rack.rows) & (col >= 0) & (col < rack.cols)
        & (np.abs(dx) < half_x) & (np.abs(dy) < half_y)
        & (p[:, 2] >= 0.0) & (p[:, 2] < grid.z_max_m)
    )
    row, col, dx, dy, z = row[keep], col[keep], dx[keep], dy[keep], p[keep, 2]
    ix = np.clip(((dx + half_x) / (2.0 * half_x) * n).astype(np.int64), 0, n - 1)
    iy = np.clip(((dy + half_y) / (2.0 * half_y) * n).astype(np.int64), 0, n - 1)
    iz = np.clip((z / grid.z_max_m * grid.z_cells).astype(np.int64), 0, grid.z_cells - 1)
    hole = row * rack.cols + col
    np.add.at(out, (hole, iz, iy, ix), 1.0)
    return (np.log1p(out) / 2.0).astype(np.float32)[:, None]
