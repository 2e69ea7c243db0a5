"""``tube-planner-daemon``: the combined planner as a ROS node (thin adapter over :mod:`.daemon`).

Services:
    ``/tube_planner/plan`` (``tube_arrange/PlanArrangement``): recognised racks, goals and the
    robot's joint state in; the plan out (per move the arm, tube type, holes, grasp and the
    joint-space steps as ``move_json``; the whole plan with the exploration record as
    ``plan_json``). ``incremental: true`` returns the first move as soon as it is planned.
    ``/tube_planner/report_failure`` (``tube_arrange/ReportFailure``): a failure execution met,
    remembered in the weight map.

Topic:
    ``/tube_planner/markers`` (``visualization_msgs/MarkerArray``, latched): move arrows, grasp
    bouquets by outcome, end-effector paths (DELETEALL first; stable namespaces and ids).

Parameters (private): ``~frame_id`` (default ``world``), ``~tube_types`` (type character -> tube
type name, used when a request names none; default: the default scene's).
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any, Sequence

from tube_planner_daemon.markers import MarkerSpec

__all__ = ["main", "marker_array"]


def marker_array(specs: Sequence[MarkerSpec], frame_id: str, stamp: Any) -> Any:
    """Convert plain marker values into a ``visualization_msgs/MarkerArray``."""
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    kinds = {"arrow": Marker.ARROW, "line_strip": Marker.LINE_STRIP, "line_list": Marker.LINE_LIST}
    out = MarkerArray()
    for s in specs:
        m = Marker()
        m.header.frame_id = frame_id
        m.header.stamp = stamp
        m.ns = s.ns
        m.id = s.marker_id
        if s.kind == "delete_all":
            m.action = Marker.DELETEALL
            out.markers.append(m)
            continue
        m.action = Marker.ADD
        m.type = kinds[s.kind]
        m.pose.orientation.w = 1.0
        m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in s.points]
        m.color = ColorRGBA(*s.rgba)
        if s.point_rgba:
            m.colors = [ColorRGBA(*c) for c in s.point_rgba]
        if s.kind == "arrow":
            m.scale.x, m.scale.y, m.scale.z = s.width_m, 2.0 * s.width_m, 3.0 * s.width_m
        else:
            m.scale.x = s.width_m
        out.markers.append(m)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node until shutdown."""
    import rospy
    from tube_arrange.msg import PlannedMove
    from tube_arrange.srv import PlanArrangement, PlanArrangementResponse, ReportFailure, ReportFailureResponse
    from visualization_msgs.msg import MarkerArray

    from tube_common.errors import TubeError
    from tube_common.plan import move_plan_to_dict
    from tube_planner_daemon.daemon import PlannerDaemon

    rospy.init_node("tube_planner_daemon", argv=list(argv) if argv is not None else None)
    frame_id = str(rospy.get_param("~frame_id", "world"))
    niceness = rospy.get_param("~nice", 0)
    if not isinstance(niceness, int) or not 0 <= niceness <= 19:
        rospy.logfatal("~nice must be an integer from 0 to 19, got %r", niceness)
        return 2
    if niceness:
        # Plans are made while the robot moves (planning ahead): below the simulator and the
        # executive, so that a long plan never takes their CPU time.
        os.nice(niceness)
    types = rospy.get_param("~tube_types", None)
    if types is not None and not isinstance(types, dict):
        rospy.logfatal("~tube_types must map type characters to tube type names, got %r", types)
        return 2
    try:
        daemon = PlannerDaemon({str(k): str(v) for k, v in types.items()} if types else None)
    except TubeError as exc:
        rospy.logfatal("planner daemon: %s", exc)
        return 2
    t_warm = time.monotonic()
    try:
        built = daemon.warm_up()
    except TubeError as exc:
        rospy.logwarn("planner daemon: footprint tables not built ahead (%s); the first plan builds them", exc)
    else:
        rospy.loginfo("planner daemon: footprint tables for %s in %.1f s", ", ".join(built) or "none",
                      time.monotonic() - t_warm)
    pub = rospy.Publisher("/tube_planner/markers", MarkerArray, queue_size=1, latch=True)

    def on_plan(req):
        reply = daemon.plan(req.state_yaml, req.goal_yaml, list(req.joint_state.name), list(req.joint_state.position),
                            req.arm_policy, bool(req.incremental))
        moves = []
        for m in reply.moves:
            moves.append(PlannedMove(tube_type=m.tube_type, from_rack=m.from_hole.rack, from_row=m.from_hole.row,
                                     from_col=m.from_hole.col, to_rack=m.to_hole.rack, to_row=m.to_hole.row,
                                     to_col=m.to_hole.col, arm=m.arm.value, move_json=json.dumps(move_plan_to_dict(m))))
        if reply.markers:
            pub.publish(marker_array(reply.markers, frame_id, rospy.Time.now()))
        if reply.status == "solved":
            rospy.loginfo("plan: %d move(s) %s", len(moves), reply.reason)
        else:
            rospy.logwarn("plan %s: %s", reply.status, reply.reason)
        return PlanArrangementResponse(status=reply.status, reason=reply.reason, moves=moves, plan_json=reply.plan_json)

    def on_report(req):
        mv = req.move
        if mv.move_json:
            try:
                move = json.loads(mv.move_json)
            except json.JSONDecodeError:
                return ReportFailureResponse(ok=False, message="move.move_json is not valid JSON")
        else:
            move = {"type": mv.tube_type, "from": {"rack": mv.from_rack, "row": mv.from_row, "col": mv.from_col},
                    "to": {"rack": mv.to_rack, "row": mv.to_row, "col": mv.to_col}}
        ok, message = daemon.report_failure(req.state_yaml, move, req.failure, req.cause)
        (rospy.loginfo if ok else rospy.logwarn)("report_failure: %s", message)
        return ReportFailureResponse(ok=ok, message=message)

    rospy.Service("/tube_planner/plan", PlanArrangement, on_plan)
    rospy.Service("/tube_planner/report_failure", ReportFailure, on_report)
    rospy.loginfo("tube_planner_daemon ready")
    rospy.on_shutdown(daemon.close)
    rospy.spin()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
