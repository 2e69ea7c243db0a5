"""The simulated cell's physics: a pybullet world with the YuMi, the table, racks and tubes.

:class:`SimWorld` owns ONE pybullet client (no module-level client; every call passes
``physicsClientId``). It is not thread-safe: run it from one thread, or serialise calls
(``yumi_sim.cell.SimCell.lock``).

Geometry comes from configuration, never from code: the robot from ``urdf/yumi.urdf`` and
``config/robot.yaml``, racks from ``config/racks.yaml`` (a floor plus physical hole walls as
boxes), tubes from ``config/tubes.yaml`` (a transparent body cylinder as the base link and an
opaque cap cylinder as link 0, so a depth sensor can tell them apart), physics from
``config/sim.yaml``.

Racks are static bodies: they do not slide when touched; the rack-shift fault moves them with
:meth:`SimWorld.set_rack_pose_world`. Tubes are dynamic and stand in their holes; after the
constructor lets them settle they sleep (cheap) until something touches them.

Self-collision in the physics is between the two arms only: a link never collides with its
own ancestors (its arm, the torso), which keeps a sub-step cheap; complete self-collision
checking (``config/robot.yaml`` disabled pairs) is the planners' job.

Grasping: pybullet friction grasps of 8-12 g tubes are not reliable, so a held tube is a
fixed constraint to the gripper, created only when both fingers press on the same tube with at
least ``grasp.min_finger_force_n`` each. While held, the fingers stand at the width where they
met the tube and :meth:`SimWorld.finger_contact_force_n` reports the commanded force (a
force-limited servo blocked by the tube); they do not touch it physically. The tube is
released when the fingers are commanded open beyond that width, or by
:meth:`SimWorld.release_grasp` (the slip fault: the tube falls, the fingers close on nothing);
the fingers touch it again once they are clear of it.

Fingers: a force-limited servo per finger (speed proportional to the error, capped at
``fingers.max_speed_m_s``; the commanded force is the motor's limit). Arms: position control
holding the last reference, motor torque limited to the URDF's effort limits.

Frames: ``world`` as in ``config/robot.yaml`` (table top, x forward, z up). A tube's pose is
the centre of its bottom face with z along its axis. Units: metres, radians, seconds, newtons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np
import pybullet as pb

from tube_common.config import RackType, TubeType
from tube_common.errors import StateError, TubeError
from tube_common.plan import Arm
from tube_common.problem import EMPTY, Problem, RackProblem, problem_to_yaml
from tube_common.robot import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from yumi_sim.markers import rack_box_geometry
from yumi_sim.robot_config import RobotConfig, load_robot_config
from yumi_sim.scene import Scene, SceneRack, rotation_from_rpy
from yumi_sim.sim_config import SimConfig, load_sim_config

__all__ = ["SimConfig", "SimTube", "SimWorld", "TubeEvent", "load_sim_config", "JOINT_STATE_NAMES"]

#: Joint names of :meth:`SimWorld.joint_state`: 14 arm joints (left, right; chain order), 4 fingers.
JOINT_STATE_NAMES: tuple[str, ...] = (
    ARM_JOINT_NAMES[Arm.LEFT] + ARM_JOINT_NAMES[Arm.RIGHT] + FINGER_JOINT_NAMES[Arm.LEFT] + FINGER_JOINT_NAMES[Arm.RIGHT]
)


#: Time constant of the finger position servo [s]: speed = error / this, capped at the max speed.
FINGER_SERVO_TIME_CONSTANT_S = 0.02
#: Ticks simulated inside the constructor (not counted in sim_time_s) so that tubes settle.
SETTLE_TICKS = 25


@dataclass(frozen=True)
class SimTube:
    """One simulated tube.

    Attributes:
        tube_id: stable name, ``<rack>_<row>_<col>`` of the hole it started in.
        type_char: its type character in the scene (``1``-``9``).
        tube_type: its geometry.
        body_id: pybullet body (base link = body cylinder, link 0 = cap).
    """

    tube_id: str
    type_char: str
    tube_type: TubeType
    body_id: int

    @property
    def body_height_m(self) -> float:
        """Height of the body cylinder below the cap [m]."""
        return self.tube_type.height_m - self.tube_type.cap_height_m

    @property
    def grasp_diameter_m(self) -> float:
        """Diameter where the fingers close (on the cap or the body) [m]."""
        t = self.tube_type
        return t.cap_diameter_m if t.grasp_below_top_m < t.cap_height_m else t.diameter_m


@dataclass(frozen=True)
class TubeEvent:
    """A tube that came out of a hole or a gripper without being held, or leans in its hole
    (:meth:`SimWorld.watch_tubes`).

    Attributes:
        kind: ``out`` (neither held nor standing in a hole any more) or ``lean`` (standing in a
            hole, not held, tilted more than a tube can lean within the hole's walls).
        tube_id: the tube (``<rack>_<row>_<col>`` of the hole it started in).
        type_char: its type character.
        sim_time_s: simulated time of the sample that saw it [s].
        came_from: ``rack[row,col]`` of the hole it stood in, or ``the <arm> gripper`` (``out``);
            the hole it leans in (``lean``).
        xyz_world_m: its bottom centre at that sample [m].
        tilt_deg: angle of its axis from the vertical [deg].
        touched_by: what touched it last before (a robot link, or another tube held by a gripper),
            or None if nothing did since the watch began.
        touched_ago_s: how long before ``sim_time_s`` that touch was [s] (None with ``touched_by``).
        during: what the cell was doing (the caller's words, e.g. the executive's move), or None.
    """

    kind: str
    tube_id: str
    type_char: str
    sim_time_s: float
    came_from: str
    xyz_world_m: tuple[float, float, float]
    tilt_deg: float
    touched_by: str | None
    touched_ago_s: float | None
    during: str | None = None

    def message(self) -> str:
        """One line for a log or an operator."""
        x, y, z = self.xyz_world_m
        touch = (f"; last touched by {self.touched_by} {self.touched_ago_s:.2f} s before"
                 if self.touched_by is not None else "; nothing of the robot touched it before")
        what = (f"leans {self.tilt_deg:.0f} deg in {self.came_from}" if self.kind == "lean" else
                f"came out of {self.came_from} without being held")
        return (f"tube {self.tube_id} (type {self.type_char}) {what} at t = {self.sim_time_s:.2f} s: "
                f"now at ({x:.3f}, {y:.3f}, {z:.3f}) m, tilted {self.tilt_deg:.0f} deg"
                f"{touch}" + (f"; {self.during}" if self.during else ""))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "tube": self.tube_id, "type": self.type_char, "sim_time_s": round(self.sim_time_s, 3),
                "came_from": self.came_from, "xyz": [round(v, 4) for v in self.xyz_world_m],
                "tilt_deg": round(self.tilt_deg, 1), "touched_by": self.touched_by,
                "touched_ago_s": None if self.touched_ago_s is None else round(self.touched_ago_s, 3),
                "during": self.during, "message": self.message()}


@dataclass
class _Grasp:
    held: str | None = None
    constraint: int | None = None
    held_width_m: float | None = None  # finger opening when the tube was grasped
    slipped: str | None = None  # tube whose contacts with the fingers are off after a slip


def _quat(rpy: tuple[float, float, float] | np.ndarray) -> tuple[float, float, float, float]:
    return tuple(pb.getQuaternionFromEuler([float(v) for v in rpy]))  # type: ignore[return-value]


def _matrix(quat_xyzw: Any) -> np.ndarray:
    return np.array(pb.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)


class SimWorld:
    """A pybullet world built from a scene.

    Args:
        scene: the validated scene (``yumi_sim.scene.load_scene``).
        gui: open the pybullet GUI (one per process) instead of DIRECT.
        time_step_s: one :meth:`step` [s] (physics sub-steps inside it per ``config/sim.yaml``).
        config: simulator configuration (default ``config/sim.yaml``).
        robot: robot configuration (default ``config/robot.yaml``).

    Raises:
        StateError: pybullet cannot connect or load the robot.
    """

    def __init__(self, scene: Scene, *, gui: bool = False, time_step_s: float = 0.004,
                 config: SimConfig | None = None, robot: RobotConfig | None = None) -> None:
        if not (math.isfinite(time_step_s) and 1e-4 <= time_step_s <= 0.02):
            raise TubeError(f"time_step_s {time_step_s!r} outside [0.0001, 0.02] s")
        self._cfg = config if config is not None else load_sim_config()
        self._robot_cfg = robot if robot is not None else load_robot_config()
        self._scene = scene
        self.time_step_s = float(time_step_s)
        self._sim_time_s = 0.0
        self._closed = False
        cid = pb.connect(pb.GUI if gui else pb.DIRECT)
        if cid < 0:
            raise StateError("pybullet: cannot connect (a GUI is already open in this process?)")
        self.client = cid
        try:
            self._build()
        except Exception:
            pb.disconnect(physicsClientId=cid)
            self._closed = True
            raise

    # ----------------------------------------------------------------------------- building
    def _build(self) -> None:
        cid, cfg = self.client, self._cfg
        if self.client >= 0 and pb.getConnectionInfo(cid)["connectionMethod"] == pb.GUI:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=cid)
            pb.resetDebugVisualizerCamera(1.3, 90.0, -35.0, [0.3, 0.0, 0.1], physicsClientId=cid)
        pb.setGravity(0.0, 0.0, -cfg.gravity_m_s2, physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=self.time_step_s, numSubSteps=cfg.substeps,
                                     numSolverIterations=cfg.solver_iterations,
                                     contactBreakingThreshold=cfg.contact_breaking_threshold_m, physicsClientId=cid)
        self._grasp = {arm: _Grasp() for arm in Arm}
        self._build_table()
        self._build_robot()
        self._racks: dict[str, SceneRack] = {}
        self._rack_body: dict[str, int] = {}
        self._rack_pose: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {}
        tubes: dict[str, SimTube] = {}
        for rack in self._scene.racks:
            self._racks[rack.name] = rack
            self._rack_body[rack.name] = self._build_rack(rack.rack_type, rack.xyz_world_m, rack.rpy_world_rad)
            self._rack_pose[rack.name] = (rack.xyz_world_m, rack.rpy_world_rad)
            T = rack.T_world_rack()
            for r, c, ch in rack.tubes():
                tube_type = self._scene.tube_types[ch]
                x, y, z = rack.rack_type.hole_center_in_rack(r, c)
                tube_id = f"{rack.name}_{r}_{c}"
                body = self._build_tube(tube_type, T, np.array([x, y, z]))
                tubes[tube_id] = SimTube(tube_id, ch, tube_type, body)
        self.tubes: Mapping[str, SimTube] = MappingProxyType(tubes)
        self._tube_by_body = {t.body_id: t for t in tubes.values()}
        self._watch_where: dict[str, str] | None = None  # tube id -> where the last watch sample saw it
        # tube id -> (what touched it, sim time, whether the robot or a held tube did it directly)
        self._last_touch: dict[str, tuple[str, float, bool]] = {}
        self._touch_recent_s = -math.inf  # sim time of the latest touch by the robot or a held tube
        self._tube_events: list[TubeEvent] = []
        self._leaning: set[str] = set()  # tubes in a hole the last watch sample saw leaning
        # Let the tubes settle onto the hole floors, then put them to sleep: a sleeping tube
        # costs nearly nothing per step (bullet would wait 2 s on its own); a touch wakes it.
        for _ in range(SETTLE_TICKS):
            pb.stepSimulation(physicsClientId=cid)
        for tube in tubes.values():
            pb.changeDynamics(tube.body_id, -1, activationState=pb.ACTIVATION_STATE_SLEEP, physicsClientId=cid)

    def _build_table(self) -> None:
        cid, t = self.client, self._robot_cfg.table
        half = [t.size_xy_m[0] / 2.0, t.size_xy_m[1] / 2.0, t.thickness_m / 2.0]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=list(t.color_rgba), physicsClientId=cid)
        pos = [t.center_xy_world_m[0], t.center_xy_world_m[1], t.top_z_world_m - t.thickness_m / 2.0]
        self.table_id = pb.createMultiBody(0.0, col, vis, pos, useMaximalCoordinates=True, physicsClientId=cid)
        pb.changeDynamics(self.table_id, -1, lateralFriction=self._cfg.table_friction,
                          restitution=self._cfg.restitution, physicsClientId=cid)

    def _build_robot(self) -> None:
        cid, cfg, rc = self.client, self._cfg, self._robot_cfg
        # Self-collision in the physics: between the two arms (and grippers) only; a link never
        # collides with its own ancestors (torso included). This keeps a sub-step near 0.15 ms
        # instead of 0.5 ms; full self-collision is the planners' job (robot.yaml disabled pairs).
        flags = pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS | pb.URDF_USE_INERTIA_FROM_FILE
        try:
            rid = pb.loadURDF(str(rc.urdf_path), useFixedBase=True, flags=flags, physicsClientId=cid)
        except pb.error as exc:
            raise StateError(f"pybullet cannot load {rc.urdf_path}: {exc}") from None
        self.robot_id = rid
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {}
        for j in range(pb.getNumJoints(rid, physicsClientId=cid)):
            info = pb.getJointInfo(rid, j, physicsClientId=cid)
            self._joint_index[info[1].decode()] = j
            self._link_index[info[12].decode()] = j
        self._link_index["world"] = -1
        self._link_name = {j: name for name, j in self._link_index.items()}
        missing = [n for n in JOINT_STATE_NAMES if n not in self._joint_index]
        if missing:
            raise StateError(f"{rc.urdf_path}: joints missing: {', '.join(missing)}")
        self._arm_idx = {arm: [self._joint_index[n] for n in ARM_JOINT_NAMES[arm]] for arm in Arm}
        self._finger_idx = {arm: [self._joint_index[n] for n in FINGER_JOINT_NAMES[arm]] for arm in Arm}
        self._finger_link = {arm: tuple(self._finger_idx[arm]) for arm in Arm}  # finger link = joint's child
        self._gripper_link = {arm: self._link_index[f"gripper_{arm.suffix}_base"] for arm in Arm}
        self._tcp_link = {arm: self._link_index[f"yumi_tcp_{arm.suffix}"] for arm in Arm}
        self._all_state_idx = [self._joint_index[n] for n in JOINT_STATE_NAMES]
        # The robot's foot stands on the table: no point computing that contact every sub-step.
        pb.setCollisionFilterPair(rid, self.table_id, self._link_index["yumi_body"], -1, 0, physicsClientId=cid)
        for a, b in rc.disabled_collision_pairs:
            if a in self._link_index and b in self._link_index:
                pb.setCollisionFilterPair(rid, rid, self._link_index[a], self._link_index[b], 0, physicsClientId=cid)
        self._effort = {arm: [pb.getJointInfo(rid, j, physicsClientId=cid)[10] for j in self._arm_idx[arm]] for arm in Arm}
        self._lower = {arm: np.array([pb.getJointInfo(rid, j, physicsClientId=cid)[8] for j in self._arm_idx[arm]]) for arm in Arm}
        self._upper = {arm: np.array([pb.getJointInfo(rid, j, physicsClientId=cid)[9] for j in self._arm_idx[arm]]) for arm in Arm}
        self._arm_target = {arm: np.array(rc.home_rad[arm], dtype=float) for arm in Arm}
        self._finger_target_m = {arm: cfg.finger_initial_opening_m for arm in Arm}
        self._finger_force_n = {arm: cfg.finger_default_force_n for arm in Arm}
        for arm in Arm:
            for j, q in zip(self._arm_idx[arm], rc.home_rad[arm]):
                pb.resetJointState(rid, j, q, physicsClientId=cid)
            for j in self._finger_idx[arm]:
                pb.resetJointState(rid, j, cfg.finger_initial_opening_m / 2.0, physicsClientId=cid)
                pb.changeDynamics(rid, j, lateralFriction=cfg.finger_friction, physicsClientId=cid)
            self._apply_arm(arm, None)
            self._apply_fingers(arm)

    def _build_rack(self, rt: RackType, xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> int:
        """A static compound body: the floor and the hole walls (boxes), rack frame at the bottom centre."""
        cid = self.client
        boxes = [([h / 2.0 for h in size], list(centre)) for centre, size in rack_box_geometry(rt)]
        kinds = [pb.GEOM_BOX] * len(boxes)
        halves = [b[0] for b in boxes]
        places = [b[1] for b in boxes]
        col = pb.createCollisionShapeArray(kinds, halfExtents=halves, collisionFramePositions=places, physicsClientId=cid)
        vis = pb.createVisualShapeArray(kinds, halfExtents=halves, visualFramePositions=places, physicsClientId=cid)
        # A static rigid body (maximal coordinates) rather than a fixed multibody.
        body = pb.createMultiBody(0.0, col, vis, list(xyz), _quat(rpy), useMaximalCoordinates=True,
                                  physicsClientId=cid)
        pb.changeVisualShape(body, -1, rgbaColor=list(rt.color_rgba), physicsClientId=cid)
        pb.changeDynamics(body, -1, lateralFriction=self._cfg.rack_friction, restitution=self._cfg.restitution,
                          physicsClientId=cid)
        return body

    def _build_tube(self, tt: TubeType, T_world_rack: np.ndarray, hole_floor_rack: np.ndarray) -> int:
        cid, cfg = self.client, self._cfg
        body_h = tt.height_m - tt.cap_height_m
        r_body, r_cap = tt.diameter_m / 2.0, tt.cap_diameter_m / 2.0
        col_body = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r_body, height=body_h, physicsClientId=cid)
        vis_body = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r_body, length=body_h, rgbaColor=list(tt.body_rgba),
                                        physicsClientId=cid)
        col_cap = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r_cap, height=tt.cap_height_m, physicsClientId=cid)
        vis_cap = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r_cap, length=tt.cap_height_m,
                                       rgbaColor=list(tt.cap_rgba), physicsClientId=cid)
        R = T_world_rack[:3, :3]
        centre = T_world_rack[:3, :3] @ (hole_floor_rack + np.array([0.0, 0.0, body_h / 2 + 1e-4])) + T_world_rack[:3, 3]
        quat = pb.getQuaternionFromEuler(_rpy_of(R))
        body = pb.createMultiBody(
            baseMass=tt.mass_kg * 0.8, baseCollisionShapeIndex=col_body, baseVisualShapeIndex=vis_body,
            basePosition=centre.tolist(), baseOrientation=quat,
            linkMasses=[tt.mass_kg * 0.2], linkCollisionShapeIndices=[col_cap], linkVisualShapeIndices=[vis_cap],
            linkPositions=[[0.0, 0.0, body_h / 2 + tt.cap_height_m / 2]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[pb.JOINT_FIXED], linkJointAxis=[[0, 0, 1]],
            physicsClientId=cid,
        )
        for link in (-1, 0):
            pb.changeDynamics(body, link, lateralFriction=cfg.tube_friction, rollingFriction=cfg.tube_rolling_friction,
                              spinningFriction=cfg.tube_rolling_friction, restitution=cfg.restitution,
                              physicsClientId=cid)
        # Resting tubes fall asleep (a sleeping body costs nearly nothing); a touch wakes them.
        pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=cid)
        return body

    # ------------------------------------------------------------------------------ control
    def _check_open(self) -> None:
        if self._closed:
            raise StateError("the simulated world is closed")

    def _apply_arm(self, arm: Arm, dq: np.ndarray | None) -> None:
        n = len(self._arm_idx[arm])
        pb.setJointMotorControlArray(
            self.robot_id, self._arm_idx[arm], pb.POSITION_CONTROL,
            targetPositions=self._arm_target[arm].tolist(),
            targetVelocities=(dq.tolist() if dq is not None else [0.0] * n),
            forces=self._effort[arm],
            positionGains=[self._cfg.arm_position_gain] * n, velocityGains=[self._cfg.arm_velocity_gain] * n,
            physicsClientId=self.client,
        )

    def _apply_fingers(self, arm: Arm) -> None:
        """Servo-gripper model: each finger runs at a speed proportional to its error (capped at the
        configured speed) with the commanded force as the motor's limit, so a finger blocked by a
        tube squeezes it with that force. Re-applied every tick."""
        half = self._finger_target_m[arm] / 2.0
        g = self._grasp[arm]
        if g.held is not None and g.held_width_m is not None:
            half = max(half, g.held_width_m / 2.0)  # the fingers stand on the held tube
        vmax = self._cfg.finger_max_speed_m_s
        states = pb.getJointStates(self.robot_id, self._finger_idx[arm], physicsClientId=self.client)
        velocities = [min(vmax, max(-vmax, (half - st[0]) / FINGER_SERVO_TIME_CONSTANT_S)) for st in states]
        pb.setJointMotorControlArray(self.robot_id, self._finger_idx[arm], pb.VELOCITY_CONTROL,
                                     targetVelocities=velocities, forces=[self._finger_force_n[arm]] * 2,
                                     physicsClientId=self.client)

    @property
    def sim_time_s(self) -> float:
        """Simulated time since construction [s]."""
        return self._sim_time_s

    @property
    def scene(self) -> Scene:
        """The scene the world was built from."""
        return self._scene

    @property
    def robot_config(self) -> RobotConfig:
        """The robot configuration in use."""
        return self._robot_cfg

    @property
    def config(self) -> SimConfig:
        """The simulator configuration in use."""
        return self._cfg

    def step(self, n: int = 1) -> None:
        """Advance ``n`` ticks of ``time_step_s`` (each with the configured physics sub-steps)."""
        self._check_open()
        for _ in range(int(n)):
            for arm in Arm:
                self._apply_fingers(arm)
            pb.stepSimulation(physicsClientId=self.client)
            self._sim_time_s += self.time_step_s
            self._update_grasps()
            if self._watch_where is not None:
                self._record_touches()

    def set_arm_target_rad(self, arm: Arm, q_rad: Any, dq_rad_s: Any = None) -> None:
        """Hold ``arm`` at joint reference ``q_rad`` (7, chain order) under position control.

        Args:
            arm: which arm.
            q_rad: 7 joint positions [rad], clipped to the URDF limits.
            dq_rad_s: optional 7 reference velocities [rad/s] (feed-forward; default 0).

        Raises:
            TubeError: not 7 finite values.
        """
        self._check_open()
        q = np.asarray(q_rad, dtype=float).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise TubeError(f"arm {arm.value}: expected 7 finite joint positions [rad], got {q_rad!r}")
        dq = None
        if dq_rad_s is not None:
            dq = np.asarray(dq_rad_s, dtype=float).reshape(-1)
            if dq.shape != (7,) or not np.all(np.isfinite(dq)):
                raise TubeError(f"arm {arm.value}: expected 7 finite joint velocities [rad/s], got {dq_rad_s!r}")
        self._arm_target[arm] = np.clip(q, self._lower[arm], self._upper[arm])
        self._apply_arm(arm, dq)

    def arm_target_rad(self, arm: Arm) -> np.ndarray:
        """The reference the arm is held at (7,) [rad]."""
        return self._arm_target[arm].copy()

    def _arm_states(self, arm: Arm) -> list:
        self._check_open()
        return pb.getJointStates(self.robot_id, self._arm_idx[arm], physicsClientId=self.client)

    def arm_q_rad(self, arm: Arm) -> np.ndarray:
        """Measured joint positions (7,) in chain order [rad]."""
        return np.array([s[0] for s in self._arm_states(arm)])

    def arm_dq_rad_s(self, arm: Arm) -> np.ndarray:
        """Measured joint velocities (7,) in chain order [rad/s]."""
        return np.array([s[1] for s in self._arm_states(arm)])

    def arm_torque_nm(self, arm: Arm) -> np.ndarray:
        """Motor torques (7,) applied during the last physics sub-step, chain order [N m]."""
        return np.array([s[3] for s in self._arm_states(arm)])

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities, efforts (each (18,)) of :data:`JOINT_STATE_NAMES` [rad|m, rad/s|m/s, N m|N]."""
        self._check_open()
        states = pb.getJointStates(self.robot_id, self._all_state_idx, physicsClientId=self.client)
        return (np.array([s[0] for s in states]), np.array([s[1] for s in states]), np.array([s[3] for s in states]))

    def finger_opening_m(self, arm: Arm) -> float:
        """Distance between the finger pads [m] (0 closed, 0.05 fully open)."""
        self._check_open()
        states = pb.getJointStates(self.robot_id, self._finger_idx[arm], physicsClientId=self.client)
        return float(states[0][0] + states[1][0])

    def command_fingers(self, arm: Arm, opening_m: float, max_force_n: float) -> None:
        """Drive the fingers towards ``opening_m`` [m] pushing with at most ``max_force_n`` [N] each.

        Values are clipped to [0, max opening] and [0, the gripper's max force].
        """
        self._check_open()
        if not (math.isfinite(opening_m) and math.isfinite(max_force_n)):
            raise TubeError(f"gripper {arm.value}: opening {opening_m!r} m and force {max_force_n!r} N must be finite")
        rc = self._robot_cfg
        self._finger_target_m[arm] = min(max(float(opening_m), 0.0), rc.gripper_max_opening_m)
        self._finger_force_n[arm] = min(max(float(max_force_n), 0.0), rc.gripper_max_force_n)
        self._apply_fingers(arm)

    def _finger_forces(self, arm: Arm) -> list[dict[int, float]]:
        """Per finger: body id -> total normal force [N] of its contacts in the last sub-step."""
        out = []
        for link in self._finger_link[arm]:
            forces: dict[int, float] = {}
            for cp in pb.getContactPoints(bodyA=self.robot_id, linkIndexA=link, physicsClientId=self.client):
                forces[cp[2]] = forces.get(cp[2], 0.0) + float(cp[9])
            out.append(forces)
        return out

    def finger_contact_force_n(self, arm: Arm) -> float:
        """Grip force [N]: the smaller of the two fingers' total contact normal forces (0 if one touches nothing)."""
        self._check_open()
        if self._grasp[arm].held is not None:
            # The fingers stand on the held tube and the force-limited servo pushes with the
            # commanded force (the squeeze itself is carried by the grasp constraint).
            return float(self._finger_force_n[arm]) if self._finger_target_m[arm] < self._grasp[arm].held_width_m else 0.0
        return float(min(sum(f.values()) for f in self._finger_forces(arm)))

    def held_tube(self, arm: Arm) -> str | None:
        """Id of the tube ``arm`` holds, or None."""
        return self._grasp[arm].held

    def release_grasp(self, arm: Arm) -> str | None:
        """Drop whatever ``arm`` holds, even with closed fingers (the slip fault); returns its id or None."""
        self._check_open()
        g = self._grasp[arm]
        tube_id = g.held
        if tube_id is None:
            return None
        self._drop(arm)
        g.slipped = tube_id  # the fingers keep not touching it until they open (see _update_grasps)
        return tube_id

    def _set_finger_tube_collision(self, arm: Arm, body: int, enable: bool) -> None:
        for link in self._finger_link[arm]:
            for tube_link in (-1, 0):
                pb.setCollisionFilterPair(self.robot_id, body, link, tube_link, int(enable), physicsClientId=self.client)

    def _drop(self, arm: Arm) -> None:
        g = self._grasp[arm]
        if g.constraint is not None:
            pb.removeConstraint(g.constraint, physicsClientId=self.client)
        g.held, g.constraint, g.held_width_m = None, None, None

    def _update_grasps(self) -> None:
        cfg = self._cfg
        for arm in Arm:
            g = self._grasp[arm]
            if g.slipped is not None:
                tube = self.tubes[g.slipped]
                opening = self.finger_opening_m(arm)
                far = np.linalg.norm(self.tube_pose_world(tube.tube_id)[0] - self.tcp_pose_world(arm)[0]) > 0.15
                if opening > tube.grasp_diameter_m + cfg.grasp_release_margin_m or far:
                    self._set_finger_tube_collision(arm, tube.body_id, True)
                    g.slipped = None
            if g.held is not None:
                tube = self.tubes[g.held]
                if self._finger_target_m[arm] > g.held_width_m + cfg.grasp_release_margin_m:
                    self._drop(arm)  # the fingers open: the tube stays where it is
                    g.slipped = tube.tube_id  # finger contacts come back once they are clear of it
                continue
            if self._finger_target_m[arm] >= self._robot_cfg.gripper_max_opening_m:
                continue  # opening fully: no new grasp
            f_a, f_b = self._finger_forces(arm)
            for body, force in f_a.items():
                tube = self._tube_by_body.get(body)
                if tube is None or tube.tube_id == g.slipped or any(
                        other.held == tube.tube_id for other in self._grasp.values()):
                    continue
                if force >= cfg.grasp_min_finger_force_n and f_b.get(body, 0.0) >= cfg.grasp_min_finger_force_n:
                    self._attach(arm, tube)
                    break

    def _attach(self, arm: Arm, tube: SimTube) -> None:
        cid = self.client
        link = self._gripper_link[arm]
        ls = pb.getLinkState(self.robot_id, link, computeForwardKinematics=True, physicsClientId=cid)
        pos_t, orn_t = pb.getBasePositionAndOrientation(tube.body_id, physicsClientId=cid)
        inv_pos, inv_orn = pb.invertTransform(ls[0], ls[1])
        rel_pos, rel_orn = pb.multiplyTransforms(inv_pos, inv_orn, pos_t, orn_t)
        c = pb.createConstraint(self.robot_id, link, tube.body_id, -1, pb.JOINT_FIXED, [0, 0, 0],
                                parentFramePosition=rel_pos, childFramePosition=[0, 0, 0],
                                parentFrameOrientation=rel_orn, childFrameOrientation=[0, 0, 0, 1],
                                physicsClientId=cid)
        pb.changeConstraint(c, maxForce=self._cfg.grasp_constraint_max_force_n, physicsClientId=cid)
        g = self._grasp[arm]
        g.held, g.constraint, g.held_width_m = tube.tube_id, c, self.finger_opening_m(arm)
        # While held, the fingers do not touch the tube physically (the constraint carries it);
        # this avoids a squeeze fight between the contacts and the constraint.
        self._set_finger_tube_collision(arm, tube.body_id, False)

    # ------------------------------------------------------------------------------ poses
    def tube_pose_world(self, tube_id: str) -> tuple[np.ndarray, np.ndarray]:
        """Pose of a tube's bottom centre (z along its axis): (xyz (3,) [m], quaternion xyzw (4,)).

        Raises:
            TubeError: unknown tube id (the message lists a few known ids).
        """
        self._check_open()
        tube = self.tubes.get(tube_id)
        if tube is None:
            raise TubeError(f"no tube {tube_id!r}; tubes: {', '.join(sorted(self.tubes)[:8])}...")
        pos, orn = pb.getBasePositionAndOrientation(tube.body_id, physicsClientId=self.client)
        axis = _matrix(orn)[:, 2]
        return np.asarray(pos) - axis * tube.body_height_m / 2.0, np.asarray(orn)

    def rack_pose_world(self, name: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(xyz [m], rpy [rad]) of rack ``name``'s frame (bottom centre) in world."""
        self._check_open()
        if name not in self._rack_pose:
            raise TubeError(f"no rack {name!r}; racks: {', '.join(self._rack_pose)}")
        return self._rack_pose[name]

    def T_world_rack(self, name: str) -> np.ndarray:
        """Homogeneous transform (4, 4) of rack ``name``'s frame in world."""
        xyz, rpy = self.rack_pose_world(name)
        T = np.eye(4)
        T[:3, :3] = rotation_from_rpy(rpy)
        T[:3, 3] = xyz
        return T

    def set_rack_pose_world(self, name: str, xyz: Any, rpy: Any) -> None:
        """Move rack ``name`` (and the tubes standing in it) to a new pose (the rack-shift fault).

        Args:
            name: the rack.
            xyz: new position of the rack frame in world [m].
            rpy: new orientation [rad].
        """
        self._check_open()
        T_old = self.T_world_rack(name)
        xyz_a, rpy_a = np.asarray(xyz, dtype=float).reshape(-1), np.asarray(rpy, dtype=float).reshape(-1)
        if xyz_a.shape != (3,) or rpy_a.shape != (3,) or not (np.all(np.isfinite(xyz_a)) and np.all(np.isfinite(rpy_a))):
            raise TubeError(f"rack {name!r}: pose needs 3 finite xyz [m] and 3 finite rpy [rad]")
        inside = [tid for tid, hole in self._tube_holes().items() if hole[0] == name]
        new_xyz = (float(xyz_a[0]), float(xyz_a[1]), float(xyz_a[2]))
        new_rpy = (float(rpy_a[0]), float(rpy_a[1]), float(rpy_a[2]))
        self._rack_pose[name] = (new_xyz, new_rpy)
        pb.resetBasePositionAndOrientation(self._rack_body[name], list(new_xyz), _quat(new_rpy), physicsClientId=self.client)
        T_delta = self.T_world_rack(name) @ np.linalg.inv(T_old)
        for tid in inside:
            body = self.tubes[tid].body_id
            pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
            T = np.eye(4)
            T[:3, :3] = _matrix(orn)
            T[:3, 3] = pos
            T = T_delta @ T
            pb.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), pb.getQuaternionFromEuler(_rpy_of(T[:3, :3])),
                                               physicsClientId=self.client)
            pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def tcp_pose_world(self, arm: Arm) -> tuple[np.ndarray, np.ndarray]:
        """Pose of ``yumi_tcp_{l,r}``: (xyz (3,) [m], quaternion xyzw (4,))."""
        self._check_open()
        ls = pb.getLinkState(self.robot_id, self._tcp_link[arm], computeForwardKinematics=True,
                             physicsClientId=self.client)
        return np.asarray(ls[4]), np.asarray(ls[5])

    # ------------------------------------------------------------------------ ground truth
    def _holders(self) -> dict[str, Arm]:
        """tube id -> the arm whose gripper holds it, for the tubes held now."""
        return {g.held: arm for arm, g in self._grasp.items() if g.held is not None}

    def _tube_holes(self) -> dict[str, tuple[str, int, int]]:
        """tube id -> (rack, row, col) for every tube standing in a hole and not held."""
        return self._tube_holes_and_tilts()[0]

    def _tube_holes_and_tilts(self) -> tuple[dict[str, tuple[str, int, int]], dict[str, float]]:
        """:meth:`_tube_holes`, and the tilt of each of those tubes from its rack's axis [rad]."""
        cfg = self._cfg
        tilts: dict[str, float] = {}
        held = self._holders()
        inv = {name: np.linalg.inv(self.T_world_rack(name)) for name in self._racks}
        out: dict[str, tuple[str, int, int]] = {}
        for tube in self.tubes.values():
            if tube.tube_id in held:
                continue
            bottom, orn = self.tube_pose_world(tube.tube_id)
            axis = _matrix(orn)[:, 2]
            probe = np.append(bottom + axis * cfg.probe_above_bottom_m, 1.0)
            for name, rack in self._racks.items():
                rt = rack.rack_type
                x, y, z = (inv[name] @ probe)[:3]
                tilt = math.acos(max(-1.0, min(1.0, float(axis @ self.T_world_rack(name)[:3, 2]))))
                col = int(round(x / rt.pitch_x_m + (rt.cols - 1) / 2.0))
                row = int(round((rt.rows - 1) / 2.0 - y / rt.pitch_y_m))
                if not (0 <= row < rt.rows and 0 <= col < rt.cols):
                    continue
                cx, cy, _ = rt.hole_center_in_rack(row, col)
                if (abs(x - cx) < rt.hole_x_m / 2 and abs(y - cy) < rt.hole_y_m / 2
                        and rt.base_m - 0.005 <= z <= rt.height_m and tilt <= cfg.max_tilt_in_hole_rad):
                    out[tube.tube_id] = (name, row, col)
                    tilts[tube.tube_id] = tilt
                    break
        return out, tilts

    def _record_touches(self) -> None:
        """What touches each tube now (the tube watch, every tick once :meth:`watch_tubes` ran):
        robot links, tubes held by a gripper, and tubes the robot touched within the last second."""
        cid, t = self.client, self._sim_time_s
        contacts = pb.getContactPoints(bodyA=self.robot_id, physicsClientId=cid)
        holding = any(g.held is not None for g in self._grasp.values())
        if not contacts and not holding and t - self._touch_recent_s > 1.0:
            return  # the usual tick: nothing touched, nothing held, nothing pushed lately (no allocation)
        held = self._holders()
        by_body = self._tube_by_body
        for c in contacts:
            tube = by_body.get(c[2])
            if tube is not None and tube.tube_id not in held:
                self._last_touch[tube.tube_id] = (self._link_name.get(c[3], f"robot link {c[3]}"), t, True)
                self._touch_recent_s = t
        for tube_id, arm in held.items():
            for c in pb.getContactPoints(bodyA=self.tubes[tube_id].body_id, physicsClientId=cid):
                other = by_body.get(c[2])
                if other is not None and other.tube_id not in held:
                    self._last_touch[other.tube_id] = (f"tube {tube_id} held by the {arm.value} gripper", t, True)
                    self._touch_recent_s = t
        # one level of pushing: a tube the robot touched within the last second touching another
        for tube_id, (who, when, direct) in list(self._last_touch.items()):
            if t - when > 1.0 or not direct or tube_id in held:
                continue
            for c in pb.getContactPoints(bodyA=self.tubes[tube_id].body_id, physicsClientId=cid):
                other = by_body.get(c[2])
                if other is not None and other.tube_id not in held and other.tube_id != tube_id:
                    mine = self._last_touch.get(other.tube_id)
                    if mine is None or mine[1] < when:
                        self._last_touch[other.tube_id] = (f"tube {tube_id} pushed by {who}", t, False)

    def watch_tubes(self, during: str | None = None) -> tuple[TubeEvent, ...]:
        """One sample of the tube watch: the tubes that came out of a hole or a gripper since the last one.

        Reports every tube that is now neither held nor standing in a hole but was one of those
        at the previous sample (``out``), and every tube in a hole that leans more than
        ``ground_truth.lean_report_deg`` of ``config/sim.yaml`` and did not before (``lean``), with
        the last thing that touched it. The first call only takes
        the starting picture; from then on every :meth:`step` records what touches each tube
        (robot links, tubes held by a gripper, and tubes the robot touched within the last second
        pushing others: a few microseconds per tick). Call it every few ticks (the ``tube_watch``
        component: 10 Hz); the events are kept for :meth:`ground_truth`.

        Args:
            during: what the cell is doing now (kept in the events), e.g. the executive's move.
        """
        self._check_open()
        t = self._sim_time_s
        held = self._holders()
        holes, tilts = self._tube_holes_and_tilts()
        where = {tid: f"{r}[{row},{col}]" for tid, (r, row, col) in holes.items()}
        where.update({tid: f"the {arm.value} gripper" for tid, arm in held.items()})
        lean = math.radians(self._cfg.lean_report_deg)
        leaning = {tid for tid, tilt in tilts.items() if tilt > lean}
        previous, self._watch_where = self._watch_where, where
        was_leaning = self._leaning
        # a tube counts as leaning again only once it stood upright (half the threshold) in between
        self._leaning = leaning | {tid for tid in was_leaning if tid in tilts and tilts[tid] > lean / 2}
        if previous is None:
            return ()
        found = [("out", tid, previous[tid]) for tid in sorted(set(previous) - set(where))]
        found += [("lean", tid, where[tid]) for tid in sorted(leaning - was_leaning)]
        events = []
        for kind, tube_id, place in found:
            bottom, orn = self.tube_pose_world(tube_id)
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(_matrix(orn)[2, 2])))))
            touch = self._last_touch.get(tube_id)
            events.append(TubeEvent(kind, tube_id, self.tubes[tube_id].type_char, t, place,
                                    tuple(float(v) for v in bottom), tilt,  # type: ignore[arg-type]
                                    touch[0] if touch else None, t - touch[1] if touch else None, during))
        self._tube_events.extend(events)
        return tuple(events)

    @property
    def tube_events(self) -> tuple[TubeEvent, ...]:
        """Every event :meth:`watch_tubes` reported so far, oldest first."""
        return tuple(self._tube_events)

    def ground_truth(self) -> dict[str, Any]:
        """What is where, from the physics: every rack's present contents and the loose tubes.

        Returns:
            ``{"racks": [{name, rack_type, state (rows of characters), goal (the scene's or None),
            pose: {xyz, rpy}}], "tube_types": {char: name}, "loose_tubes": [{id, type, xyz,
            held_by (arm value or None)}], "tube_events": [TubeEvent.to_dict(), ...]}``
            (the tube watch's events, if it runs); lengths [m], angles [rad].
        """
        holes = self._tube_holes()
        grids = {name: [list(EMPTY * r.rack_type.cols) for _ in range(r.rack_type.rows)] for name, r in self._racks.items()}
        for tid, (name, row, col) in holes.items():
            grids[name][row][col] = self.tubes[tid].type_char
        racks = []
        for name, rack in self._racks.items():
            xyz, rpy = self._rack_pose[name]
            racks.append({"name": name, "rack_type": rack.rack_type.name,
                          "state": tuple("".join(row) for row in grids[name]), "goal": rack.goal,
                          "pose": {"xyz": [round(v, 6) for v in xyz], "rpy": [round(v, 6) for v in rpy]}})
        held_by = {tid: arm.value for tid, arm in self._holders().items()}
        loose = []
        for tid in sorted(set(self.tubes) - set(holes)):
            bottom, _ = self.tube_pose_world(tid)
            loose.append({"id": tid, "type": self.tubes[tid].type_char,
                          "xyz": [round(float(v), 4) for v in bottom], "held_by": held_by.get(tid)})
        types = {ch: t.name for ch, t in self._scene.tube_types.items()}
        return {"racks": racks, "tube_types": types, "loose_tubes": loose,
                "tube_events": [e.to_dict() for e in self._tube_events]}

    def ground_truth_yaml(self) -> str:
        """:meth:`ground_truth` in the problem format (a scene file; ``loose_tubes`` as an extra key)."""
        gt = self.ground_truth()
        racks = [RackProblem(name=e["name"], rack_type=e["rack_type"], state=e["state"], goal=e["goal"],
                             raw=MappingProxyType({"pose": e["pose"]})) for e in gt["racks"]]
        problem = Problem(racks=tuple(racks), tube_types=MappingProxyType(gt["tube_types"]),
                          extra=MappingProxyType({"loose_tubes": gt["loose_tubes"], "tube_events": gt["tube_events"]}))
        return problem_to_yaml(problem)

    def close(self) -> None:
        """Disconnect from pybullet; idempotent."""
        if not self._closed:
            self._closed = True
            try:
                pb.disconnect(physicsClientId=self.client)
            except pb.error:
                pass

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _rpy_of(R: np.ndarray) -> list[float]:
    """URDF rpy [rad] of a rotation matrix (inverse of ``rotation_from_rpy``)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = math.atan2(-float(R[0, 1]), float(R[1, 1]))
    return [roll, pitch, yaw]
