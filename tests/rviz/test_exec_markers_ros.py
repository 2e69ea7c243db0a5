"""``tube_exec.markers.ExecMarkers`` over a real ROS master: latched, DELETEALL first, on change only."""

from __future__ import annotations

import threading
import time

import pytest

from tube_common.config import config_dir, load_yaml
from tube_common.plan import Arm, GraspSpec, GripperStep, HoleRef, JointPathStep, MovePlan

pytestmark = pytest.mark.ros


def _real_move(i: int, arm: Arm) -> MovePlan:
    """A pick-and-place in joint space near the robot's home (real values, real FK)."""
    home = [float(v) for v in load_yaml(config_dir() / "robot.yaml")["home_rad"][arm.value]]

    def q(d1: float, d4: float) -> tuple[float, ...]:
        out = list(home)
        out[0] += d1
        out[3] += d4
        return tuple(out)

    above_pick, pick = q(0.05 * i, 0.0), q(0.05 * i, 0.1)
    above_place, place = q(-0.05 * i - 0.1, 0.0), q(-0.05 * i - 0.1, 0.1)
    g = GraspSpec(0, 0.0, 0.05, 0.0, 0.02)
    steps = (
        JointPathStep("descend_pick", arm, (above_pick, pick), linear=True),
        GripperStep("grip", arm, "grip", 0.013, 5.0, expect_object=True),
        JointPathStep("transit", arm, (pick, above_place, place)),
        GripperStep("release", arm, "open", 0.02),
        JointPathStep("retreat", arm, (place, above_place), linear=True),
    )
    return MovePlan("1", HoleRef("main", 1, i), HoleRef("main", 0, i), arm, g, steps)


class _Collect:
    def __init__(self, rospy, topic):
        from visualization_msgs.msg import MarkerArray

        self.msgs = []
        self._cv = threading.Condition()
        self._sub = rospy.Subscriber(topic, MarkerArray, self._cb, queue_size=50)

    def _cb(self, msg):
        with self._cv:
            self.msgs.append(msg)
            self._cv.notify_all()

    def wait_for(self, n: int, timeout_s: float = 20.0) -> list:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while len(self.msgs) < n and time.monotonic() < deadline:
                self._cv.wait(0.1)
            return list(self.msgs)

    def close(self):
        self._sub.unregister()


def _arrows(msg):
    return {m.id: m for m in msg.markers if m.ns == "exec_moves"}


def test_exec_markers_publish_plan_progress_and_clear(rospy_node):
    from visualization_msgs.msg import Marker

    from tube_exec.markers import CURRENT_RGBA, DONE_RGBA, ExecMarkers

    rospy = rospy_node
    topic = "/test_rviz/exec_markers"
    em = ExecMarkers(rospy, topic=topic)
    em.on_plan((_real_move(0, Arm.LEFT), _real_move(1, Arm.RIGHT), _real_move(2, Arm.LEFT)))
    col = _Collect(rospy, topic)  # subscribes after the first publish: latched, so it still gets it
    try:
        first = col.wait_for(1)[0]
        assert first.markers[0].action == Marker.DELETEALL
        assert sorted(_arrows(first)) == [0, 1, 2]
        for a in _arrows(first).values():
            assert a.header.frame_id == "world" and a.type == Marker.ARROW and len(a.points) == 2
            tail, head = a.points
            assert abs(tail.x - head.x) + abs(tail.y - head.y) > 1e-3  # pick and place differ
        em.on_progress("execute", 1, 3)
        em.on_progress("execute", 1, 3)  # no change: nothing published
        em.on_progress("verify", 1, 3)
        em.clear()
        msgs = col.wait_for(4)
        assert len(msgs) == 4
        cur = _arrows(msgs[1])
        rgba = lambda m: (round(m.color.r, 3), round(m.color.g, 3), round(m.color.b, 3), round(m.color.a, 3))
        assert rgba(cur[0]) == DONE_RGBA and rgba(cur[1]) == CURRENT_RGBA
        assert cur[1].scale.x > cur[2].scale.x
        assert {m.id for m in msgs[1].markers if m.ns == "exec_current"} == {0, 1, 2}
        assert rgba(_arrows(msgs[2])[1]) == DONE_RGBA
        assert [m.action for m in msgs[3].markers] == [Marker.DELETEALL]
        assert all(m.markers[0].action == Marker.DELETEALL for m in msgs)
        time.sleep(0.5)
        assert len(col.msgs) == 4  # the repeated progress report published nothing
    finally:
        col.close()


def test_watch_planner_forwards_solved_plans_only(rospy_node):
    from tube_exec.arrange import PlanReply
    from tube_exec.markers import ExecMarkers

    class Planner:
        def __init__(self):
            self.reply = None

        def plan(self, obs, goals, arm_policy):
            return self.reply

        def report_failure(self, *a):
            return "reported"

    topic = "/test_rviz/exec_markers_watch"
    em = ExecMarkers(rospy_node, topic=topic)
    p = Planner()
    watched = em.watch_planner(p)
    col = _Collect(rospy_node, topic)
    try:
        p.reply = PlanReply("failed", "no plan")
        assert watched.plan(None, None, "both") is p.reply
        p.reply = PlanReply("solved", "", (_real_move(0, Arm.LEFT), _real_move(1, Arm.LEFT)))
        assert watched.plan(None, None, "both") is p.reply
        assert watched.report_failure() == "reported"
        msgs = col.wait_for(1)
        time.sleep(0.5)
        assert len(col.msgs) == 1  # the failed reply drew nothing
        assert sorted(_arrows(msgs[0])) == [0, 1]
    finally:
        col.close()


def test_moves_planned_ahead_extend_the_drawn_plan_unless_it_faulted(rospy_node):
    from tube_exec.arrange import PlanReply
    from tube_exec.markers import CURRENT_RGBA, ExecMarkers

    first, second, third = _real_move(0, Arm.LEFT), _real_move(1, Arm.LEFT), _real_move(2, Arm.LEFT)

    class Planner:
        def plan_first(self, obs, goals, arm_policy):
            return PlanReply("solved", "", (first,), 2)

        def plan_after(self, obs, goals, arm_policy, done):
            return PlanReply("solved", "", (second, third))

    topic = "/test_rviz/exec_markers_ahead"
    em = ExecMarkers(rospy_node, topic=topic)
    watched = em.watch_planner(Planner())
    watched.plan_first(None, None, "both")
    col = _Collect(rospy_node, topic)  # latched: it gets the first move's picture
    rgba = lambda m: (round(m.color.r, 3), round(m.color.g, 3), round(m.color.b, 3), round(m.color.a, 3))
    try:
        col.wait_for(1)
        em.on_progress("execute", 0, 3)
        col.wait_for(2)
        watched.plan_after(None, None, "both", (first,))
        msgs = col.wait_for(3)
        assert sorted(_arrows(msgs[0])) == [0]
        assert sorted(_arrows(msgs[2])) == [0, 1, 2]
        assert rgba(_arrows(msgs[2])[0]) == CURRENT_RGBA  # the first move is still the one executing
        # a fault in the first move: moves planned ahead of it are stale and not drawn
        watched.plan_first(None, None, "both")
        em.on_progress("execute", 0, 3)
        em.on_progress("recover", 0, 3)
        n = len(col.wait_for(6))
        watched.plan_after(None, None, "both", (first,))
        time.sleep(0.5)
        assert len(col.msgs) == n and sorted(_arrows(col.msgs[-1])) == [0]
    finally:
        col.close()
