"""Rack detection: crop -> DBSCAN (open3d) -> PCA rough pose -> ICP (open3d) fine pose.

ROS-free. Works on a cloud already mapped into the world frame. Expected failures (no rack,
several racks, a poor fit) are returned as :class:`RackDetection` values, never raised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from functools import lru_cache

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from tube_common.config import RackType
from tube_vision.config import VisionConfig
from tube_vision.geometry import invert_transform, make_transform, wrap_angle, yaw_of

__all__ = [
    "DetectStatus",
    "RackFit",
    "RackDetection",
    "rack_top_template",
    "estimate_table_z",
    "detect_racks",
    "rack_ceiling_m",
]

NO_RACK = "no rack in the workspace: {detail}"
SEVERAL_RACKS = "several racks: {detail}"
POOR_FIT = "poor fit of rack {rack_type} at ({x:.3f}, {y:.3f}) m: {detail}"


class DetectStatus(str, Enum):
    """Outcome of rack detection."""

    OK = "ok"
    NO_RACK = "no_rack"
    SEVERAL_RACKS = "several_racks"
    POOR_FIT = "poor_fit"


@dataclass(frozen=True)
class RackFit:
    """One fitted rack.

    Attributes:
        rack_type: the matched rack geometry.
        T_world_rack: (4, 4) pose of the rack frame (bottom centre, x along a row) [m].
        fitness: share of rack-top points within the last ICP distance of the template, [0, 1].
        rmse_m: ICP inlier RMSE [m].
        yaw_by_fit: True when the fit itself chose between the 180 deg symmetric poses; False
            when they fit equally well and the configured reference yaw decided.
        n_points: rack-top points used.
    """

    rack_type: RackType
    T_world_rack: np.ndarray
    fitness: float
    rmse_m: float
    yaw_by_fit: bool
    n_points: int


@dataclass(frozen=True)
class RackDetection:
    """Result of :func:`detect_racks`: ``status``, a one-line ``reason`` and the fits (OK: one per rack).

    ``points_world`` (OK only) holds the cloud's points inside the workspace box and above the
    table (N, 3) [m]: everything the per-hole classification needs, already cropped.
    """

    status: DetectStatus
    reason: str
    racks: tuple[RackFit, ...] = ()
    table_z_world_m: float = 0.0
    points_world: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status is DetectStatus.OK


@lru_cache(maxsize=16)
def _template_cached(rack: RackType, spacing_m: float) -> np.ndarray:
    nx = int(math.ceil(rack.size_x_m / spacing_m))
    ny = int(math.ceil(rack.size_y_m / spacing_m))
    xs = (np.arange(nx) + 0.5) * (rack.size_x_m / nx) - rack.size_x_m / 2.0
    ys = (np.arange(ny) + 0.5) * (rack.size_y_m / ny) - rack.size_y_m / 2.0
    X, Y = np.meshgrid(xs, ys)
    X, Y = X.reshape(-1), Y.reshape(-1)
    # inside a hole cell: distance to the nearest cell centre below half the inner size
    cx = np.clip(np.round(X / rack.pitch_x_m + (rack.cols - 1) / 2.0), 0, rack.cols - 1)
    cy = np.clip(np.round((rack.rows - 1) / 2.0 - Y / rack.pitch_y_m), 0, rack.rows - 1)
    hx = (cx - (rack.cols - 1) / 2.0) * rack.pitch_x_m
    hy = ((rack.rows - 1) / 2.0 - cy) * rack.pitch_y_m
    in_hole = (np.abs(X - hx) < rack.hole_x_m / 2.0) & (np.abs(Y - hy) < rack.hole_y_m / 2.0)
    pts = np.stack([X[~in_hole], Y[~in_hole], np.full((~in_hole).sum(), rack.height_m)], axis=1)
    pts.setflags(write=False)
    return pts


def rack_top_template(rack: RackType, spacing_m: float = 0.0005) -> np.ndarray:
    """Points (N, 3) sampling the rack's top face (walls and border) in the rack frame [m]."""
    return _template_cached(rack, float(spacing_m))


