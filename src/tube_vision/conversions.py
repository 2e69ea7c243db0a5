"""Message <-> plain-type conversions for vision (no rospy; only generated message classes).

* :func:`cloud_to_msg` / :func:`msg_to_cloud`: ``sensor_msgs/PointCloud2`` with float32 x, y, z
  (and optional intensity), unorganised (height 1), little-endian.
* :func:`recognition_to_observations`: typed ``tube_arrange/RackObservation`` list.
* :func:`recognition_markers`: rviz ``visualization_msgs/MarkerArray`` (DELETEALL first, then the
  rack outline, tubes coloured by type, unknown holes grey), stable namespaces and ids.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from tube_common.errors import ProtocolError
from tube_vision.geometry import make_transform, quaternion_from_matrix

__all__ = [
    "cloud_to_msg",
    "msg_to_cloud",
    "recognition_to_observations",
    "recognition_markers",
    "MARKER_NAMESPACES",
]

MARKER_NAMESPACES = ("rack_outline", "tubes", "unknown", "labels")
_UNKNOWN_RGBA = (0.5, 0.5, 0.5, 0.8)
_LOOSE_UNKNOWN_RGBA = (1.0, 0.55, 0.0, 0.9)  # a loose tube of unknown type
_UNEXPECTED_RGBA = (0.9, 0.1, 0.9, 0.5)
_EMPTY_HOLE_RGBA = (0.2, 0.8, 0.2, 0.25)


def cloud_to_msg(points: np.ndarray, frame_id: str, stamp: Any, intensity: np.ndarray | None = None) -> Any:
    """A ``sensor_msgs/PointCloud2`` from points (N, 3) [m] (and optional intensity (N,)).

    Args:
        points: (N, 3) array, any float dtype (written as float32).
        frame_id: the frame the points are in (the sensor's optical frame).
        stamp: a ``rospy.Time`` / ``genpy.Time``.
        intensity: optional (N,) values written as a fourth float32 field.
    """
    from sensor_msgs.msg import PointCloud2, PointField

    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate("xyz")]
    data = pts
    if intensity is not None:
        inten = np.asarray(intensity, dtype=np.float32).reshape(-1, 1)
        if len(inten) != len(pts):
            raise ProtocolError(f"cloud_to_msg: {len(inten)} intensities for {len(pts)} points")
        fields.append(PointField(name="intensity", offset=12, datatype=PointField.FLOAT32, count=1))
        data = np.hstack([pts, inten])
    msg = PointCloud2()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.height = 1
    msg.width = len(pts)
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = 4 * data.shape[1]
    msg.row_step = msg.point_step * len(pts)
    msg.is_dense = bool(np.all(np.isfinite(pts)))
    msg.data = np.ascontiguousarray(data, dtype="<f4").tobytes()
    return msg


def msg_to_cloud(msg: Any) -> np.ndarray:
    """Points (N, 3) float32 [m] of a ``sensor_msgs/PointCloud2`` with float32 x, y, z fields.

    Non-finite points are kept (recognition decides what to do with them).

    Raises:
        ProtocolError: the message lacks float32 x/y/z fields or its sizes are inconsistent.
    """
    from sensor_msgs.msg import PointField

    offsets = {}
    for f in msg.fields:
        if f.name in ("x", "y", "z"):
            if f.datatype != PointField.FLOAT32 or f.count != 1:
                raise ProtocolError(f"point cloud field {f.name!r} is not a single float32")
            offsets[f.name] = f.offset
    if set(offsets) != {"x", "y", "z"}:
        raise ProtocolError(f"point cloud lacks x, y, z fields (has {', '.join(f.name for f in msg.fields) or 'none'})")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    raw = bytes(msg.data)
    if n == 0:
        return np.zeros((0, 3), dtype=np.float32)
    if step < 12 or len(raw) < n * step:
        raise ProtocolError(f"point cloud data has {len(raw)} bytes, expected {n} points x {step} bytes")
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    buf = np.frombuffer(raw, dtype=np.uint8, count=n * step).reshape(n, step)
    out = np.empty((n, 3), dtype=np.float32)
    for i, name in enumerate("xyz"):
        o = offsets[name]
        out[:, i] = buf[:, o : o + 4].copy().view(dtype).reshape(-1)
    return out


def _pose_msg(T: np.ndarray) -> Any:
    from geometry_msgs.msg import Pose

    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    q = quaternion_from_matrix(T)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
    return pose


def recognition_to_observations(rec: Any) -> list[Any]:
    """``tube_arrange/RackObservation`` for every rack of a :class:`tube_vision.recognise.Recognition`."""
    from tube_arrange.msg import RackObservation

    out = []
    for r in rec.racks:
        out.append(
            RackObservation(
                name=r.name,
                rack_type=r.rack_type,
                pose_world=_pose_msg(r.T_world_rack),
                fit_score=float(r.fit_score),
                fit_rmse_m=float(r.fit_rmse_m),
                rows=list(r.rows),
                confidence=[float(c) for row in r.confidence for c in row],
            )
        )
    return out


def _color(rgba: tuple[float, float, float, float]) -> Any:
    from std_msgs.msg import ColorRGBA

    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def recognition_markers(rec: Any, rack_types: Mapping[str, Any], tube_types: Mapping[str, Any], frame_id: str, stamp: Any) -> Any:
    """rviz markers of a recognition.

    Namespaces: ``rack_outline`` (id = rack index), ``tubes`` (id = rack index * 1000 + hole
    index, a cylinder of the tube's size in its cap colour), ``unknown`` (grey cube per unknown
    hole, same ids), ``loose_tubes`` (id = index in ``rec.loose_tubes``: a lying cylinder of the
    measured length, in the cap colour of its type, orange when the type is unknown) and
    ``unexpected`` (id = index in ``rec.unexpected_objects``: a translucent magenta box of the
    measured size). The array starts with a DELETEALL marker so that stale markers vanish.

    Args:
        rec: a :class:`tube_vision.recognise.Recognition`.
        rack_types: rack type name -> ``RackType``.
        tube_types: tube type name -> ``TubeType``.
        frame_id: the world frame name.
        stamp: header stamp.
    """
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    arr = MarkerArray()
    clear = Marker()
    clear.header.frame_id = frame_id
    clear.header.stamp = stamp
    clear.action = Marker.DELETEALL
    arr.markers.append(clear)
    for i, r in enumerate(rec.racks):
        rt = rack_types[r.rack_type]
        T = np.asarray(r.T_world_rack)
        outline = Marker()
        outline.header.frame_id, outline.header.stamp = frame_id, stamp
        outline.ns, outline.id, outline.type, outline.action = "rack_outline", i, Marker.LINE_STRIP, Marker.ADD
        outline.pose.orientation.w = 1.0
        outline.scale.x = 0.002
        outline.color = _color((0.1, 0.9, 0.1, 1.0))
        hx, hy = rt.size_x_m / 2.0, rt.size_y_m / 2.0
        for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)):
            p = T @ np.array([x, y, rt.height_m, 1.0])
            outline.points.append(Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))
        arr.markers.append(outline)
        for row in range(rt.rows):
            for col in range(rt.cols):
                label = r.labels[row][col]
                ch = r.rows[row][col]
                if ch == ".":
                    continue
                hole = np.array([*rt.hole_center_in_rack(row, col), 1.0])
                m = Marker()
                m.header.frame_id, m.header.stamp = frame_id, stamp
                m.id = i * 1000 + row * rt.cols + col
                m.action = Marker.ADD
                m.pose = _pose_msg(T)
                if ch == "?":
                    m.ns, m.type = "unknown", Marker.CUBE
                    m.scale.x, m.scale.y, m.scale.z = rt.hole_x_m, rt.hole_y_m, 0.01
                    centre = T @ (hole + np.array([0.0, 0.0, rt.height_m - rt.base_m, 0.0]))
                    m.color = _color(_UNKNOWN_RGBA)
                else:
                    tube = tube_types[label]
                    m.ns, m.type = "tubes", Marker.CYLINDER
                    m.scale.x = m.scale.y = tube.cap_diameter_m
                    m.scale.z = tube.height_m
                    centre = T @ (hole + np.array([0.0, 0.0, tube.height_m / 2.0, 0.0]))
                    m.color = _color(tube.cap_rgba)
                m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in centre[:3])
                arr.markers.append(m)
    by_char = {ch: tube_types[name] for ch, name in dict(getattr(rec, "tube_types", {})).items() if name in tube_types}
    for k, t in enumerate(getattr(rec, "loose_tubes", ())):
        m = Marker()
        m.header.frame_id, m.header.stamp = frame_id, stamp
        m.ns, m.id, m.type, m.action = "loose_tubes", k, Marker.CYLINDER, Marker.ADD
        # a marker cylinder's axis is its z: turn z onto the tube's axis (pitch 90 deg, then the yaw)
        T = make_transform(t.xyz_world_m, (0.0, 0.0, t.yaw_rad)) @ make_transform((0.0, 0.0, 0.0), (0.0, math.pi / 2.0, 0.0))
        m.pose = _pose_msg(T)
        m.scale.x = m.scale.y = max(t.width_m, 0.005)
        m.scale.z = t.length_m
        tube = by_char.get(t.type_char) if t.type_char else None
        m.color = _color(tube.cap_rgba if tube is not None else _LOOSE_UNKNOWN_RGBA)
        arr.markers.append(m)
    for k, u in enumerate(getattr(rec, "unexpected_objects", ())):
        m = Marker()
        m.header.frame_id, m.header.stamp = frame_id, stamp
        m.ns, m.id, m.type, m.action = "unexpected", k, Marker.CUBE, Marker.ADD
        m.pose = _pose_msg(make_transform(u.center_xyz_world_m, (0.0, 0.0, u.yaw_rad)))
        m.scale.x, m.scale.y, m.scale.z = (max(float(v), 0.002) for v in u.size_m)
        m.color = _color(_UNEXPECTED_RGBA)
        arr.markers.append(m)
    return arr
