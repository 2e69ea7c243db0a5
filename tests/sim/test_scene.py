"""Scene files: the shipped scenes load; every bad scene stops with one line naming the problem."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.config import config_dir
from tube_common.errors import SceneError
from yumi_sim.scene import load_scene, parse_scene, rack_corners_world_m, rotation_from_rpy

GOOD = """
racks:
  - name: main
    rack_type: rack_5x10
    pose: {xyz: [0.40, 0.0, 0.0], rpy: [0.0, 0.0, -1.5707963]}
    state: |
      1 . 2 . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . 1
tube_types: {"1": blue_cap_16x100, "2": red_cap_13x75}
"""


def test_default_scene_is_one_mixed_rack_in_front_of_the_robot():
    scene = load_scene(config_dir() / "scenes" / "default.yaml")
    assert len(scene.racks) == 1
    rack = scene.racks[0]
    assert (rack.rack_type.rows, rack.rack_type.cols) == (5, 10)
    assert 12 <= scene.n_tubes <= 20
    assert len({ch for _, _, ch in rack.tubes()}) >= 3
    assert rack.goal is not None
    assert rack.xyz_world_m[0] > 0.25 and abs(rack.xyz_world_m[1]) < 0.05  # in front, centred


def test_separation_scene_has_a_source_and_an_empty_target():
    scene = load_scene(config_dir() / "scenes" / "separation.yaml")
    source, target = scene.rack("source"), scene.rack("target")
    assert list(target.tubes()) == [] and len(list(source.tubes())) > 0
    assert set("".join(source.goal)) == {"1"} and set("".join(target.goal)) == {"2"}


def test_a_good_scene_parses_with_poses_and_types():
    scene = parse_scene(GOOD, "good.yaml")
    rack = scene.racks[0]
    assert rack.xyz_world_m == (0.40, 0.0, 0.0)
    assert list(rack.tubes()) == [(0, 0, "1"), (0, 2, "2"), (4, 9, "1")]
    assert scene.tube_types["2"].name == "red_cap_13x75"
    assert rack.goal is None


# (what is wrong, how to break GOOD, words the one-line message must contain)
BAD = [
    ("unknown tube type", lambda s: s.replace("1 . 2 .", "1 . 3 ."), ["unknown tube type '3'", "row 0 col 2"]),
    ("unknown tube type name", lambda s: s.replace("red_cap_13x75", "green_cap_1x1"), ["unknown tube type 'green_cap_1x1'"]),
    ("grid does not match", lambda s: s.replace("      . . . . . . . . . 1\n", ""), ["4x10", "5x10"]),
    ("row too long", lambda s: s.replace(". . . . . . . . . 1", ". . . . . . . . . 1 ."), ["row 4", "11 holes"]),
    ("inside the table", lambda s: s.replace("[0.40, 0.0, 0.0]", "[0.40, 0.0, -0.02]"), ["inside the table"]),
    ("floating", lambda s: s.replace("[0.40, 0.0, 0.0]", "[0.40, 0.0, 0.05]"), ["float"]),
    ("out of reach", lambda s: s.replace("[0.40, 0.0, 0.0]", "[0.62, 0.0, 0.0]"), ["out of reach", "workspace"]),
    ("off the table", lambda s: s.replace("[0.40, 0.0, 0.0]", "[0.40, 0.62, 0.0]"), ["off the table"]),
    ("tilted", lambda s: s.replace("rpy: [0.0, 0.0, -1.5707963]", "rpy: [0.3, 0.0, 0.0]"), ["inside the table"]),
    ("missing pose", lambda s: s.replace("    pose: {xyz: [0.40, 0.0, 0.0], rpy: [0.0, 0.0, -1.5707963]}\n", ""), ["missing 'pose'"]),
    ("bad pose", lambda s: s.replace("[0.40, 0.0, 0.0]", "[0.40, 0.0]"), ["pose.xyz", "3 numbers"]),
    ("missing rack type", lambda s: s.replace("    rack_type: rack_5x10\n", ""), ["missing 'rack_type'"]),
    ("malformed YAML", lambda s: s.replace("tube_types: {", "tube_types: {{"), ["malformed YAML"]),
    ("not a mapping", lambda s: "- just\n- a list\n", ["expected a mapping"]),
]


@pytest.mark.parametrize("what,break_it,words", BAD, ids=[b[0] for b in BAD])
def test_each_bad_scene_gives_one_line_naming_the_problem(what, break_it, words):
    with pytest.raises(SceneError) as info:
        parse_scene(break_it(GOOD), "bad.yaml")
    message = str(info.value)
    assert "\n" not in message, what
    assert message.startswith("bad.yaml"), message
    for word in words:
        assert word in message, (what, message)


def test_overlapping_racks_are_refused():
    two = GOOD.replace("tube_types:", """  - name: other
    rack_type: rack_5x6
    pose: {xyz: [0.42, 0.05, 0.0], rpy: [0.0, 0.0, 0.0]}
    state: |
      . . . . . .
      . . . . . .
      . . . . . .
      . . . . . .
      . . . . . .
tube_types:""")
    with pytest.raises(SceneError, match="racks 'main' and 'other' overlap"):
        parse_scene(two, "two.yaml")
    apart = two.replace("[0.42, 0.05, 0.0]", "[0.42, 0.2, 0.0]")
    assert [r.name for r in parse_scene(apart, "two.yaml").racks] == ["main", "other"]


def test_tubes_wider_than_the_holes_are_refused(monkeypatch):
    from tube_common.config import load_rack_types
    from yumi_sim import scene as scene_mod

    narrow = dataclasses.replace(load_rack_types()["rack_5x10"], pitch_x_m=0.016)  # 14.6 mm holes
    monkeypatch.setattr(scene_mod, "load_rack_types", lambda: {"rack_5x10": narrow})
    with pytest.raises(SceneError, match="blue_cap_16x100.*does not fit"):
        parse_scene(GOOD, "narrow.yaml")


def test_unreadable_file_is_one_line(tmp_path):
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "missing.yaml")


@settings(max_examples=50, deadline=None, derandomize=True)
@given(rpy=st.tuples(*[st.floats(-math.pi, math.pi)] * 3))
def test_rotation_from_rpy_is_a_rotation_matching_pybullet(rpy):
    import pybullet as pb

    R = rotation_from_rpy(rpy)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R, np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler(rpy))).reshape(3, 3), atol=1e-9)


def test_rack_corners_span_the_rack_size():
    scene = parse_scene(GOOD)
    rack = scene.racks[0]
    c = rack_corners_world_m(rack.rack_type, rack.T_world_rack())
    # yaw -90 deg: the rack's length (x) lies along world y
    assert np.ptp(c[:, 1]) == pytest.approx(rack.rack_type.size_x_m)
    assert np.ptp(c[:, 0]) == pytest.approx(rack.rack_type.size_y_m)
    assert c[:, 2].min() == pytest.approx(0.0) and c[:, 2].max() == pytest.approx(rack.rack_type.height_m)
