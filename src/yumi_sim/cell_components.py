"""The components of the simulated cell, as named in ``config/sim.yaml``, and their ROS adapters.

Each ``*_component(ctx)`` builds one cell component (``tick(sim_time_s)``, ``close()``) on the
world; each ``*_ros(ctx, component)`` offers its ROS interface once the node is up. ROS
callbacks hold ``ctx.cell.lock`` while they touch the world (the physics thread holds it for
every tick), and never for longer than a snapshot or a flag.

- ``egm_component`` (params ``arm``): the EGM robot-controller emulation of one arm; its session
  sends ``EgmRobot`` to the executive's port of ``config/egm.yaml``.
- ``can_component``: both servo grippers on a socketcand endpoint (``config/gripper.yaml``).
- ``phoxi_component`` + ``phoxi_ros``: ``/yumi_sim/get_point_cloud``, rendered and served by a
  child process (:mod:`yumi_sim.sensor_process`, ROS node ``yumi_sim_phoxi``) from a snapshot
  of this process's world, so physics never stalls and the cloud never enters this process.
- ``faults_component`` + ``faults_ros``: ``/yumi_sim/inject_fault`` and the executive-progress
  subscription that times faults (:mod:`yumi_sim.fault_injection`), plus
  ``/yumi_sim/restart_egm``, the stand-in for the controller's RWS restart of RAPID and EGM.
- ``tube_watch_component`` (params ``every_ticks``) + ``tube_watch_ros``: every few ticks,
  :meth:`yumi_sim.world.SimWorld.watch_tubes`; each tube that comes out of a hole or a gripper
  without being held, or leans in its hole, is logged as a warning with what touched it last and
  the executive's move at that time (from ``/tube_exec/progress``), and kept for the ground truth
  (``tube_events``).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from tube_common.errors import ConfigError, TubeError
from tube_common.plan import Arm

__all__ = [
    "egm_component",
    "can_component",
    "phoxi_component",
    "phoxi_ros",
    "faults_component",
    "faults_ros",
    "tube_watch_component",
    "tube_watch_ros",
    "phantom_cap_points",
]


# -- EGM ----------------------------------------------------------------------------------------
def egm_component(ctx: Any) -> Any:
    from tube_exec.exec_config import load_egm_config
    from yumi_sim.egm_controller import EgmControllerEmulator

    arm_name = ctx.params.get("arm")
    if arm_name not in ("left", "right"):
        raise ConfigError("sim.components.egm.params.arm", f"expected left or right, got {arm_name!r}")
    arm = Arm(arm_name)
    cfg = load_egm_config()
    return EgmControllerEmulator(ctx.world, arm, port=0, sensor_addr=(cfg.sensor_host, cfg.sensor_ports[arm]),
                                 config=cfg)


# -- CAN ----------------------------------------------------------------------------------------
def can_component(ctx: Any) -> Any:
    from tube_exec.gripper.config import load_gripper_config
    from yumi_sim.can_gripper import CanGripperBridge

    return CanGripperBridge(ctx.world, load_gripper_config())


# -- PhoXi --------------------------------------------------------------------------------------
class _Phoxi:
    """Holds the render process; nothing to do per tick."""

    def __init__(self, world: Any) -> None:
        from yumi_sim.sensor_process import SensorProcess

        self.world = world
        self.process = SensorProcess(str(world.scene.source))
        self.seeds = itertools.count(1)
        self.phantom_source = None  # set by the fault injector's ROS adapter

    def tick(self, sim_time_s: float) -> None:
        pass

    def close(self) -> None:
        self.process.close()


def phoxi_component(ctx: Any) -> Any:
    return _Phoxi(ctx.world)


#: the ROS node of the PhoXi render process, which serves the scans itself
PHOXI_NODE = "yumi_sim_phoxi"
CLOUD_SERVICE = "/yumi_sim/get_point_cloud"


def phoxi_ros(ctx: Any, phoxi: _Phoxi) -> None:
    """The render process serves ``/yumi_sim/get_point_cloud`` as node ``yumi_sim_phoxi``; this
    process only answers its snapshot requests (under the cell lock, well under a millisecond)."""
    from yumi_sim.sensor_process import take_snapshot

    cell = ctx.cell

    def snapshot() -> tuple[Any, int, np.ndarray | None]:
        with cell.lock:
            snap = take_snapshot(ctx.world)
        extra = phoxi.phantom_source() if phoxi.phantom_source is not None else None
        extra_world = np.asarray(extra, dtype=np.float32).reshape(-1, 3) if extra is not None and len(extra) else None
        return snap, next(phoxi.seeds), extra_world

    phoxi.process.serve_ros(PHOXI_NODE, CLOUD_SERVICE, snapshot)


def phantom_cap_points(world: Any, rack: str, row: int, col: int, type_char: str,
                       spacing_m: float = 0.0008) -> np.ndarray:
    """Points (world frame) of the cap of a tube of ``type_char`` standing in hole (row, col):
    the top disc and the side band, as the sensor would see a real one (for ``misdetect``)."""
    tube_type = world.scene.tube_types[type_char]
    rt = next(r.rack_type for r in world.scene.racks if r.name == rack)
    cx, cy, floor = rt.hole_center_in_rack(row, col)
    top = floor + tube_type.height_m
    radius = tube_type.cap_diameter_m / 2.0
    pts = []
    for r in np.arange(0.0, radius, spacing_m):
        n = max(1, int(2 * math.pi * r / spacing_m))
        for a in np.linspace(0.0, 2 * math.pi, n, endpoint=False):
            pts.append((cx + r * math.cos(a), cy + r * math.sin(a), top))
    n = int(2 * math.pi * radius / spacing_m)
    for z in np.arange(top - tube_type.cap_height_m, top, spacing_m):
        for a in np.linspace(0.0, 2 * math.pi, n, endpoint=False):
            pts.append((cx + radius * math.cos(a), cy + radius * math.sin(a), z))
    P = np.asarray(pts, dtype=float)
    T = world.T_world_rack(rack)
    return P @ T[:3, :3].T + T[:3, 3]


# -- Faults ---------------------------------------------------------------------------------------
def faults_component(ctx: Any) -> Any:
    from yumi_sim.fault_injection import FaultInjector

    comps = ctx.components
    egm = {}
    for arm in Arm:
        name = f"egm_{arm.value}"
        if name not in comps:
            raise ConfigError("sim.components", f"the fault injector needs component {name!r} listed before it")
        egm[arm] = comps[name]
    bridge = comps.get("can")
    if bridge is None:
        raise ConfigError("sim.components", "the fault injector needs component 'can' listed before it")
    world = ctx.world
    return FaultInjector(world, egm, bridge,
                         cloud_phantom=lambda rack, r, c, t: phantom_cap_points(world, rack, r, c, t))


def faults_ros(ctx: Any, injector: Any) -> None:
    import rospy
    from tube_arrange.msg import ArrangeProgress
    from tube_arrange.srv import InjectFault, InjectFaultResponse, RestartEgm, RestartEgmResponse

    cell = ctx.cell
    phoxi = ctx.components.get("phoxi")
    if phoxi is not None:
        phoxi.phantom_source = injector.take_phantom_points
    egm = {arm: ctx.components[f"egm_{arm.value}"] for arm in Arm}

    def on_inject(req: Any) -> Any:
        try:
            text = injector.schedule(req.kind, int(req.at_move), req.params_yaml)
        except TubeError as exc:
            return InjectFaultResponse(ok=False, message=str(exc))
        rospy.loginfo("yumi_sim: fault %s", text)
        return InjectFaultResponse(ok=True, message=text)

    def on_progress(msg: Any) -> None:
        if msg.phase == "execute" and msg.move_index >= 0:
            injector.on_move_started(msg.job_id)

    def on_restart(req: Any) -> Any:
        arms = list(Arm) if req.arm in ("", "both") else None
        if arms is None:
            if req.arm not in ("left", "right"):
                return RestartEgmResponse(ok=False, message=f"arm {req.arm!r} is not left, right or both")
            arms = [Arm(req.arm)]
        with cell.lock:
            for arm in arms:
                egm[arm].restart_session()
        return RestartEgmResponse(ok=True, message=f"EGM session restarted on {', '.join(a.value for a in arms)}")

    ctx.services = getattr(ctx, "services", []) + [
        rospy.Service("/yumi_sim/inject_fault", InjectFault, on_inject),
        rospy.Service("/yumi_sim/restart_egm", RestartEgm, on_restart),
    ]
    ctx.subscribers = [rospy.Subscriber("/tube_exec/progress", ArrangeProgress, on_progress, queue_size=50)]


# -- Tube watch -----------------------------------------------------------------------------------
class _TubeWatch:
    """Samples the world's tube watch every ``every_ticks`` ticks; hands new events to ``report``."""

    def __init__(self, world: Any, every_ticks: int) -> None:
        self.world, self.every_ticks = world, every_ticks
        self._ticks = 0
        self.report: Any = None  # callable(TubeEvent), set by the ROS adapter
        self.during: str | None = None  # what the cell is doing (the ROS adapter: the executive's move)
        self.pending: list[Any] = []  # events seen before a reporter was attached

    def tick(self, sim_time_s: float) -> None:
        self._ticks += 1
        if self._ticks % self.every_ticks:
            return
        events = self.world.watch_tubes(self.during)
        if not events:
            return
        if self.report is None:
            self.pending.extend(events)
            return
        for event in events:
            self.report(event)

    def close(self) -> None:
        pass


