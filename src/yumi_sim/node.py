"""``yumi-sim --scene FILE [--gui]``: the simulated YuMi cell as a ROS node (thin adapter).

Validates the scene and configuration first (a bad one: one line on stderr, exit 2, nothing
started), then builds the pybullet world, sets ``/robot_description``, and runs:

- the physics in real time at ``1 / time_step_s`` (250 Hz) in the main thread
  (:func:`yumi_sim.cell.run_realtime`), with the components listed in ``config/sim.yaml``
  (:mod:`yumi_sim.components`: built in order, then their optional ROS adapters attached);
- ``/joint_states`` (``sensor_msgs/JointState``: 14 arm joints and 4 finger joints) at
  ``node.joint_states_rate_hz`` from its own thread, from the cell's latest snapshot (it
  never waits for physics);
- ``/yumi_sim/real_time_factor`` (``std_msgs/Float64``, 1 Hz) and a log line every
  ``node.rtf_log_period_s``;
- ``/yumi_sim/markers`` (``visualization_msgs/MarkerArray``, 5 Hz): table, racks, tubes from
  the physics, for rviz;
- the service ``/yumi_sim/get_ground_truth`` (``tube_arrange/GetGroundTruth``): the present
  contents of every rack in the problem format, with poses.

SIGINT or SIGTERM stop it cleanly (exit 0).
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

from tube_common.errors import TubeError
from yumi_sim.cell import RealtimeMonitor, SimCell, StallLog, run_realtime
from yumi_sim.components import ComponentSpec, build_components, load_component_specs
from yumi_sim.robot_config import load_robot_config
from yumi_sim.scene import Scene, default_scene_path, load_scene
from yumi_sim.sim_config import SimConfig, load_sim_config
from tube_common.robot import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from tube_common.plan import Arm

#: /joint_states names (= yumi_sim.world.JOINT_STATE_NAMES; pybullet is imported only once the input is valid).
JOINT_STATE_NAMES = (ARM_JOINT_NAMES[Arm.LEFT] + ARM_JOINT_NAMES[Arm.RIGHT]
                     + FINGER_JOINT_NAMES[Arm.LEFT] + FINGER_JOINT_NAMES[Arm.RIGHT])

__all__ = ["main"]

NODE_NAME = "yumi_sim"
GROUND_TRUTH_SERVICE = "/yumi_sim/get_ground_truth"
RTF_TOPIC = "/yumi_sim/real_time_factor"
MARKER_TOPIC = "/yumi_sim/markers"
MARKER_RATE_HZ = 5.0


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="yumi-sim", description="The simulated YuMi cell (pybullet) as a ROS node.")
    parser.add_argument("--scene", type=Path, default=None, help="scene file (default config/scenes/default.yaml)")
    parser.add_argument("--gui", action="store_true", help="open the pybullet GUI")
    # roslaunch-style remappings (__name:=..., __log:=...) are accepted and ignored
    args, _ = parser.parse_known_args(argv)
    return args


class _JointStatePublisher(threading.Thread):
    """Publishes the cell's latest joint snapshot at a fixed rate (absolute deadlines)."""

    def __init__(self, cell: SimCell, rate_hz: float, stop: threading.Event, monitor: RealtimeMonitor,
                 rtf_log_period_s: float) -> None:
        super().__init__(name="joint_states", daemon=True)
        self._cell, self._period, self._stop_event = cell, 1.0 / rate_hz, stop
        self._monitor, self._log_period = monitor, rtf_log_period_s

    def run(self) -> None:
        import rospy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        pub = rospy.Publisher("/joint_states", JointState, queue_size=20, tcp_nodelay=True)
        rtf_pub = rospy.Publisher(RTF_TOPIC, Float64, queue_size=2, latch=True)
        msg = JointState()
        msg.name = list(JOINT_STATE_NAMES)
        t0 = time.monotonic()
        k = 0
        next_rtf = t0 + 1.0
        next_log = t0 + self._log_period
        last = self._monitor.stats()
        while not self._stop_event.is_set():
            due = t0 + k * self._period
            now = time.monotonic()
            if now < due:
                time.sleep(due - now)
            elif now - due > 0.1:  # fell far behind (machine busy): skip ahead, no burst
                k = int((now - t0) / self._period)
            k += 1
            snap = self._cell.joint_snapshot()
            msg.header.stamp = rospy.Time.now()
            msg.position = snap.position.tolist()
            msg.velocity = snap.velocity.tolist()
            msg.effort = snap.effort.tolist()
            try:
                pub.publish(msg)
            except rospy.ROSException:
                break
            now = time.monotonic()
            if now >= next_rtf:
                next_rtf += 1.0
                stats = self._monitor.stats()
                dwall = stats.wall_s - last.wall_s
                rtf = (stats.sim_s - last.sim_s) / dwall if dwall > 0 else 0.0
                rtf_pub.publish(Float64(rtf))
                last = stats
            if now >= next_log:
                next_log += self._log_period
                s = self._monitor.stats()
                rospy.loginfo("yumi_sim: real-time factor %.3f (%d ticks, %d late, %d resyncs, mean tick %.2f ms)",
                              s.rtf, s.ticks, s.late_ticks, s.resyncs, s.mean_tick_s * 1e3)


