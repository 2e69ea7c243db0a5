"""The simulated PhoXi in its own process, so that a scan never stalls the 250 Hz physics.

Rendering one 1032x772 depth image takes about 0.5 s of CPU in pybullet's TINY renderer, and
pybullet holds the GIL while it renders: done in the simulator's process it would freeze the EGM
controllers for that long. Instead, a child process keeps a *mirror* of the world (the same
scene built again, never stepped). For each scan the simulator takes a snapshot of every body
pose and joint under the cell lock (well under a millisecond), sends it to the child, and the
child poses its mirror and renders with :class:`yumi_sim.phoxi.PhoxiSim`.

In the cell the child also *serves* the scans (:meth:`SensorProcess.serve_ros`): it runs the ROS
service itself and asks the simulator only for a snapshot, so the point cloud (about 10 MB)
never enters the simulator's process. Copying it there (unpickling it from the pipe, then
serialising the response) held the simulator's interpreter lock for 100-170 ms per scan in
the first cell run after a fresh `make setup` (py-spy, 2026-12-14): the physics thread waited
and the executive's EGM watchdog fired (``egm_timeout``) before the first move.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pybullet as pb

from tube_common.errors import StateError

__all__ = ["WorldSnapshot", "SnapshotSource", "take_snapshot", "apply_snapshot", "SensorProcess"]


@dataclass(frozen=True)
class WorldSnapshot:
    """Poses of every movable thing: body id -> (xyz, quaternion xyzw); robot joint name -> q."""

    bodies: dict[int, tuple[tuple[float, ...], tuple[float, ...]]]
    joints: dict[str, float]


def take_snapshot(world: Any) -> WorldSnapshot:
    """Snapshot ``world`` (hold the cell lock). Racks and tubes by body id, the robot by joint name."""
    c = world.client
    ids = list(world._rack_body.values()) + [t.body_id for t in world.tubes.values()]
    bodies = {}
    for body in ids:
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=c)
        bodies[int(body)] = (tuple(pos), tuple(orn))
    joints = {}
    for j in range(pb.getNumJoints(world.robot_id, physicsClientId=c)):
        info = pb.getJointInfo(world.robot_id, j, physicsClientId=c)
        if info[2] in (pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC):
            joints[info[1].decode()] = float(pb.getJointState(world.robot_id, j, physicsClientId=c)[0])
    return WorldSnapshot(bodies, joints)


def apply_snapshot(world: Any, snap: WorldSnapshot) -> None:
    """Pose a (mirror) world as in ``snap``; bodies it does not have are ignored."""
    c = world.client
    n = pb.getNumBodies(physicsClientId=c)
    have = {pb.getBodyUniqueId(i, physicsClientId=c) for i in range(n)}
    for body, (pos, orn) in snap.bodies.items():
        if body in have:
            pb.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=c)
    for j in range(pb.getNumJoints(world.robot_id, physicsClientId=c)):
        name = pb.getJointInfo(world.robot_id, j, physicsClientId=c)[1].decode()
        if name in snap.joints:
            pb.resetJointState(world.robot_id, j, snap.joints[name], physicsClientId=c)


#: what the simulator answers when the serving child asks for a scan: the snapshot, the seed of
#: the scan's noise, and extra points in the world frame [m] ((N, 3), or None) for the ``misdetect`` fault
SnapshotSource = Callable[[], "tuple[WorldSnapshot, int, np.ndarray | None]"]


def _child(conn: Any, ask: Any, scene_path: str, scene_text: str | None, config_dir: str | None) -> None:
    import os
    import signal

    # The parent owns this process's life (close(), or EOF on the pipe when it dies): a Ctrl-C
    # to the whole process group must not kill it halfway through a scan.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if config_dir:
        os.environ["TUBE_CONFIG_DIR"] = config_dir
    try:
        from tube_vision.sensor import load_sensor_config
        from yumi_sim.phoxi import PhoxiSim
        from yumi_sim.scene import load_scene, parse_scene
        from yumi_sim.world import SimWorld

        scene = parse_scene(scene_text, scene_path) if scene_text is not None else load_scene(Path(scene_path))
        world = SimWorld(scene)
        sensor = PhoxiSim(world, load_sensor_config())
        conn.send(("ready", None))
    except Exception as exc:  # reported to the parent as one line
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    render_lock = threading.Lock()  # the main loop and the ROS service share the mirror

    def render(snap: WorldSnapshot, seed: int) -> Any:
        with render_lock:
            apply_snapshot(world, snap)
            return sensor.acquire(np.random.default_rng(seed))

    while True:
        try:
            req = conn.recv()
        except EOFError:
            break
        if req is None:
            break
        try:
            if req[0] == "serve":
                _serve_ros(req[1], req[2], req[3], ask, render)
                conn.send(("serving", None))
                continue
            snap, seed = req
            scan = render(snap, seed)
            conn.send(("scan", (scan.points_sensor, scan.T_world_sensor, scan.frame_id)))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
    world.close()


def _serve_ros(node_name: str, service_name: str, snapshot_timeout_s: float, ask: Any,
               render: Callable[[WorldSnapshot, int], Any]) -> None:
    """In the child: become ROS node ``node_name`` and serve ``service_name``
    (``tube_arrange/GetPointCloud``), asking the parent for each scan's snapshot over ``ask``."""
    import rospy
    from tube_arrange.srv import GetPointCloud, GetPointCloudResponse

    from tube_vision.conversions import cloud_to_msg

    ask_lock = threading.Lock()
    asked = itertools.count(1)

    def snapshot(timeout_s: float = snapshot_timeout_s) -> tuple[WorldSnapshot, int, np.ndarray | None]:
        """The parent's answer to this request; a late answer to an earlier one is dropped
        (numbered), so that a scan never shows an old state of the world."""
        with ask_lock:
            n = next(asked)
            ask.send(("snapshot", n))
            end = time.monotonic() + timeout_s
            while True:
                if not ask.poll(max(end - time.monotonic(), 0.0)):
                    raise rospy.ServiceException(f"the simulator gave no snapshot within {timeout_s:g} s")
                kind, m, payload = ask.recv()
                if m == n:
                    break
        if kind != "snapshot":
            raise rospy.ServiceException(f"the simulator could not take a snapshot: {payload}")
        return payload

    def on_scan(_req: Any) -> Any:
        snap, seed, extra_world = snapshot()
        scan = render(snap, seed)
        points = scan.points_sensor
        if extra_world is not None and len(extra_world):
            R, t = scan.T_world_sensor[:3, :3], scan.T_world_sensor[:3, 3]
            points = np.concatenate([points, ((np.asarray(extra_world) - t) @ R).astype(np.float32)])
        return GetPointCloudResponse(cloud=cloud_to_msg(points, scan.frame_id, rospy.Time.now()))

    rospy.init_node(node_name, anonymous=False, disable_signals=True)
    rospy.Service(service_name, GetPointCloud, on_scan)


