"""PointCloud2 <-> numpy, typed observations and rviz markers (message classes only, no master)."""

from __future__ import annotations

import math

import genpy
import numpy as np
import pytest

from tube_common.config import load_rack_types, load_tube_types
from tube_common.errors import ProtocolError
from tube_vision.conversions import cloud_to_msg, msg_to_cloud, recognition_markers, recognition_to_observations
from tube_vision.geometry import make_transform, quaternion_from_matrix
from tube_vision.recognise import RackRecognition, Recognition, RecognitionStatus


def test_cloud_round_trip_keeps_every_point_and_nan():
    pts = np.random.default_rng(0).normal(size=(1000, 3)).astype(np.float32)
    pts[5] = np.nan
    msg = cloud_to_msg(pts, "phoxi_optical", genpy.Time(3, 4), intensity=np.ones(1000))
    assert msg.header.frame_id == "phoxi_optical" and msg.width == 1000 and msg.height == 1
    assert [f.name for f in msg.fields] == ["x", "y", "z", "intensity"] and msg.point_step == 16
    assert not msg.is_dense
    back = msg_to_cloud(msg)
    assert back.shape == (1000, 3)
    assert np.array_equal(np.isnan(back), np.isnan(pts))
    ok = ~np.isnan(pts).any(axis=1)
    assert np.array_equal(back[ok], pts[ok])
    # the serialised message decodes to the same cloud
    from io import BytesIO

    from sensor_msgs.msg import PointCloud2

    buf = BytesIO()
    msg.serialize(buf)
    again = PointCloud2()
    again.deserialize(buf.getvalue())
    assert np.array_equal(msg_to_cloud(again)[ok], pts[ok])


def test_empty_cloud_message():
    msg = cloud_to_msg(np.zeros((0, 3)), "phoxi_optical", genpy.Time(0))
    assert msg_to_cloud(msg).shape == (0, 3)


def test_malformed_cloud_messages():
    msg = cloud_to_msg(np.zeros((10, 3)), "f", genpy.Time(0))
    msg.fields = msg.fields[:2]
    with pytest.raises(ProtocolError, match="lacks x, y, z"):
        msg_to_cloud(msg)
    msg = cloud_to_msg(np.zeros((10, 3)), "f", genpy.Time(0))
    msg.data = msg.data[:50]
    with pytest.raises(ProtocolError, match="bytes"):
        msg_to_cloud(msg)
    with pytest.raises(ProtocolError, match="intensities"):
        cloud_to_msg(np.zeros((10, 3)), "f", genpy.Time(0), intensity=np.zeros(3))


def _recognition():
    T = make_transform((0.4, 0.01, 0.0), (0.0, 0.0, -1.5))
    rows = ("1.2.3.....", "?.........", "..........", "..........", ".........3")
    conf = tuple(tuple(0.5 if ch == "?" else 0.99 for ch in row) for row in rows)
    names = {"1": "blue_cap_16x100", "2": "red_cap_13x75", "3": "purple_cap_15x90", ".": "empty", "?": "red_cap_13x75"}
    labels = tuple(tuple(names[ch] for ch in row) for row in rows)
    rack = RackRecognition("main", "rack_5x10", T, 0.98, 0.0003, False, rows, conf, labels)
    return Recognition(RecognitionStatus.OK, "1 hole(s) unknown", (rack,), {"1": "blue_cap_16x100"})


def test_typed_observation():
    (obs,) = recognition_to_observations(_recognition())
    assert obs.name == "main" and obs.rack_type == "rack_5x10"
    assert obs.rows[1] == "?........."
    assert len(obs.confidence) == 50 and math.isclose(obs.confidence[10], 0.5)
    q = quaternion_from_matrix(_recognition().racks[0].T_world_rack)
    assert math.isclose(obs.pose_world.orientation.w, q[3]) and math.isclose(obs.pose_world.position.x, 0.4)


def test_markers_delete_all_first_then_stable_ids():
    from visualization_msgs.msg import Marker

    arr = recognition_markers(_recognition(), load_rack_types(), load_tube_types(), "world", genpy.Time(1))
    assert arr.markers[0].action == Marker.DELETEALL
    by_ns = {}
    for m in arr.markers[1:]:
        by_ns.setdefault(m.ns, []).append(m)
    assert set(by_ns) == {"rack_outline", "tubes", "unknown"}
    assert len(by_ns["rack_outline"][0].points) == 5
    assert sorted(m.id for m in by_ns["tubes"]) == [0, 2, 4, 49]
    assert [m.id for m in by_ns["unknown"]] == [10]
    unknown = by_ns["unknown"][0]
    assert unknown.color.r == unknown.color.g == unknown.color.b  # grey
    red = next(m for m in by_ns["tubes"] if m.id == 2)
    assert red.color.r > 0.8 and red.color.g < 0.2  # coloured by the tube type's cap
    again = recognition_markers(_recognition(), load_rack_types(), load_tube_types(), "world", genpy.Time(2))
    assert [(m.ns, m.id) for m in again.markers] == [(m.ns, m.id) for m in arr.markers]


def test_markers_show_loose_tubes_and_unexpected_objects():
    import dataclasses

    from visualization_msgs.msg import Marker

    from tube_vision.loose import LooseTube, UnexpectedObject

    lying = LooseTube((0.3, 0.15, 0.008), 0.3, True, 0.1, 0.016, 0.016, "1", "table", 700)
    unknown = LooseTube((0.5, -0.1, 0.063), 1.2, False, 0.08, 0.015, 0.015, None, "main", 400)
    box = UnexpectedObject((0.28, -0.22, 0.015), (0.05, 0.035, 0.03), 0.4, "table", 3000)
    rec = dataclasses.replace(_recognition(), loose_tubes=(lying, unknown), unexpected_objects=(box,))
    arr = recognition_markers(rec, load_rack_types(), load_tube_types(), "world", genpy.Time(1))
    assert arr.markers[0].action == Marker.DELETEALL
    loose = [m for m in arr.markers if m.ns == "loose_tubes"]
    assert [m.id for m in loose] == [0, 1] and all(m.type == Marker.CYLINDER for m in loose)
    m0 = loose[0]
    assert math.isclose(m0.scale.z, 0.1) and math.isclose(m0.pose.position.x, 0.3)
    # the cylinder's axis (marker z) lies along the tube's yaw, horizontal
    q = m0.pose.orientation
    x, y, z, w = q.x, q.y, q.z, q.w
    axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    assert np.allclose(axis, [math.cos(0.3), math.sin(0.3), 0.0], atol=1e-6)
    assert m0.color.b > 0.8  # type 1: blue cap
    assert loose[1].color.r == 1.0 and loose[1].color.g < 0.6  # unknown type: orange
    (cube,) = [m for m in arr.markers if m.ns == "unexpected"]
    assert cube.type == Marker.CUBE and cube.id == 0 and math.isclose(cube.scale.z, 0.03)