def estimate_table_z(points_world: np.ndarray, bin_m: float = 0.001) -> float:
    """Table height [m]: the most frequent point height, refined by the median around it."""
    z = points_world[:, 2]
    lo, hi = float(z.min()), float(z.max())
    if hi - lo < bin_m:
        return float(np.median(z))
    counts, edges = np.histogram(z, bins=max(1, int(math.ceil((hi - lo) / bin_m))))
    k = int(np.argmax(counts))
    centre = 0.5 * (edges[k] + edges[k + 1])
    near = z[np.abs(z - centre) < 1.5 * bin_m]
    return float(np.median(near))


def rack_ceiling_m(cfg: VisionConfig) -> float:
    """Height above the table [m] below which points take part in rack (and loose-object) detection.

    The highest rack floor plus the tallest tube plus 15 mm: what stands in a rack is below it, an
    arm hovering over the rack is above it.
    """
    return max(r.base_m for r in cfg.rack.rack_types) + max(t.height_m for t in cfg.tube_types.values()) + 0.015


def _o3d_cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.array(points, dtype=np.float64, order="C"))
    return cloud


def _extent_at(xy: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """Robust (0.5 / 99.5 percentile) box of planar points in axes rotated by theta: centre, extents."""
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    local = xy @ R
    lo = np.percentile(local, 0.5, axis=0)
    hi = np.percentile(local, 99.5, axis=0)
    return R @ ((lo + hi) / 2.0), hi - lo


def _pca_frame(xy: np.ndarray, search_rad: float = math.radians(12.0)) -> tuple[float, np.ndarray, np.ndarray]:
    """Rough planar frame of a rack-top: major-axis angle [rad], centre (2,) [m], extents (2,) [m].

    PCA gives the main axes; since occlusion by tubes makes the visible rack top uneven, the
    angle is then refined to the one whose bounding box (robust percentiles) is smallest,
    searching +-12 deg around the PCA axis (2 deg steps, then 0.25 deg steps).
    """
    if len(xy) > 3000:
        xy = xy[:: int(math.ceil(len(xy) / 3000))]
    mean = xy.mean(axis=0)
    cov = np.cov((xy - mean).T)
    w, v = np.linalg.eigh(cov)
    major = v[:, int(np.argmax(w))]
    theta0 = math.atan2(major[1], major[0])
    local = xy - mean
    best = None
    for span, step in ((search_rad, math.radians(2.0)), (math.radians(2.0), math.radians(0.25))):
        centre_angle = theta0 if best is None else best[1]
        for theta in centre_angle + np.arange(-span, span + 1e-9, step):
            centre, extent = _extent_at(local, float(theta))
            area = float(extent[0] * extent[1])
            if best is None or area < best[0]:
                best = (area, float(theta), centre, extent)
    assert best is not None
    _, theta, centre, extent = best
    if extent[1] > extent[0]:  # keep the first axis the longer one
        theta += math.pi / 2.0
        extent = extent[::-1]
    return wrap_angle(theta), mean + centre, extent


def _icp(scene_world: np.ndarray, template_rack: np.ndarray, T_world_rack0: np.ndarray, cfg: VisionConfig) -> tuple[np.ndarray, float, float]:
    """Coarse-to-fine point-to-point ICP of the scene onto the template; returns T_world_rack, fitness, rmse."""
    src = _o3d_cloud(scene_world)
    dst = _o3d_cloud(template_rack)
    T_rack_world = invert_transform(T_world_rack0)
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=cfg.rack.icp_iterations)
    result = None
    for dist in cfg.rack.icp_max_distance_m:
        result = o3d.pipelines.registration.registration_icp(src, dst, dist, T_rack_world, est, crit)
        T_rack_world = np.asarray(result.transformation)
    assert result is not None
    return invert_transform(T_rack_world), float(result.fitness), float(result.inlier_rmse)