class SensorProcess:
    """A PhoXi rendering child process (see the module docstring).

    Args:
        scene_path: the scene file the simulator runs (the mirror is built from it).
        scene_text: the scene's text, if it did not come from a file.
        start_timeout_s: how long the child may take to build its mirror [s].

    Raises:
        StateError: the child failed to start; the message says why.
    """

    def __init__(self, scene_path: str, scene_text: str | None = None, *, start_timeout_s: float = 60.0) -> None:
        import os

        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._ask, child_ask = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child, child_ask, scene_path, scene_text,
                                                      os.environ.get("TUBE_CONFIG_DIR")),
                                 name="phoxi-render", daemon=True)
        self._proc.start()
        child.close()
        child_ask.close()
        self._lock = threading.Lock()
        self._answerer: threading.Thread | None = None
        self.snapshots_served = 0
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise StateError(f"the PhoXi render process did not start within {start_timeout_s} s")
        kind, detail = self._conn.recv()
        if kind != "ready":
            self.close()
            raise StateError(f"the PhoXi render process failed: {detail}")
        self.scans = 0

    def scan(self, snap: WorldSnapshot, seed: int, timeout_s: float = 30.0) -> tuple[np.ndarray, np.ndarray, str]:
        """Render one scan of the world as in ``snap``: (points (N,3) float32 sensor frame [m], T_world_sensor, frame_id)."""
        with self._lock:
            if not self._proc.is_alive():
                raise StateError("the PhoXi render process is not running")
            self._conn.send((snap, int(seed)))
            if not self._conn.poll(timeout_s):
                raise StateError(f"the PhoXi render process gave no scan within {timeout_s} s")
            kind, payload = self._conn.recv()
            if kind != "scan":
                raise StateError(f"the PhoXi render process failed: {payload}")
            self.scans += 1
            return payload

    def serve_ros(self, node_name: str, service_name: str, snapshots: SnapshotSource, timeout_s: float = 30.0,
                  *, snapshot_timeout_s: float = 10.0) -> None:
        """Let the child serve scans itself as ROS node ``node_name`` on ``service_name``
        (``tube_arrange/GetPointCloud``), the ROS master being up. For every request the child
        asks this process for ``snapshots()`` (take the cell lock inside it), answered by a
        thread started here; the cloud stays in the child. A request whose snapshot takes longer
        than ``snapshot_timeout_s`` fails with that reason (its late snapshot is never used).

        Raises:
            StateError: already serving, or the child could not start its node.
        """
        with self._lock:
            if self._answerer is not None:
                raise StateError("the PhoXi render process already serves scans")
            self._answerer = threading.Thread(target=self._answer, args=(snapshots,), name="phoxi-snapshots",
                                              daemon=True)
            self._answerer.start()
            self._conn.send(("serve", node_name, service_name, float(snapshot_timeout_s)))
            if not self._conn.poll(timeout_s):
                raise StateError(f"the PhoXi render process did not start serving within {timeout_s} s")
            kind, detail = self._conn.recv()
            if kind != "serving":
                raise StateError(f"the PhoXi render process could not serve {service_name}: {detail}")

    def _answer(self, snapshots: SnapshotSource) -> None:
        while True:
            try:
                kind, n = self._ask.recv()
            except (EOFError, OSError):
                return  # the child ended
            if kind != "snapshot":
                continue
            try:
                reply: tuple[str, int, Any] = ("snapshot", n, snapshots())
            except Exception as exc:  # reported to the scan's caller by the child
                reply = ("error", n, f"{type(exc).__name__}: {exc}")
            try:
                self._ask.send(reply)
            except (OSError, ValueError):
                return
            self.snapshots_served += 1

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(2.0)
        if self._answerer is not None:
            self._answerer.join(2.0)
