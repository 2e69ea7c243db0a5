"""The executor of the arrange flow on this cell: the EGM loop, the CAN grippers, safe recovery.

:class:`CellExecutor` adapts :class:`tube_exec.executor.MoveExecutor` (one move over EGM and
CAN) to the arrange job's executor interface (``execute(move, cancel)``, ``recover()``), and
owns the recovery that puts the robot in a known, safe state after a fault without losing the
tube it may hold:

1. restart the controller's EGM session where it stopped (the controller's RWS restart; here
   ``/yumi_sim/restart_egm``), clear latched faults, and clear a gripper fault;
2. if the arm still holds the tube: when the TCP is on the target hole's place-down line with
   the tube's foot well inside the hole (at most ``release_above_seat_m`` above the seat), open
   and rise; otherwise (lift, transit, high in the place-down) go back the way it came —
   reverse the executed joint paths to the grip pose in the source hole — open there and rise,
   so the tube stands where it stood before the move (a tube let go above a hole would fall
   and lean);
3. if it holds nothing but its TCP is on a hole's straight line (pick-up or place-down),
   rise along that line first (a joint move home from inside the rack would sweep the fingers
   through the tubes);
4. move every arm home.

Only ``execute`` and ``recover`` move the robot, and never at the same time.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tube_common.errors import StateError, TubeError
from tube_common.plan import Arm, GripperStep, JointPathStep, MovePlan
from tube_exec.arrange import StepOutcome

__all__ = ["CellExecutor", "OpenGripper", "RetreatPath", "build_executor", "plan_retreat", "reverse_path_to"]



def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point ``p`` to the segment ``a``-``b`` (any dimension, same units)."""
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - p))


def reverse_path_to(q_now: Sequence[float], waypoints: Sequence[Sequence[float]]) -> list[tuple[float, ...]]:
    """The way back from ``q_now`` (somewhere on the polyline ``waypoints``) to its first point.

    Finds the segment nearest to ``q_now`` and returns ``[q_now, w_i, w_{i-1}, ..., w_0]`` (joint
    values, same units as given), so that the arm retraces exactly the path it came along.
    """
    q = np.asarray(q_now, dtype=float)
    W = np.asarray(waypoints, dtype=float)
    best_i, best_d = 0, float("inf")
    for i in range(len(W) - 1):
        d = _segment_distance(q, W[i], W[i + 1])
        if d < best_d:
            best_i, best_d = i, d
    path = [tuple(float(v) for v in q)] + [tuple(float(v) for v in W[j]) for j in range(best_i, -1, -1)]
    out = [path[0]]
    for p in path[1:]:
        if np.max(np.abs(np.asarray(p) - np.asarray(out[-1]))) > 1e-6:
            out.append(p)
    return out