def tube_watch_component(ctx: Any) -> Any:
    every = ctx.params.get("every_ticks", 25)
    if isinstance(every, bool) or not isinstance(every, int) or not 1 <= every <= 250:
        raise ConfigError("sim.components.tube_watch.params.every_ticks", f"expected an integer in [1, 250], got {every!r}")
    return _TubeWatch(ctx.world, every)


def tube_watch_ros(ctx: Any, watch: _TubeWatch) -> None:
    import rospy
    from tube_arrange.msg import ArrangeProgress

    def on_progress(msg: Any) -> None:
        job = f" of job {msg.job_id}" if msg.job_id else ""
        if msg.phase == "execute" and msg.move_index >= 0:
            text = f"during move {msg.move_index + 1}/{msg.n_moves}{job}: {msg.message}"
        else:
            text = f"in phase {msg.phase or 'idle'}{job}"
        watch.during = text  # one reference assignment: read by the physics thread

    def report(event: Any) -> None:  # called from the physics thread: logging only
        rospy.logwarn("yumi_sim: %s", event.message())

    ctx.subscribers = getattr(ctx, "subscribers", []) + [
        rospy.Subscriber("/tube_exec/progress", ArrangeProgress, on_progress, queue_size=50)]
    with ctx.cell.lock:
        pending, watch.pending = watch.pending, []
        watch.report = report
    for event in pending:
        report(event)
