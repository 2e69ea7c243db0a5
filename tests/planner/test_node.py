"""tube-planner-daemon against a real roscore: both services and the latched markers."""

from __future__ import annotations

import json
import threading

import pytest
import yaml

from rosutil import python, start_process, stop_process
from test_daemon import GOAL, STATE

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def node(ros_master, tmp_path_factory):
    log = tmp_path_factory.mktemp("planner_node") / "node.log"
    proc = start_process([python(), "-m", "tube_planner_daemon.node"], env=ros_master, log=log)
    try:
        yield proc
    finally:
        stop_process(proc)


def test_services_and_markers(node, rospy_node):
    rospy = rospy_node
    from sensor_msgs.msg import JointState
    from tube_arrange.srv import PlanArrangement, ReportFailure
    from visualization_msgs.msg import Marker, MarkerArray

    rospy.wait_for_service("/tube_planner/plan", timeout=60)
    got = threading.Event()
    box = {}

    def on_markers(msg):
        box["m"] = msg
        got.set()

    sub = rospy.Subscriber("/tube_planner/markers", MarkerArray, on_markers)
    try:
        plan = rospy.ServiceProxy("/tube_planner/plan", PlanArrangement)
        resp = plan(state_yaml=yaml.safe_dump(STATE), goal_yaml=yaml.safe_dump(GOAL), joint_state=JointState(),
                    arm_policy="both", incremental=False)
        assert resp.status == "solved", resp.reason
        assert len(resp.moves) == 2 and resp.moves[0].arm in ("left", "right")
        assert json.loads(resp.moves[0].move_json)["steps"]
        assert json.loads(resp.plan_json)["exploration"]["attempts"][0]["id"] == "TP1"
        assert got.wait(30)
        markers = box["m"].markers
        assert markers[0].action == Marker.DELETEALL
        assert {m.ns for m in markers[1:]} == {"moves", "ee_paths", "grasps"}
        report = rospy.ServiceProxy("/tube_planner/report_failure", ReportFailure)
        r = report(state_yaml=yaml.safe_dump(STATE), move=resp.moves[0], failure="pair", cause="test")
        assert r.ok, r.message
        r = report(state_yaml=yaml.safe_dump(STATE), move=resp.moves[0], failure="sideways", cause="test")
        assert not r.ok and "unknown failure stage" in r.message
    finally:
        sub.unregister()