def _fit_cluster(
    roughs: tuple[tuple[float, np.ndarray, np.ndarray], ...], band_world: np.ndarray, table_z: float, cfg: VisionConfig
) -> tuple[RackFit | None, str]:
    """Fit the best matching rack type to one cluster; (None, why) when none fits.

    ``roughs`` are rough frames (angle, centre, extents) tried in order: the whole cluster's
    footprint (rack and what stands in it), then the rack-top points alone (when something
    else, e.g. an arm, merged into the footprint). The first whose extents match a rack type
    starts ICP of the rack-top points ``band_world`` against the rack-top template, from each
    of the four axis-aligned yaws that fit the extents.
    """
    tol = cfg.rack.size_tolerance_m
    best: list[tuple[float, float, RackType, np.ndarray, float, float]] = []
    for theta, centre, extent in roughs:
        for rack in cfg.rack.rack_types:
            template = rack_top_template(rack, cfg.rack.template_spacing_m)
            for k in range(4):
                along_x = k % 2 == 0
                size = (rack.size_x_m, rack.size_y_m) if along_x else (rack.size_y_m, rack.size_x_m)
                if abs(extent[0] - size[0]) > tol or abs(extent[1] - size[1]) > tol:
                    continue
                yaw = wrap_angle(theta + k * math.pi / 2.0)
                T0 = make_transform((centre[0], centre[1], table_z), (0.0, 0.0, yaw))
                T, fitness, rmse = _icp(band_world, template, T0, cfg)
                best.append((fitness, -rmse, rack, T, fitness, rmse))
        if best:
            break
    if not best:
        extent = roughs[-1][2]
        return None, f"rack top of {extent[0] * 1000:.0f} x {extent[1] * 1000:.0f} mm matches no rack type (partly hidden or out of view?)"
    top = max(b[0] for b in best)
    ties = [b for b in best if top - b[0] <= cfg.rack.symmetry_margin and b[2] == max(best, key=lambda b: b[0])[2]]
    ref = cfg.rack.reference_yaw_rad
    chosen = min(ties, key=lambda b: abs(wrap_angle(yaw_of(b[3]) - ref)))
    T = chosen[3].copy()
    T.setflags(write=False)
    return RackFit(chosen[2], T, chosen[4], chosen[5], len(ties) == 1, len(band_world)), ""


