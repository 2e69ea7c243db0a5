"""``tube-vision-node``: the recognition service over ROS (thin adapter around ``recognise``).

Interfaces (names are part of the product, called by tools outside the repository):

- service ``/tube_vision/recognise`` (``tube_arrange/Recognise``): takes one cloud from
  ``/yumi_sim/get_point_cloud`` (``tube_arrange/GetPointCloud``; another source with
  ``--cloud-service``), recognises racks and tubes, answers ``ok``, ``message``, ``state_yaml``
  (problem format with poses and confidences, unknown holes ``?``) and typed ``racks``.
- topic ``/tube_vision/markers`` (``visualization_msgs/MarkerArray``, latched): rack outline,
  tubes coloured by type, unknown holes grey, tubes outside the holes (``loose_tubes``) and
  unexpected objects (``unexpected``); DELETEALL first.

Tubes outside the holes travel in ``state_yaml`` (top-level ``loose_tubes``) and the message.

Configuration (``config/vision.yaml``, ``config/sensor.yaml``, the model file) is read and
validated once at start; a bad one ends the node with one line and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from tube_common.config import load_rack_types, load_tube_types
from tube_common.errors import ProtocolError, TubeError
from tube_vision.classifier import TubeClassifier, load_classifier
from tube_vision.config import VisionConfig, load_vision_config
from tube_vision.conversions import cloud_to_msg, msg_to_cloud, recognition_markers, recognition_to_observations
from tube_vision.recognise import Recognition, recognise
from tube_vision.sensor import SensorConfig, load_sensor_config

__all__ = ["main", "VisionNode", "cloud_to_msg", "RECOGNISE_SERVICE", "MARKER_TOPIC", "CLOUD_SERVICE"]

RECOGNISE_SERVICE = "/tube_vision/recognise"
MARKER_TOPIC = "/tube_vision/markers"
CLOUD_SERVICE = "/yumi_sim/get_point_cloud"


class VisionNode:
    """The ROS side of vision: one service, one marker topic.

    Args:
        rospy: the rospy module (injected; the core never imports it).
        cfg, sensor, model: validated configuration and a model that fits it.
        cloud_service: where clouds come from.
        world_frame: frame of the markers and poses.
        wait_s: how long to wait for the cloud service per call [s].
    """

    def __init__(self, rospy: Any, cfg: VisionConfig, sensor: SensorConfig, model: TubeClassifier,
                 cloud_service: str = CLOUD_SERVICE, world_frame: str = "world", wait_s: float = 5.0) -> None:
        from tube_arrange.srv import GetPointCloud, Recognise, RecogniseResponse
        from visualization_msgs.msg import MarkerArray

        self._rospy = rospy
        self._cfg, self._sensor, self._model = cfg, sensor, model
        self._cloud_service = cloud_service
        self._world_frame = world_frame
        self._wait_s = wait_s
        self._response = RecogniseResponse
        self._get_cloud = rospy.ServiceProxy(cloud_service, GetPointCloud)
        self._lock = threading.Lock()
        self._rack_types = load_rack_types()
        self._tube_types = load_tube_types()
        self._markers = rospy.Publisher(MARKER_TOPIC, MarkerArray, queue_size=2, latch=True)
        self._srv = rospy.Service(RECOGNISE_SERVICE, Recognise, self._on_recognise)
        self.last: Recognition | None = None

    def _fetch(self) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        rospy = self._rospy
        try:
            rospy.wait_for_service(self._cloud_service, timeout=self._wait_s)
            resp = self._get_cloud()
        except (rospy.ROSException, rospy.ServiceException) as exc:
            return None, None, f"no point cloud: service {self._cloud_service} failed: {str(exc).splitlines()[0]}"
        try:
            points = msg_to_cloud(resp.cloud)
        except ProtocolError as exc:
            return None, None, f"bad point cloud from {self._cloud_service}: {exc}"
        frame = resp.cloud.header.frame_id
        if frame in ("", self._sensor.frame_id):
            T = np.asarray(self._sensor.T_world_sensor)
        elif frame == self._world_frame:
            T = np.eye(4)
        else:
            return None, None, f"point cloud in frame {frame!r}; expected {self._sensor.frame_id!r} or {self._world_frame!r}"
        return points, T, ""

    def _on_recognise(self, _req: Any) -> Any:
        with self._lock:
            points, T, why = self._fetch()
            if points is None:
                self._rospy.logwarn("recognise: %s", why)
                return self._response(ok=False, message=why, state_yaml="", racks=[])
            rec = recognise(points, T, self._cfg, self._model)
            self.last = rec
            self._markers.publish(
                recognition_markers(rec, self._rack_types, self._tube_types, self._world_frame, self._rospy.Time.now())
            )
            if not rec.ok:
                message = f"{rec.status.value}: {rec.reason}"
                self._rospy.logwarn("recognise: %s", message)
                return self._response(ok=False, message=message, state_yaml="", racks=[])
            summary = ", ".join(f"{r.name} ({r.rack_type}) fit {r.fit_score:.2f}" for r in rec.racks)
            message = summary + (f"; {rec.reason}" if rec.reason else "")
            self._rospy.loginfo("recognise: %s in %.2f s", message, rec.timings_s.get("total", 0.0))
            return self._response(ok=True, message=message, state_yaml=rec.to_state_yaml(),
                                  racks=recognition_to_observations(rec))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``tube-vision-node``; returns the exit code."""
    parser = argparse.ArgumentParser(prog="tube-vision-node", description="Rack and tube recognition service.")
    parser.add_argument("--config", type=Path, default=None, help="vision config (default config/vision.yaml)")
    parser.add_argument("--sensor", type=Path, default=None, help="sensor config (default config/sensor.yaml)")
    parser.add_argument("--model", type=Path, default=None, help="model file (default vision.classifier.model)")
    parser.add_argument("--cloud-service", default=CLOUD_SERVICE, help="GetPointCloud service to read clouds from")
    parser.add_argument("--world-frame", default="world")
    parser.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the cloud service per call")
    args, _ros_args = parser.parse_known_args(argv)
    from tube_vision.classifier import use_one_thread

    use_one_thread()
    try:
        cfg = load_vision_config(args.config)
        sensor = load_sensor_config(args.sensor)
        model = load_classifier(args.model if args.model else cfg.model_path, cfg)
    except TubeError as exc:
        print(f"tube-vision-node: {exc}", file=sys.stderr)
        return 2
    import rospy

    rospy.init_node("tube_vision", disable_signals=False)
    VisionNode(rospy, cfg, sensor, model, args.cloud_service, args.world_frame, args.wait)
    rospy.loginfo("tube_vision: ready (%s, model %s)", RECOGNISE_SERVICE, cfg.model_path)
    rospy.spin()
    return 0


if __name__ == "__main__":
    sys.exit(main())
