"""Tubes outside the holes and other objects: what is left of a scan once racks and standing tubes are explained.

ROS-free. Issue 7: "tubes that end up on the table or in an unexpected hole are found and
reported, never silently ignored". After :func:`tube_vision.rack_detect.detect_racks` has fitted
the racks, every point above the table (and below the rack-detection ceiling, which keeps an arm
above the rack out) is explained as

* the table (already removed), or a fitted rack: inside its box grown by ``loose.rack_margin_m``
  and at most that much above its top;
* a tube standing in a hole: points over the rack top, assigned to the nearest hole, whose column
  tops out within ``loose.standing_cap_tolerance_m`` of some tube type's cap top;
* otherwise it is left over. The left-over points are clustered (voxel downsample, DBSCAN in 3D);
  clusters of fewer than ``loose.min_points`` cloud points are noise (stray points, reflections).

Each remaining cluster is measured in its principal axes in the plane: length, width and top above
what it lies on (the table, or the top of the rack it lies over). One that is as long as a tube
(shortest..longest configured tube height, +- ``length_tolerance_m``), as wide as one (thinnest
diameter..widest cap, +- ``width_tolerance_m``) and low (its top at most the widest cap diameter
+ ``height_tolerance_m`` above its support) is a :class:`LooseTube`; everything else is an
:class:`UnexpectedObject`. Nothing is dropped silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from tube_common.config import RackType
from tube_vision.config import VisionConfig
from tube_vision.geometry import invert_transform, transform_points, wrap_angle
from tube_vision.rack_detect import rack_ceiling_m

__all__ = ["LooseTube", "UnexpectedObject", "LooseDetection", "find_loose_objects", "rack_ceiling_m"]


@dataclass(frozen=True)
class LooseTube:
    """A tube lying outside the holes.

    Attributes:
        xyz_world_m: centre of the tube's axis in the world [m].
        yaw_rad: direction of its axis about the vertical [rad]; from the bottom to the cap when
            ``cap_end_known``, else wrapped to (-pi/2, pi/2].
        cap_end_known: True when the denser (opaque cap) end was clearly one of the two.
        length_m: measured length [m]; width_m: measured width [m]; top_m: its top above the support [m].
        type_char: the tube type whose height matches the length (``loose.type_length_tolerance_m``),
            None when the size does not say.
        on: ``"table"`` or the name of the rack whose top it lies on (filled in by recognition; the
            detector gives the index ``"rack:<i>"`` of the fit).
        n_points: cloud points of the cluster.
        upright: True for a tube standing on the table or a rack top outside any hole (then
            ``length_m`` is its height, ``yaw_rad`` 0 and ``xyz_world_m`` its centre).
    """

    xyz_world_m: tuple[float, float, float]
    yaw_rad: float
    cap_end_known: bool
    length_m: float
    width_m: float
    top_m: float
    type_char: str | None
    on: str
    n_points: int
    upright: bool = False

    @property
    def bottom_xyz_world_m(self) -> tuple[float, float, float] | None:
        """Centre of the tube's bottom [m] (as ``yumi_sim`` ground truth lists loose tubes); None unless ``cap_end_known``."""
        if self.upright:
            x, y, z = self.xyz_world_m
            return (x, y, z - self.length_m / 2.0)
        if not self.cap_end_known:
            return None
        h = self.length_m / 2.0
        x, y, z = self.xyz_world_m
        return (x - h * math.cos(self.yaw_rad), y - h * math.sin(self.yaw_rad), z)

    def to_dict(self) -> dict[str, Any]:
        """The state-YAML entry (metres, radians; type ``"1"`` or None; ``bottom_xyz`` None when the cap end is unknown).

        ``{xyz, yaw_rad, length_m, type, on, bottom_xyz, upright}``.
        """
        bottom = self.bottom_xyz_world_m
        return {
            "xyz": [round(float(v), 4) for v in self.xyz_world_m],
            "yaw_rad": round(float(self.yaw_rad), 4),
            "length_m": round(float(self.length_m), 4),
            "type": self.type_char,
            "on": self.on,
            "bottom_xyz": None if bottom is None else [round(float(v), 4) for v in bottom],
            "upright": self.upright,
        }

    def describe(self) -> str:
        """One phrase, e.g. ``type 1 (100 mm) on the table at (0.300, 0.150) m``."""
        kind = f"type {self.type_char}" if self.type_char else "unknown type"
        if self.upright:
            kind += " upright"
        where = "the table" if self.on == "table" else f"rack {self.on}"
        x, y, _ = self.xyz_world_m
        return f"{kind} ({self.length_m * 1000:.0f} mm) on {where} at ({x:.3f}, {y:.3f}) m"