class CellExecutor:
    """EGM + CAN execution of moves and recovery (see the module docstring).

    Args:
        ports: EGM port per arm to listen on (``config/egm.yaml``).
        home_rad: per arm, the home configuration [rad] (``config/robot.yaml``).
        exec_cfg, grip_cfg: the executive's and the grippers' configuration.
    """

    def __init__(self, ports: Mapping[Arm, int], home_rad: Mapping[Arm, Sequence[float]], exec_cfg: Any,
                 grip_cfg: Any, kinematics: Mapping[Arm, Any], host: str = "127.0.0.1") -> None:
        self._ports = dict(ports)
        self._host = host
        self._home = {arm: tuple(float(v) for v in q) for arm, q in home_rad.items()}
        self._exec_cfg = exec_cfg
        self._grip_cfg = grip_cfg
        self._kinematics = dict(kinematics)
        self._lock = threading.Lock()
        self._last: tuple[MovePlan, Any] | None = None
        self.loop = None
        self.mx = None
        self.grippers: dict[Arm, Any] = {}
        self._restart = None
        self._log = lambda *a: None
        self._joint_state_cls = None
        self.faults_seen: list[Any] = []

    # -- life cycle ---------------------------------------------------------------------------
    def start(self, rospy: Any, wait_s: float = 30.0) -> None:
        """Open the EGM loop and the grippers and wait until both arms and grippers answer.

        Raises:
            StateError: no EGM feedback or no gripper heartbeat within ``wait_s``.
        """
        from sensor_msgs.msg import JointState
        from tube_arrange.srv import RestartEgm

        from tube_exec.executor import MoveExecutor
        from tube_exec.gripper import CanGripper
        from tube_exec.limits import load_arm_limits
        from tube_exec.loop_process import open_loop

        self._joint_state_cls = JointState
        self._log = rospy.loginfo
        self.loop = open_loop(self._ports, self._exec_cfg, host=self._host)
        self.grippers = {arm: CanGripper(self._grip_cfg, arm, on_fault=self.faults_seen.append) for arm in Arm}
        self.mx = MoveExecutor(self.loop, self.grippers, {arm: load_arm_limits(arm) for arm in Arm}, self._exec_cfg,
                               on_fault=self.faults_seen.append)
        self._restart = rospy.ServiceProxy("/yumi_sim/restart_egm", RestartEgm)
        end = time.monotonic() + wait_s
        # Start both EGM sessions, as a driver starts the controller's RAPID program over RWS.
        try:
            rospy.wait_for_service("/yumi_sim/restart_egm", timeout=wait_s)
            resp = self._restart(arm="both")
        except (rospy.ROSException, rospy.ServiceException) as exc:
            raise StateError(f"cannot start the EGM sessions: {exc}") from None
        if not resp.ok:
            raise StateError(f"cannot start the EGM sessions: {resp.message}")
        while time.monotonic() < end:
            if all(self.loop.snapshot(arm).have_feedback for arm in Arm):
                break
            time.sleep(0.05)
        else:
            raise StateError(f"no EGM feedback from both arms within {wait_s} s (is the controller running?)")
        for arm, g in self.grippers.items():
            if not g.wait_ready(max(1.0, end - time.monotonic())):
                raise StateError(f"the {arm.value} gripper gives no heartbeat on the CAN bus")

    def close(self) -> None:
        for g in self.grippers.values():
            try:
                g.shutdown()
            except TubeError:
                pass
        if self.loop is not None:
            self.loop.close()

    # -- state --------------------------------------------------------------------------------
    def joint_state_msg(self) -> Any:
        """The arms' measured joints as ``sensor_msgs/JointState`` (14 arm joints, chain order)."""
        from tube_common.robot import ARM_JOINT_NAMES

        names, pos = [], []
        for arm in Arm:
            snap = self.loop.snapshot(arm)
            names += list(ARM_JOINT_NAMES[arm])
            pos += list(snap.feedback_q_rad)
        return self._joint_state_cls(name=names, position=pos)

    def joint_positions(self) -> dict[Arm, tuple[float, ...]]:
        return {arm: tuple(self.loop.snapshot(arm).feedback_q_rad) for arm in Arm}

    # -- moves --------------------------------------------------------------------------------
    def execute(self, move: MovePlan, cancel: threading.Event) -> StepOutcome:
        """Run one move; a cancel stops the moving arm safely (ruckig stop) and fails the move."""
        with self._lock:
            done = threading.Event()

            def watch() -> None:
                while not done.wait(0.02):
                    if cancel.is_set():
                        self.loop.stop(move.arm)
                        return

            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
            try:
                out = self.mx.execute(move)
            finally:
                done.set()
                watcher.join()
            self._last = (move, out)
        self._log("move %s -> %s (%s arm) %s: %s", move.from_hole, move.to_hole, move.arm.value,
                  "done" if out.success else f"failed at {out.failed_step}",
                  ", ".join(f"{r.name} {r.duration_s:.2f} s" for r in out.steps))
        if out.success:
            return StepOutcome(True)
        if cancel.is_set():
            return StepOutcome(False, "cancelled", "cancelled by the operator", out.failed_step or "")
        name = out.fault.name.value if out.fault is not None else "step_failed"
        return StepOutcome(False, name, out.reason, out.failed_step or "")

    def _restart_sessions(self) -> str:
        for arm in Arm:
            snap = self.loop.snapshot(arm)
            if not snap.states_ok or snap.faults:
                resp = self._restart(arm=arm.value)
                if not resp.ok:
                    return f"EGM restart of the {arm.value} arm failed: {resp.message}"
        time.sleep(0.1)  # a few cycles of the new session
        for arm in Arm:
            if not self.mx.recover(arm, timeout_s=2.0):
                faults = ", ".join(f.name.value for f in self.loop.snapshot(arm).faults)
                return f"the {arm.value} arm's faults do not clear ({faults})"
        return ""

    def _path(self, arm: Arm, name: str, waypoints: Sequence[Sequence[float]]) -> str:
        if len(waypoints) < 2:
            return ""
        out = self.mx.run_steps((JointPathStep(name=name, arm=arm, waypoints_rad=tuple(map(tuple, waypoints)),
                                               linear=True),))
        return "" if out.success else f"{name}: {out.reason}"

    def _gripper(self, arm: Arm, width_m: float) -> str:
        g = self.grippers[arm]
        st = g.status()
        if st.fault is not None:
            g.clear_fault()
        res = g.open(width_m)
        if not res.ok:  # it may still hold the tube: a second attempt opens again before rising
            return f"opening the {arm.value} gripper: {res.reason}"
        self.mx.holding[arm] = False
        return ""

    def recover(self, timeout_s: float = 10.0, retry_s: float = 0.5) -> tuple[bool, str]:
        """Bring the robot to a known, safe state after a failed move (see the module docstring).

        A cause that is still present (the controller not hearing us yet, the gripper bus still
        silent) makes an attempt fail with a fault; attempts repeat every ``retry_s`` until
        ``timeout_s`` [s] has passed, each one starting from where the robot is.
        """
        end = time.monotonic() + timeout_s
        with self._lock:
            while True:
                ok, why = self._recover_once(max(0.5, end - time.monotonic()))
                if ok or time.monotonic() + retry_s > end:
                    return ok, why
                time.sleep(retry_s)

    def _recover_once(self, wait_s: float) -> tuple[bool, str]:
        for arm, g in self.grippers.items():
            st = g.status()
            if st.fault is not None:
                fresh_s = self._grip_cfg.timing.heartbeat_timeout_s
                deadline = time.monotonic() + wait_s
                while g.status().heartbeat_age_s > fresh_s:
                    if time.monotonic() > deadline:
                        return False, f"the {arm.value} gripper is not back on the CAN bus ({st.fault})"
                    time.sleep(0.02)
                res = g.clear_fault()
                if not res.ok:
                    return False, f"the {arm.value} gripper's fault does not clear: {res.reason}"
        why = self._restart_sessions()
        if why:
            return False, why
        if self._last is not None and not self._last[1].success:
            move, out = self._last
            why = self._retreat(move, out)
            if why:
                return False, why
            self._last = None
        for arm in Arm:
            if self.mx.holding.get(arm):
                return False, f"the {arm.value} arm still holds a tube and has no way back"
        why = self._home_arms()
        if why:
            return False, why
        return True, "EGM running, grippers ready, both arms home"

    def home(self) -> tuple[bool, str]:
        """Both arms home, out of the sensor's view, where they are not already (within 0.005 rad);
        (ok, why not). For the look after the last move of a plan that did not end at home."""
        with self._lock:
            for arm in Arm:
                if self.mx.holding.get(arm):
                    return False, f"the {arm.value} arm holds a tube"
            why = self._home_arms()
            return (not why), why

    def _home_arms(self) -> str:
        for arm in Arm:
            q = self.loop.snapshot(arm).feedback_q_rad
            if np.max(np.abs(np.asarray(q) - np.asarray(self._home[arm]))) > 0.005:
                res = self.mx.move_to(arm, self._home[arm])
                if not res.success:
                    return f"{arm.value} arm home: {res.reason}"
        return ""

    def _retreat(self, move: MovePlan, out: Any) -> str:
        arm = move.arm
        actions = plan_retreat(move, out.failed_step or "", bool(self.mx.holding.get(arm)),
                               self.loop.snapshot(arm).feedback_q_rad, self._tcp_position_m(arm),
                               self._exec_cfg.execution.release_above_seat_m)
        for act in actions:
            if isinstance(act, OpenGripper):
                why = self._gripper(arm, act.width_m)
            else:
                # From where the arm is (within the settle tolerance of the path's first point).
                q_now = tuple(self.loop.snapshot(arm).feedback_q_rad)
                why = self._path(arm, act.name, [q_now] + list(act.waypoints_rad[1:]))
            if why:
                return why
        return ""

    def _tcp_position_m(self, arm: Arm) -> Callable[[Sequence[float]], np.ndarray]:
        kin = self._kinematics[arm]
        return lambda q: kin.fk_batch(np.asarray([q], dtype=float))[0, :3, 3]