class _MarkerPublisher(threading.Thread):
    """Publishes the table, racks and tubes from the physics on ``/yumi_sim/markers`` at a few Hz."""

    def __init__(self, cell: SimCell, world: Any, rate_hz: float, stop: threading.Event) -> None:
        super().__init__(name="markers", daemon=True)
        self._cell, self._world, self._period, self._stop_event = cell, world, 1.0 / rate_hz, stop

    def run(self) -> None:
        import rospy
        from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
        from std_msgs.msg import ColorRGBA
        from visualization_msgs.msg import Marker, MarkerArray

        from yumi_sim.markers import BoxMarker, read_marker_poses, static_markers, tube_markers

        pub = rospy.Publisher(MARKER_TOPIC, MarkerArray, queue_size=2, latch=True)
        while not self._stop_event.wait(self._period):
            with self._cell.lock:  # the physics thread waits for this: read the poses only
                if self._cell.closed:
                    break
                poses = read_marker_poses(self._world)
            values = static_markers(self._world, poses) + tube_markers(self._world, poses)
            array = MarkerArray()
            stamp = rospy.Time.now()
            for v in values:
                m = Marker()
                m.header.frame_id = "world"
                m.header.stamp = stamp
                m.ns, m.id, m.action = v.ns, v.id, Marker.ADD
                m.pose = Pose(Point(*v.xyz_world_m), Quaternion(*v.quat_world_xyzw))
                if isinstance(v, BoxMarker):
                    m.type, m.scale = Marker.CUBE, Vector3(*v.size_m)
                else:
                    m.type, m.scale = Marker.CYLINDER, Vector3(v.diameter_m, v.diameter_m, v.height_m)
                m.color = ColorRGBA(*v.rgba)
                array.markers.append(m)
            try:
                pub.publish(array)
            except rospy.ROSException:
                break