@dataclass(frozen=True)
class UnexpectedObject:
    """Something above the table that is neither a rack, a standing tube nor a lying tube.

    Attributes:
        center_xyz_world_m: centre of its points' box in the world [m].
        size_m: (length, width, height above its support) [m] in its principal axes.
        yaw_rad: direction of its length about the vertical [rad], in (-pi/2, pi/2].
        on: ``"table"`` or the rack it is over.
        n_points: cloud points of the cluster.
        hole: (row, col) when it is one tube's footprint over that hole of the rack ``on``: a tube
            sticking out of its hole (not seated), else None.
    """

    center_xyz_world_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float
    on: str
    n_points: int
    hole: tuple[int, int] | None = None

    def to_dict(self) -> dict:
        """Plain values for the state YAML's ``unexpected_objects`` (units in the keys)."""
        return {
            "xyz": [round(float(v), 4) for v in self.center_xyz_world_m],
            "size_m": [round(float(v), 4) for v in self.size_m],
            "yaw_rad": round(float(self.yaw_rad), 4),
            "on": self.on,
            "hole": list(self.hole) if self.hole is not None else None,
            "what": self.describe(),
        }

    def describe(self) -> str:
        """One phrase, e.g. ``40 x 30 x 25 mm at (0.600, -0.200) m``."""
        x, y, _ = self.center_xyz_world_m
        a, b, c = (v * 1000 for v in self.size_m)
        where = "" if self.on == "table" else f" over rack {self.on}"
        if self.hole is not None:
            where = f" over hole ({self.hole[0]}, {self.hole[1]}) of rack {self.on} (a tube not seated?)"
        return f"{a:.0f} x {b:.0f} x {c:.0f} mm at ({x:.3f}, {y:.3f}) m{where}"


@dataclass(frozen=True)
class LooseDetection:
    """Result of :func:`find_loose_objects`: loose tubes and unexpected objects, and the noise clusters dropped."""

    tubes: tuple[LooseTube, ...] = ()
    unexpected: tuple[UnexpectedObject, ...] = ()
    n_noise_clusters: int = 0


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.array(points, dtype=np.float64, order="C"))
    return cloud