@dataclass(frozen=True)
class RetreatPath:
    """Move along ``waypoints_rad`` (joint values [rad]; the first is where the arm stands)."""

    name: str
    waypoints_rad: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class OpenGripper:
    """Open the fingers to ``width_m`` [m] (lets go of a held tube)."""

    width_m: float


def plan_retreat(
    move: MovePlan,
    failed_step: str,
    holding: bool,
    q_now_rad: Sequence[float],
    tcp_position_m: Callable[[Sequence[float]], np.ndarray],
    release_above_seat_m: float,
    on_line_m: float = 0.006,
) -> tuple[RetreatPath | OpenGripper, ...]:
    """How an arm that stopped during ``move`` gets clear, without losing its tube.

    Pure (the caller executes the actions in order, then sends the arm home). The decision
    rests on where the TCP is and whether the arm holds the tube; ``failed_step`` only bounds
    the path it came along since the grip. So a second attempt, after the first was cut short
    midway, goes on from where that one stopped.

    - Holding, on the place-down line with the TCP at most ``release_above_seat_m`` [m] above
      the seat (the tube's foot well inside its hole): open there and rise along that line.
    - Holding anywhere else (lift, transit, high in the place-down): retrace the joint paths
      since the grip back to the grip pose in the source hole, open, rise along the pick-up line.
    - Empty-handed on the place-down line (``descend_place``, ``release``, ``retreat``) or the
      pick-up line (``descend_pick``, ``grip``, ``lift``): rise along it to its top.
    - Empty-handed anywhere else (free space): nothing.

    Args:
        q_now_rad: the arm's joints where it stopped [rad].
        tcp_position_m: the TCP's position (3,) [m] for a joint configuration.
        on_line_m: how near [m] the straight line of a hole the TCP must be to be on it (well
            under the hole pitch, so that neighbouring holes are never confused).
    """
    steps = list(move.steps)
    names = [s.name for s in steps]
    idx = names.index(failed_step) if failed_step in names else len(steps) - 1
    open_w = next((s.width_m for s in steps if isinstance(s, GripperStep) and s.command == "open"), 0.03)
    path_of = {s.name: s.waypoints_rad for s in steps if isinstance(s, JointPathStep)}
    down_place, down_pick = path_of.get("descend_place"), path_of.get("descend_pick")
    p_now = np.asarray(tcp_position_m(q_now_rad), dtype=float)

    def off(line) -> float:
        """The TCP's distance [m] from the straight segment of ``line`` (inf without one)."""
        if line is None:
            return float("inf")
        return _segment_distance(p_now, *(np.asarray(tcp_position_m(line[k]), dtype=float) for k in (0, -1)))

    def rise(line, q) -> tuple[RetreatPath, ...]:
        up = reverse_path_to(q, line) if line else []
        return (RetreatPath("retreat", tuple(up)),) if len(up) > 1 else ()

    off_place, off_pick = off(down_place), off(down_pick)
    # on a line within reach; if both are (neighbouring holes), the nearer one
    on_place = off_place <= on_line_m and off_place <= off_pick
    on_pick = off_pick <= on_line_m and not on_place
    if holding:
        seat_m = float(np.linalg.norm(p_now - np.asarray(tcp_position_m(down_place[-1])))) if on_place else np.inf
        if seat_m <= release_above_seat_m:
            return (OpenGripper(open_w),) + rise(down_place, q_now_rad)
        grip_i = next((i for i, s in enumerate(steps) if isinstance(s, GripperStep) and s.command == "grip"), None)
        if grip_i is None or grip_i >= idx:
            return (OpenGripper(open_w),) + (rise(down_pick, q_now_rad) if on_pick else ())
        forward: list[tuple[float, ...]] = []
        for s in steps[grip_i + 1 : idx + 1]:
            if isinstance(s, JointPathStep):
                wps = [tuple(w) for w in s.waypoints_rad]
                forward += wps[1:] if forward and np.allclose(wps[0], forward[-1], atol=1e-6) else wps
        back = reverse_path_to(q_now_rad, forward) if len(forward) > 1 else [tuple(q_now_rad)]
        out: list[RetreatPath | OpenGripper] = []
        if len(back) > 1:
            out.append(RetreatPath("return_to_source", tuple(back)))
        out.append(OpenGripper(open_w))
        return tuple(out) + rise(down_pick, back[-1])
    if on_place:
        return rise(down_place, q_now_rad)
    if on_pick:
        return rise(down_pick, q_now_rad)
    return ()


def build_executor() -> CellExecutor:
    """The executor of this cell from configuration (validated here, once).

    Raises:
        ConfigError: a configuration file is invalid (the message names the key).
    """
    from tube_exec.exec_config import load_egm_config, load_executive_config
    from tube_exec.gripper.config import load_gripper_config
    from tube_planner_daemon.kinematics import load_arm_kinematics
    from yumi_sim.robot_config import load_robot_config

    egm = load_egm_config()
    robot = load_robot_config()
    kinematics = {arm: load_arm_kinematics(robot.urdf_path, arm) for arm in Arm}
    return CellExecutor(egm.sensor_ports, robot.home_rad, load_executive_config(), load_gripper_config(),
                        kinematics, host=egm.sensor_host)
