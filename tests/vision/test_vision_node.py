"""tube-vision-node against a real roscore, fed real rendered clouds over GetPointCloud."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from rosutil import python, start_process, stop_process
from tube_common.problem import parse_problem
from tube_vision.conversions import cloud_to_msg

from conftest import placement, scan_world

pytestmark = pytest.mark.ros

CLOUD_SERVICE = "/test_vision/get_point_cloud"


class CloudSource:
    """A GetPointCloud service in the test process serving whatever cloud the test sets."""

    def __init__(self, rospy):
        from tube_arrange.srv import GetPointCloud, GetPointCloudResponse

        self.rospy = rospy
        self.points = np.zeros((0, 3), np.float32)
        self.frame_id = "phoxi_optical"
        self._resp = GetPointCloudResponse
        self.srv = rospy.Service(CLOUD_SERVICE, GetPointCloud, self._serve)

    def _serve(self, _req):
        return self._resp(cloud=cloud_to_msg(self.points, self.frame_id, self.rospy.Time.now()))


@pytest.fixture(scope="module")
def vision_node(ros_master, rospy_node, tmp_path_factory):
    source = CloudSource(rospy_node)
    log = tmp_path_factory.mktemp("vision_node") / "node.log"
    proc = start_process([python(), "-m", "tube_vision.node", "--cloud-service", CLOUD_SERVICE, "--wait", "3"],
                         env=ros_master, log=log)
    try:
        rospy_node.wait_for_service("/tube_vision/recognise", timeout=60)
        yield source
    finally:
        stop_process(proc)
        source.srv.shutdown()


def test_recognise_service_and_markers(vision_node, rospy_node, vision_cfg, sensor_cfg):
    rospy = rospy_node
    from tube_arrange.srv import Recognise
    from visualization_msgs.msg import Marker, MarkerArray

    p = placement(vision_cfg, (0.41, 0.02), -95.0)
    _, scan = scan_world(vision_cfg, sensor_cfg, [p], seed=51)
    vision_node.points = scan.points_sensor
    got = threading.Event()
    box = {}

    def on_markers(msg):
        box["m"] = msg
        got.set()

    sub = rospy.Subscriber("/tube_vision/markers", MarkerArray, on_markers)
    try:
        recognise = rospy.ServiceProxy("/tube_vision/recognise", Recognise)
        resp = recognise()
        assert resp.ok, resp.message
        problem = parse_problem(resp.state_yaml, "<state_yaml>", require_goal=False, allow_unknown=True)
        assert problem.racks[0].name == "main"
        (obs,) = resp.racks
        assert obs.rack_type == "rack_5x10" and len(obs.confidence) == 50
        assert abs(obs.pose_world.position.x - 0.41) < 0.001 and abs(obs.pose_world.position.y - 0.02) < 0.001
        for r, row in enumerate(obs.rows):
            for c, ch in enumerate(row):
                assert ch in ("?", p.rows[r][c])
        assert got.wait(20)
        markers = box["m"].markers
        assert markers[0].action == Marker.DELETEALL
        assert {"rack_outline", "tubes"} <= {m.ns for m in markers[1:]}
    finally:
        sub.unregister()


def test_bad_clouds_give_clear_messages(vision_node, rospy_node):
    from tube_arrange.srv import Recognise

    recognise = rospy_node.ServiceProxy("/tube_vision/recognise", Recognise)
    vision_node.points = np.zeros((0, 3), np.float32)
    resp = recognise()
    assert not resp.ok and resp.message.startswith("bad_input: empty point cloud") and resp.state_yaml == ""
    vision_node.points = np.full((50, 3), np.nan, np.float32)
    resp = recognise()
    assert not resp.ok and "non-finite" in resp.message
    vision_node.points = np.random.default_rng(0).uniform([-0.2, -0.2, 0.87], [0.2, 0.2, 0.88], (5000, 3)).astype(np.float32)
    resp = recognise()
    assert not resp.ok and resp.message.startswith("no_rack:")
    vision_node.frame_id = "camera_somewhere"
    try:
        resp = recognise()
        assert not resp.ok and "frame 'camera_somewhere'" in resp.message
    finally:
        vision_node.frame_id = "phoxi_optical"


def test_missing_model_ends_the_node_with_one_line(ros_master, tmp_path):
    import subprocess

    proc = subprocess.run([python(), "-m", "tube_vision.node", "--model", str(tmp_path / "none.pt")], env=ros_master,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and "no such file" in lines[0]