def _explain_rack(pts_rack: np.ndarray, rack: RackType, cfg: VisionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Masks over points in one rack's frame: (belongs to the rack or a tube standing in it, lies over its footprint)."""
    m = cfg.loose.rack_margin_m
    x, y, z = pts_rack[:, 0], pts_rack[:, 1], pts_rack[:, 2]
    inside = (np.abs(x) <= rack.size_x_m / 2.0 + m) & (np.abs(y) <= rack.size_y_m / 2.0 + m)
    body = inside & (z <= rack.height_m + m)
    over = inside & ~body
    explained = body.copy()
    if over.any():
        col = np.clip(np.round(x[over] / rack.pitch_x_m + (rack.cols - 1) / 2.0), 0, rack.cols - 1).astype(int)
        row = np.clip(np.round((rack.rows - 1) / 2.0 - y[over] / rack.pitch_y_m), 0, rack.rows - 1).astype(int)
        hole = row * rack.cols + col
        zo = z[over]
        caps = np.array([rack.base_m + t.height_m for t in cfg.tube_types.values()])
        standing_hole = np.zeros(rack.rows * rack.cols, dtype=bool)
        order = np.lexsort((-zo, hole))  # by hole, highest first
        hs, zs = hole[order], zo[order]
        starts = np.flatnonzero(np.r_[True, hs[1:] != hs[:-1]])
        ends = np.r_[starts[1:], len(hs)]
        for s, e in zip(starts, ends):
            if e - s < 3:
                continue
            top = zs[s + 2]  # the third highest point: one or two stray points do not decide
            standing_hole[hs[s]] = bool(np.any(np.abs(caps - top) <= cfg.loose.standing_cap_tolerance_m))
        idx = np.flatnonzero(over)
        explained[idx[standing_hole[hole]]] = True
    return explained, inside


def _tube_type(length_m: float, cfg: VisionConfig) -> str | None:
    tol = cfg.loose.type_length_tolerance_m
    near = [ch for ch, t in cfg.tube_types.items() if abs(t.height_m - length_m) <= tol]
    return near[0] if len(near) == 1 else None


def _measure(points: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Principal axis angle [rad], sorted projections along it and across it, and the axis unit vector."""
    xy = points[:, :2]
    mean = xy.mean(axis=0)
    if len(xy) >= 3:
        w, v = np.linalg.eigh(np.cov((xy - mean).T))
        axis = v[:, int(np.argmax(w))]
    else:
        axis = np.array([1.0, 0.0])
    theta = math.atan2(axis[1], axis[0])
    along = (xy - mean) @ axis
    across = (xy - mean) @ np.array([-axis[1], axis[0]])
    return theta, along, across, axis


def _trimmed_range(values: np.ndarray, k: int = 2) -> tuple[float, float]:
    """(low, high) without the ``k`` most extreme values at each end (a stray point does not stretch a size)."""
    s = np.sort(values)
    k = min(k, (len(s) - 1) // 2)
    return float(s[k]), float(s[len(s) - 1 - k])


def _end_range(values: np.ndarray, k: int = 2, m: int = 10) -> tuple[float, float]:
    """(low, high) of sparse samples of an interval, each end corrected for sampling.

    The ``k`` extreme values at each end are dropped (stray points), then each end is pushed out
    by ``k + 1`` times the mean spacing of the next ``m`` samples there: for points scattered
    evenly along the interval that is the expected distance from the (k+1)-th point to the true
    end (a sparse transparent body end would otherwise come out millimetres short).
    """
    s = np.sort(values)
    n = len(s)
    if n < 2 * (k + m) + 2:
        return _trimmed_range(values, k)
    lo = s[k] - (k + 1) * (s[k + m] - s[k]) / m
    hi = s[n - 1 - k] + (k + 1) * (s[n - 1 - k] - s[n - 1 - k - m]) / m
    return float(lo), float(hi)


@dataclass(frozen=True)
class _TubeShape:
    """What a lying tube measures: length, width and top ranges [m] over the configured types."""

    min_len: float
    max_len: float
    min_w: float
    max_w: float
    max_top: float

    @staticmethod
    def of(cfg: VisionConfig) -> "_TubeShape":
        lc = cfg.loose
        types = list(cfg.tube_types.values())
        widest = max(max(t.diameter_m, t.cap_diameter_m) for t in types)
        return _TubeShape(
            min_len=min(t.height_m for t in types) - lc.length_tolerance_m,
            max_len=max(t.height_m for t in types) + lc.length_tolerance_m,
            min_w=min(t.diameter_m for t in types) - lc.width_tolerance_m,
            max_w=widest + lc.width_tolerance_m,
            max_top=widest + lc.height_tolerance_m,
        )

    def fits(self, length: float, width: float, top: float) -> bool:
        """Lying-tube shape: length, width and top above the support [m] within the ranges."""
        return self.min_len <= length <= self.max_len and self.min_w <= width <= self.max_w and top <= self.max_top


def _support(on_rack: np.ndarray, racks: Sequence[tuple[RackType, np.ndarray]], table_z: float) -> tuple[int, float]:
    """(rack index or -1, support height [m]): the rack most of the points are over, else the table."""
    if len(racks) and len(on_rack):
        votes = np.bincount(on_rack[on_rack >= 0], minlength=len(racks))
        if votes.max() * 2 > len(on_rack):
            ri = int(np.argmax(votes))
            rack, T = racks[ri]
            return ri, float(np.asarray(T)[2, 3]) + rack.height_m
    return -1, table_z


def _size(cluster: np.ndarray, support_z: float) -> tuple[float, float, float, float, np.ndarray, np.ndarray, tuple[float, float], tuple[float, float]]:
    """length, width, top above the support [m], axis angle, axis, projections along it and the (low, high) ranges."""
    theta, along, across, axis = _measure(cluster)
    a = _end_range(along, k=0)
    b = _trimmed_range(across)
    top = float(np.percentile(cluster[:, 2], 97.0)) - support_z
    return a[1] - a[0], b[1] - b[0], top, theta, axis, along, a, b


def _merge_fragments(members: list[np.ndarray], pts: np.ndarray, on_rack: np.ndarray, racks, table_z: float,
                     shape: _TubeShape, gap_m: float) -> list[np.ndarray]:
    """Join clusters that are pieces of one lying tube (a sparse transparent body split by a gap).

    Two clusters within ``gap_m`` of each other, neither of which is tube-shaped alone, are joined
    when together they are; repeated until nothing joins.
    """
    def tube_like(idx: np.ndarray) -> bool:
        _, z = _support(on_rack[idx], racks, table_z)
        length, width, top, *_ = _size(pts[idx], z)
        return shape.fits(length, width, top)

    tiny = [m for m in members if 0 < len(m) < 3]  # one or two points: noise, never a fragment
    items = [m for m in members if len(m) >= 3]
    alone = [tube_like(m) for m in items]
    changed = True
    while changed and len(items) > 1:
        changed = False
        trees = [cKDTree(pts[m]) for m in items]
        for i in range(len(items)):
            if alone[i]:
                continue
            for j in range(i + 1, len(items)):
                if alone[j]:
                    continue
                d, _ = trees[j].query(pts[items[i]], k=1, distance_upper_bound=gap_m)
                if not np.isfinite(d).any():
                    continue
                union = np.concatenate([items[i], items[j]])
                if tube_like(union):
                    items[i] = union
                    alone[i] = True
                    del items[j], alone[j]
                    changed = True
                    break
            if changed:
                break
    return items + tiny


def _measure_cluster(cluster: np.ndarray, on_rack: np.ndarray, racks, labels: Sequence[str], table_z: float,
                     shape: _TubeShape, cfg: VisionConfig) -> LooseTube | UnexpectedObject:
    """One cluster as a lying tube when it has a tube's shape, else as an unexpected object."""
    ri, support_z = _support(on_rack, racks, table_z)
    on = labels[ri] if ri >= 0 else "table"
    length, width, top, theta, axis, along, (a0, a1), (b0, b1) = _size(cluster, support_z)
    centre_xy = cluster[:, :2].mean(axis=0) + axis * (a0 + a1) / 2.0 + np.array([-axis[1], axis[0]]) * (b0 + b1) / 2.0
    if shape.fits(length, width, top):
        # the opaque cap returns far more points than the transparent body: the denser end is the cap
        fifth = length / 5.0
        n_lo = int(np.count_nonzero(along <= a0 + fifth))
        n_hi = int(np.count_nonzero(along >= a1 - fifth))
        cap_known = max(n_lo, n_hi) >= 2 * max(1, min(n_lo, n_hi))
        yaw = wrap_angle(theta + (math.pi if cap_known and n_lo > n_hi else 0.0))
        if not cap_known:
            yaw = _half_turn(yaw)
        return LooseTube(
            xyz_world_m=(float(centre_xy[0]), float(centre_xy[1]), float(support_z + width / 2.0)), yaw_rad=float(yaw),
            cap_end_known=bool(cap_known), length_m=float(length), width_m=float(width), top_m=float(top),
            type_char=_tube_type(length, cfg), on=on, n_points=int(len(cluster)),
        )
    one_footprint = shape.min_w <= width <= length <= shape.max_w
    if one_footprint and ri >= 0:
        hole = _hole_under(centre_xy, *racks[ri])
        if hole is not None:  # over a hole but not explained as seated in it: sticking out
            height = max(top, 0.0)
            return UnexpectedObject(
                center_xyz_world_m=(float(centre_xy[0]), float(centre_xy[1]), float(support_z + height / 2.0)),
                size_m=(float(length), float(width), float(height)), yaw_rad=float(_half_turn(theta)), on=on,
                n_points=int(len(cluster)), hole=hole,
            )
    if one_footprint and shape.min_len <= top <= shape.max_len:
        # a footprint of one tube and a tube's height: a tube standing outside any hole
        return LooseTube(
            xyz_world_m=(float(centre_xy[0]), float(centre_xy[1]), float(support_z + top / 2.0)), yaw_rad=0.0,
            cap_end_known=False, length_m=float(top), width_m=float(width), top_m=float(top),
            type_char=_tube_type(top, cfg), on=on, n_points=int(len(cluster)), upright=True,
        )
    height = max(top, 0.0)
    return UnexpectedObject(
        center_xyz_world_m=(float(centre_xy[0]), float(centre_xy[1]), float(support_z + height / 2.0)),
        size_m=(float(length), float(width), float(height)), yaw_rad=float(_half_turn(theta)), on=on,
        n_points=int(len(cluster)),
    )


def _hole_under(xy_world: np.ndarray, rack: RackType, T_world_rack: np.ndarray) -> tuple[int, int] | None:
    """(row, col) of the rack's hole cell that contains the point (x, y) [m], or None."""
    p = invert_transform(np.asarray(T_world_rack, dtype=float)) @ np.array([xy_world[0], xy_world[1], 0.0, 1.0])
    col = int(round(p[0] / rack.pitch_x_m + (rack.cols - 1) / 2.0))
    row = int(round((rack.rows - 1) / 2.0 - p[1] / rack.pitch_y_m))
    if not (0 <= row < rack.rows and 0 <= col < rack.cols):
        return None
    hx, hy, _ = rack.hole_center_in_rack(row, col)
    if abs(p[0] - hx) > rack.hole_x_m / 2.0 or abs(p[1] - hy) > rack.hole_y_m / 2.0:
        return None
    return row, col


def _half_turn(yaw: float) -> float:
    """An axis direction [rad] wrapped to (-pi/2, pi/2]."""
    yaw = wrap_angle(yaw)
    if yaw <= -math.pi / 2.0:
        return yaw + math.pi
    if yaw > math.pi / 2.0:
        return yaw - math.pi
    return yaw


def find_loose_objects(
    points_world: np.ndarray,
    table_z_world_m: float,
    racks: Sequence[tuple[RackType, np.ndarray]],
    cfg: VisionConfig,
    rack_labels: Sequence[str] | None = None,
) -> LooseDetection:
    """Find what lies outside the racks' holes.

    Args:
        points_world: points (N, 3) [m] in the world, inside the workspace and above the table
            (``RackDetection.points_world``).
        table_z_world_m: table height [m].
        racks: the fitted racks as (rack type, ``T_world_rack`` (4, 4)).
        cfg: vision configuration (``cfg.loose``).
        rack_labels: names for ``on`` (default ``"rack:<i>"``).

    Returns:
        The loose tubes and unexpected objects, each from one cluster of left-over points.
    """
    lc = cfg.loose
    labels = list(rack_labels) if rack_labels is not None else [f"rack:{i}" for i in range(len(racks))]
    pts = np.asarray(points_world, dtype=float)
    if len(pts) == 0:
        return LooseDetection()
    pts = pts[(pts[:, 2] > table_z_world_m + cfg.above_table_min_m) & (pts[:, 2] < table_z_world_m + rack_ceiling_m(cfg))]
    keep = np.ones(len(pts), dtype=bool)
    over_rack = np.full(len(pts), -1)
    for i, (rack, T_world_rack) in enumerate(racks):
        local = transform_points(invert_transform(np.asarray(T_world_rack, dtype=float)), pts)
        explained, inside = _explain_rack(local, rack, cfg)
        keep &= ~explained
        over_rack[inside & (over_rack < 0)] = i
    rest, rest_rack = pts[keep], over_rack[keep]
    if len(rest) < lc.min_points:
        return LooseDetection(n_noise_clusters=int(len(rest) > 0))
    down = np.asarray(_cloud(rest).voxel_down_sample(cfg.voxel_m).points)
    vlabels = np.asarray(_cloud(down).cluster_dbscan(lc.dbscan_eps_m, lc.dbscan_min_points, print_progress=False))
    tree = cKDTree(down)
    _, nearest = tree.query(rest, k=1)
    plabels = vlabels[nearest]
    n_clusters = int(vlabels.max()) + 1 if vlabels.size else 0
    shape = _TubeShape.of(cfg)
    noise = int(np.any(plabels < 0))
    members = [np.flatnonzero(plabels == label) for label in range(n_clusters)]
    members = _merge_fragments(members, rest, rest_rack, racks, table_z_world_m, shape, lc.merge_gap_m)
    tubes: list[LooseTube] = []
    unexpected: list[UnexpectedObject] = []
    for idx in members:
        if len(idx) < lc.min_points:
            noise += 1
            continue
        item = _measure_cluster(rest[idx], rest_rack[idx], racks, labels, table_z_world_m, shape, cfg)
        (tubes if isinstance(item, LooseTube) else unexpected).append(item)
    tubes.sort(key=lambda t: (t.xyz_world_m[0], t.xyz_world_m[1]))
    unexpected.sort(key=lambda u: (u.center_xyz_world_m[0], u.center_xyz_world_m[1]))
    return LooseDetection(tuple(tubes), tuple(unexpected), noise)