def detect_racks(points_world: np.ndarray, cfg: VisionConfig) -> RackDetection:
    """Find and fit the racks in a finite cloud (N, 3) in the world frame [m].

    Steps: crop to the workspace box, remove the table, DBSCAN on a voxel-downsampled copy,
    keep rack-sized clusters, PCA for the rough pose of each, ICP for the fine pose (each
    of the four axis-aligned PCA candidates; ties from the rack's symmetry resolve to the yaw
    nearest ``rack.reference_yaw_rad``).
    """
    (x0, y0, z0), (x1, y1, z1) = cfg.workspace_min_world_m, cfg.workspace_max_world_m
    x, y, z = points_world[:, 0], points_world[:, 1], points_world[:, 2]
    pts = points_world[(x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (z >= z0) & (z <= z1)]
    if len(pts) == 0:
        return RackDetection(DetectStatus.NO_RACK, NO_RACK.format(detail="no points inside the workspace box"))
    if cfg.table_z_world_m is not None:
        table_z = cfg.table_z_world_m
    else:  # every 7th point is plenty for the mode of the heights
        table_z = estimate_table_z(pts[:: 7] if len(pts) > 7000 else pts)
    above = pts[pts[:, 2] > table_z + cfg.above_table_min_m]
    if len(above) < 50:
        return RackDetection(DetectStatus.NO_RACK, NO_RACK.format(detail="nothing stands on the table"), table_z_world_m=table_z)
    on_table = above
    # Cluster the footprints (points projected on the table): caps float above the rack top
    # when the transparent tube bodies return no points, yet they belong to the rack below.
    # Only what could be a rack or a tube standing in one takes part (not an arm above it).
    ceiling = rack_ceiling_m(cfg)
    above = above[above[:, 2] < table_z + ceiling]
    if len(above) < 50:
        return RackDetection(DetectStatus.NO_RACK, NO_RACK.format(detail="nothing stands on the table"), table_z_world_m=table_z)
    flat = above.copy()
    flat[:, 2] = 0.0
    down = np.asarray(_o3d_cloud(flat).voxel_down_sample(cfg.voxel_m).points)
    labels = np.asarray(_o3d_cloud(down).cluster_dbscan(cfg.dbscan_eps_m, cfg.dbscan_min_points, print_progress=False))
    n_clusters = int(labels.max()) + 1 if labels.size else 0
    tree = cKDTree(down[:, :2])
    dist, nearest = tree.query(above[:, :2], k=1, distance_upper_bound=cfg.voxel_m * 1.5)
    found = np.isfinite(dist)
    point_labels = np.full(len(above), -1)
    point_labels[found] = labels[nearest[found]]
    smallest = min(min(r.size_x_m, r.size_y_m) for r in cfg.rack.rack_types)
    largest = max(max(r.size_x_m, r.size_y_m) for r in cfg.rack.rack_types)
    rack_h = sorted({r.height_m for r in cfg.rack.rack_types})
    fits: list[RackFit] = []
    problems: list[str] = []
    for label in range(n_clusters):
        footprint = down[labels == label, :2]  # the cluster's 2D voxels: cheap rough frame
        if len(footprint) < 50:
            continue
        rough = _pca_frame(footprint)
        if min(rough[2]) < cfg.min_rack_fraction * smallest:
            continue  # a loose tube, a gripper, a hand: not a rack
        cluster = above[point_labels == label]
        heights = cluster[:, 2] - table_z
        band_mask = np.zeros(len(cluster), dtype=bool)
        for h in rack_h:
            band_mask |= np.abs(heights - h) <= cfg.rack.band_m
        band = cluster[band_mask]
        if len(band) < 100:
            continue  # nothing at a rack-top height: not a rack
        band_rough = _pca_frame(band[:, :2])
        if min(band_rough[2]) < cfg.min_rack_fraction * smallest:
            continue  # a few rack-top-high points, too small for a rack
        fit, why = _fit_cluster((rough, band_rough), band, table_z, cfg)
        if fit is None:
            ext = band_rough[2]
            if max(ext) > largest + 2.0 * cfg.rack.size_tolerance_m:
                return RackDetection(
                    DetectStatus.SEVERAL_RACKS,
                    SEVERAL_RACKS.format(detail=f"one rack top of {ext[0] * 1000:.0f} x {ext[1] * 1000:.0f} mm is larger than any rack type (racks touching or overlapping?)"),
                    table_z_world_m=table_z,
                )
            problems.append(f"cluster at ({band[:, 0].mean():.3f}, {band[:, 1].mean():.3f}) m: {why}")
            continue
        if fit.fitness < cfg.rack.min_fitness or fit.rmse_m > cfg.rack.max_rmse_m:
            return RackDetection(
                DetectStatus.POOR_FIT,
                POOR_FIT.format(
                    rack_type=fit.rack_type.name, x=fit.T_world_rack[0, 3], y=fit.T_world_rack[1, 3],
                    detail=f"fitness {fit.fitness:.2f} (min {cfg.rack.min_fitness:.2f}), rmse {fit.rmse_m * 1000:.2f} mm (max {cfg.rack.max_rmse_m * 1000:.2f})",
                ),
                racks=(fit,),
                table_z_world_m=table_z,
            )
        fits.append(fit)
    if not fits:
        detail = "; ".join(problems) if problems else f"{n_clusters} cluster(s) above the table, none rack-sized"
        status = DetectStatus.POOR_FIT if problems else DetectStatus.NO_RACK
        text = NO_RACK.format(detail=detail) if status is DetectStatus.NO_RACK else f"no rack fits: {detail}"
        return RackDetection(status, text, table_z_world_m=table_z)
    if len(fits) > cfg.rack.max_racks:
        return RackDetection(
            DetectStatus.SEVERAL_RACKS,
            SEVERAL_RACKS.format(detail=f"{len(fits)} racks seen, at most {cfg.rack.max_racks} expected (rack.max_racks)"),
            racks=tuple(fits),
            table_z_world_m=table_z,
        )
    return RackDetection(DetectStatus.OK, "", racks=tuple(fits), table_z_world_m=table_z, points_world=on_table)