def _validate(args: argparse.Namespace) -> tuple[Scene, SimConfig, str, list[ComponentSpec]]:
    scene = load_scene(args.scene if args.scene is not None else default_scene_path())
    cfg = load_sim_config()
    robot = load_robot_config()
    urdf_text = robot.urdf_path.read_text(encoding="utf-8")
    specs = load_component_specs()
    return scene, cfg, urdf_text, specs


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator node; returns the exit code (0 clean stop, 1 runtime failure, 2 bad input)."""
    args = _parse_args(sys.argv[1:] if argv is None else argv)
    try:
        scene, cfg, urdf_text, specs = _validate(args)
    except TubeError as exc:
        print(f"yumi-sim: {exc}", file=sys.stderr)
        return 2

    import rosgraph
    import rospy
    from tube_arrange.srv import GetGroundTruth, GetGroundTruthResponse

    if not rosgraph.is_master_online():
        print(f"yumi-sim: no ROS master answers at {rosgraph.get_master_uri()}", file=sys.stderr)
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    rospy.init_node(NODE_NAME, disable_signals=True)
    rospy.set_param("/robot_description", urdf_text)

    from yumi_sim.world import SimWorld

    try:
        world = SimWorld(scene, gui=args.gui, time_step_s=cfg.time_step_s, config=cfg)
    except TubeError as exc:
        print(f"yumi-sim: {exc}", file=sys.stderr)
        rospy.signal_shutdown("world failed")
        return 1
    try:
        built = build_components(specs, world)
    except TubeError as exc:
        world.close()
        print(f"yumi-sim: {exc}", file=sys.stderr)
        rospy.signal_shutdown("component failed")
        return 1
    cell = SimCell(world, [component for component, _ in built.values()], names=list(built))
    try:
        for spec in specs:
            component, ctx = built[spec.name]
            ctx.cell = cell
            if spec.ros is not None:
                spec.ros(ctx, component)
    except TubeError as exc:
        cell.close()
        print(f"yumi-sim: {exc}", file=sys.stderr)
        rospy.signal_shutdown("component failed")
        return 1

    def ground_truth(_req: Any) -> Any:
        with cell.lock:
            return GetGroundTruthResponse(state_yaml=world.ground_truth_yaml())

    service = rospy.Service(GROUND_TRUTH_SERVICE, GetGroundTruth, ground_truth)
    monitor = RealtimeMonitor()
    publisher = _JointStatePublisher(cell, cfg.joint_states_rate_hz, stop, monitor, cfg.rtf_log_period_s)
    publisher.start()
    markers = _MarkerPublisher(cell, world, MARKER_RATE_HZ, stop)
    markers.start()
    rospy.loginfo("yumi_sim: %s: %d racks, %d tubes; physics at %.0f Hz, /joint_states at %.0f Hz",
                  scene.source, len(scene.racks), scene.n_tubes, 1.0 / cfg.time_step_s, cfg.joint_states_rate_hz)
    code = 0
    try:
        if cfg.realtime_priority > 0:
            # The physics thread is the robot controller's servo loop: let vision, planning and
            # rendering wait for it, not the other way round (needs root or CAP_SYS_NICE).
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.realtime_priority))
            except (PermissionError, OSError) as exc:
                rospy.logwarn("yumi_sim: physics thread keeps normal scheduling (%s)", exc)
            sys.setswitchinterval(0.001)
        # Everything built so far (rospy, pybullet, numpy, the world) is long-lived: keep it out of
        # the collector's full passes, so that a collection triggered by per-tick work scans only
        # what was made since, not the whole heap, while it holds the servo loop.
        gc.collect()
        gc.freeze()
        stats = run_realtime(cell, 1.0 / cfg.time_step_s, stop, max_catch_up_s=cfg.max_catch_up_s, monitor=monitor,
                             on_stall=StallLog(lambda line: rospy.logwarn("yumi_sim: %s", line)))
        rospy.loginfo("yumi_sim: stopping; real-time factor %.3f over %.1f s (%d late ticks, %d resyncs)",
                      stats.rtf, stats.wall_s, stats.late_ticks, stats.resyncs)
    except TubeError as exc:
        print(f"yumi-sim: {exc}", file=sys.stderr)
        code = 1
    finally:
        stop.set()
        publisher.join(timeout=2.0)
        markers.join(timeout=2.0)
        service.shutdown("stopping")
        try:
            cell.close()
        finally:
            rospy.signal_shutdown("yumi_sim stopped")
    return code


if __name__ == "__main__":
    sys.exit(main())
