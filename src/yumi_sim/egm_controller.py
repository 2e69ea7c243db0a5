"""The robot-controller side of EGM for one simulated YuMi arm (a cell component).

:class:`EgmControllerEmulator` plays what an ABB controller does for one mechanical unit:
each :meth:`~EgmControllerEmulator.tick` (every 4 ms of simulated time, after the physics
step) it

1. reads the ``EgmSensor`` datagrams that arrived, only from the configured sensor address,
   and keeps the newest well-formed one; a reference with NaN, inf, a joint outside the URDF
   limits or a step faster than the allowed speed puts the controller in its error state
   ("External Motion Interface input out of bounds": motors off, MCI_ERROR, RAPID_STOPPED);
2. applies the latest reference to the arm's joints, or holds the last one (and counts the
   cycle as one without a fresh reference: ``stale_cycles`` when the sensor had at least half a
   cycle since the previous ``EgmRobot`` left, else ``late_cycles``: the emulator's own tick
   came too soon after a late one, which a real controller's fixed 4 ms cycle never does);
3. runs motor supervision: measured torque above a fraction of the URDF effort, or a blocked
   joint, gives a collision stop (hold, back off against the motion, MCI_ERROR, RAPID_STOPPED,
   ``collsionTriggered``, a few last messages, then silence), motors stay on;
4. ends the session after the communication timeout without references (MCI_STOPPED,
   RAPID_STOPPED, hold);
5. sends one ``EgmRobot`` (seqno from 0 rising by 1, ``tm`` in ms, feedback joints and time,
   planned, motor/MCI/RAPID states, convergence, utilisation, collision info) to the sensor.

:meth:`restart_session` is the operator's / RAPID's restart. :meth:`inject_overload`,
:meth:`drop_packets`, :meth:`freeze_seqno`, :attr:`delay_s` and :meth:`silence` are the hooks the fault-injection
service calls.
"""

from __future__ import annotations

import collections
import socket
import time
from typing import Protocol

import numpy as np

from tube_common.errors import ProtocolError
from tube_common.plan import Arm
from tube_exec.egm.codec import MciState, MotorState, RapidState, RobotCodec, SensorCodec
from tube_exec.exec_config import ControllerConfig, EgmConfig, load_egm_config
from tube_exec.limits import ArmLimits, load_arm_limits

__all__ = ["WorldLike", "EgmControllerEmulator", "SessionEnd", "load_effort_limits"]


class WorldLike(Protocol):
    """What the emulator needs of the simulated world (``yumi_sim.world.SimWorld``)."""

    @property
    def sim_time_s(self) -> float: ...

    def arm_q_rad(self, arm: Arm) -> np.ndarray: ...

    def arm_dq_rad_s(self, arm: Arm) -> np.ndarray: ...

    def arm_torque_nm(self, arm: Arm) -> np.ndarray: ...

    def set_arm_target_rad(self, arm: Arm, q_rad, dq_rad_s=None) -> None: ...


class SessionEnd:
    """Why a session ended (the values of :attr:`EgmControllerEmulator.end_reason`)."""

    NONE = ""
    COMM_TIMEOUT = "comm_timeout"
    OUT_OF_BOUNDS = "reference_out_of_bounds"
    COLLISION = "collision"
    SILENCED = "silenced"


def load_effort_limits(arm: Arm) -> np.ndarray:
    """URDF effort limits of ``arm``'s joints in chain order [N m]."""
    import xml.etree.ElementTree as ET

    from tube_common.config import config_dir, load_yaml
    from tube_common.robot import ARM_JOINT_NAMES

    cfg = load_yaml(config_dir() / "robot.yaml")
    root = ET.parse(config_dir().parent / cfg["urdf"]).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    return np.array([float(joints[n].find("limit").get("effort")) for n in ARM_JOINT_NAMES[arm]])


class EgmControllerEmulator:
    """EGM robot-controller emulation of one arm.

    Args:
        world: the simulated world (read joints, torques; set joint targets).
        arm: which arm.
        port: local UDP port of the controller (0: any free port) on ``127.0.0.1``.
        sensor_addr: ``(host, port)`` of the sensor: EgmRobot goes there, and only datagrams
            from there are accepted.
        config: ``config/egm.yaml`` (default: loaded).
        limits: joint limits for the bounds check (default: from URDF + robot.yaml).
        effort_nm: (7,) URDF effort limits for supervision (default: from the URDF).
        epoch_s: wall time that sim time 0 maps to in ``feedBack.time`` [s] (default: now).
        clock: monotonic clock [s] that times the sensor's reply window (default
            ``time.monotonic``; a lock-step rig passes its simulated time).

    Attributes:
        stale_cycles: session cycles without a fresh reference, once the sensor has answered,
            although the previous EgmRobot left at least half a cycle before.
        late_cycles: session cycles without a fresh reference that came less than half a
            cycle after the previous EgmRobot left (a late tick of the emulator: the sensor had
            no time to answer); counted apart, never hidden.
        cycles: EgmRobot messages produced in this session.
        bad_datagrams: datagrams that did not decode as EgmSensor.
        foreign_datagrams: datagrams from another address (ignored).
        end_reason: why the session ended ("" while running).
    """

    def __init__(
        self,
        world: WorldLike,
        arm: Arm,
        *,
        port: int = 0,
        sensor_addr: tuple[str, int],
        config: EgmConfig | None = None,
        limits: ArmLimits | None = None,
        effort_nm: np.ndarray | None = None,
        epoch_s: float | None = None,
        clock=time.monotonic,
    ) -> None:
        cfg = config or load_egm_config()
        self._cfg: ControllerConfig = cfg.controller
        self._dt_s = cfg.sample_time_s
        self._clock = clock
        self._reply_window_s = 0.5 * cfg.sample_time_s
        self._last_sent_s = float("-inf")
        self.world = world
        self.arm = arm
        self.limits = limits or load_arm_limits(arm)
        effort = np.asarray(effort_nm if effort_nm is not None else load_effort_limits(arm), dtype=float)
        self._torque_limit = effort * self._cfg.supervision.torque_fraction
        self._max_step = np.asarray(self.limits.velocity_rad_s) * self._cfg.max_reference_speed_factor * self._dt_s
        self.sensor_addr = (socket.gethostbyname(sensor_addr[0]), int(sensor_addr[1]))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", int(port)))
        self._sock.setblocking(False)
        self.address = self._sock.getsockname()
        self._epoch_s = time.time() if epoch_s is None else float(epoch_s)
        self._robot = RobotCodec()
        self._sensor = SensorCodec()
        self._ref = np.zeros(7)
        self._prev_q = collections.deque(maxlen=5)
        self._outbox: collections.deque = collections.deque()
        self.delay_s = 0.0
        self._drop_in = 0
        self._drop_out = 0
        self._overload = False
        self._freeze = 0
        self.bad_datagrams = 0
        self.foreign_datagrams = 0
        self.dropped_datagrams = 0
        self._closed = False
        self.restart_session()

    # -- session control ------------------------------------------------------------------
    def restart_session(self) -> None:
        """Start a new session (the operator's / RAPID's restart): seqno from 0, states OK,
        reference = the current joints."""
        q = np.asarray(self.world.arm_q_rad(self.arm), dtype=float)
        self._ref[:] = q
        self.world.set_arm_target_rad(self.arm, self._ref.copy())
        self.seqno = 0
        self.cycles = 0
        self.stale_cycles = 0
        self.late_cycles = 0
        self.motor = MotorState.ON
        self.mci = MciState.RUNNING
        self.rapid = RapidState.RUNNING
        self.collision = False
        self.end_reason = SessionEnd.NONE
        self._final_left = 0
        self._silent = False
        self._last_ref_time_s = float(self.world.sim_time_s)
        self._torque_run = np.zeros(7, dtype=int)
        self._blocked_run = np.zeros(7, dtype=int)
        self._overload = False
        self._got_any = False
        self.last_sensor_seqno = -1
        self._prev_q.clear()

    @property
    def session_active(self) -> bool:
        """True while the session runs (states OK, references applied)."""
        return self.end_reason == SessionEnd.NONE

    @property
    def sending(self) -> bool:
        """True while EgmRobot messages still go out (the session, plus its final messages)."""
        return not self._silent

    def _end(self, reason: str, *, motors_off: bool = False, error: bool = False) -> None:
        if not self.session_active:
            return
        self.end_reason = reason
        self.mci = MciState.ERROR if error else MciState.STOPPED
        self.rapid = RapidState.STOPPED
        if motors_off:
            self.motor = MotorState.OFF
        self._final_left = self._cfg.final_messages
        q = np.asarray(self.world.arm_q_rad(self.arm), dtype=float)
        self._ref[:] = q
        self.world.set_arm_target_rad(self.arm, self._ref.copy())

    # -- fault-injection hooks ------------------------------------------------------------
    def inject_overload(self) -> None:
        """Trip motor supervision at the next tick, as a joint overload would."""
        self._overload = True

    def drop_packets(self, n: int, *, incoming: bool = True, outgoing: bool = True) -> None:
        """Drop the next ``n`` datagrams in each chosen direction (packet loss)."""
        if incoming:
            self._drop_in += int(n)
        if outgoing:
            self._drop_out += int(n)

    def freeze_seqno(self, n: int) -> None:
        """Send the next ``n`` messages without advancing the seqno (a stale stream)."""
        self._freeze += int(n)

    def silence(self) -> None:
        """Stop sending at once (a controller that went away) without ending the session."""
        self._silent = True
        if self.session_active:
            self.end_reason = SessionEnd.SILENCED

    # -- the cycle ------------------------------------------------------------------------
    def _read_references(self) -> bool:
        fresh = False
        while True:
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if addr != self.sensor_addr:
                self.foreign_datagrams += 1
                continue
            if self._drop_in > 0:
                self._drop_in -= 1
                self.dropped_datagrams += 1
                continue
            try:
                self._sensor.decode_into_self(data)
            except ProtocolError:
                self.bad_datagrams += 1
                continue
            if not self.session_active:
                continue
            q = self._sensor.q_rad
            if not np.all(np.isfinite(q)):
                self._end(SessionEnd.OUT_OF_BOUNDS, motors_off=True, error=True)
                continue
            if not self.limits.contains(q) or np.any(np.abs(q - self._ref) > self._max_step) and self._got_any:
                self._end(SessionEnd.OUT_OF_BOUNDS, motors_off=True, error=True)
                continue
            if not self._got_any and np.any(np.abs(q - np.asarray(self.world.arm_q_rad(self.arm))) > self._max_step):
                self._end(SessionEnd.OUT_OF_BOUNDS, motors_off=True, error=True)
                continue
            self._ref[:] = q
            self._got_any = True
            self.last_sensor_seqno = self._sensor.seqno
            fresh = True
        return fresh

    def _supervise(self, q: np.ndarray, dq: np.ndarray) -> str:
        sup = self._cfg.supervision
        if self._overload:
            return "injected overload"
        tau = np.abs(np.asarray(self.world.arm_torque_nm(self.arm), dtype=float))
        over = tau > self._torque_limit
        self._torque_run = np.where(over, self._torque_run + 1, 0)
        if np.any(self._torque_run >= sup.torque_cycles):
            j = int(np.argmax(self._torque_run))
            return f"joint {j} torque {tau[j]:.1f} N m above {self._torque_limit[j]:.1f} N m"
        blocked = (np.abs(self._ref - q) > sup.blocked_error_rad) & (np.abs(dq) < sup.blocked_speed_rad_s)
        self._blocked_run = np.where(blocked, self._blocked_run + 1, 0)
        if np.any(self._blocked_run >= sup.blocked_cycles):
            j = int(np.argmax(self._blocked_run))
            return f"joint {j} blocked {abs(self._ref[j] - q[j]):.3f} rad from its reference"
        return ""

    def _collision_stop(self, q: np.ndarray, cause: str) -> None:
        self.collision_cause = cause
        self._end(SessionEnd.COLLISION, error=True)
        self.collision = True
        # back off against the recent motion (or against the pull of the reference)
        direction = q - self._prev_q[0] if self._prev_q else np.zeros(7)
        if not np.any(np.abs(direction) > 1e-9):
            direction = self._ref_before_stop - q
        norm = float(np.max(np.abs(direction)))
        if norm > 1e-12:
            back = q - direction / norm * self._cfg.supervision.back_off_rad
            self._ref[:] = np.clip(back, self.limits.lower_rad, self.limits.upper_rad)
            self.world.set_arm_target_rad(self.arm, self._ref.copy())
        self._overload = False

    def tick(self, sim_time_s: float) -> None:
        """One controller cycle (call every 4 ms of simulated time, after the physics step)."""
        if self._closed:
            return
        q = np.asarray(self.world.arm_q_rad(self.arm), dtype=float)
        dq = np.asarray(self.world.arm_dq_rad_s(self.arm), dtype=float)
        window_s = self._clock() - self._last_sent_s  # the sensor's time to answer the previous EgmRobot
        fresh = self._read_references()
        if self.session_active:
            if fresh:
                self._last_ref_time_s = sim_time_s
                ff = self._sensor.dq_rad_s.copy() if self._sensor.has_speed and np.all(np.isfinite(self._sensor.dq_rad_s)) else None
                self.world.set_arm_target_rad(self.arm, self._ref.copy(), ff)
            elif self._got_any:  # the sensor is streaming, but nothing fresh this cycle
                if window_s >= self._reply_window_s:
                    self.stale_cycles += 1
                else:  # our own tick came too soon: no time to answer
                    self.late_cycles += 1
            cause = self._supervise(q, dq)
            if cause:
                self._ref_before_stop = self._ref.copy()
                self._collision_stop(q, cause)
            elif sim_time_s - self._last_ref_time_s >= self._cfg.comm_timeout_s:
                self._end(SessionEnd.COMM_TIMEOUT)
        self._prev_q.append(q)
        self._send(q, dq, sim_time_s)

    def _send(self, q: np.ndarray, dq: np.ndarray, sim_time_s: float) -> None:
        if self._silent:
            return
        if not self.session_active:
            if self._final_left <= 0:
                self._silent = True
                return
            self._final_left -= 1
        util = float(np.max(np.abs(dq) / np.asarray(self.limits.velocity_rad_s))) * 100.0
        data = self._robot.encode(
            seqno=self.seqno,
            tm_ms=int(sim_time_s * 1000.0),
            feedback_q_rad=q,
            feedback_time_s=self._epoch_s + sim_time_s,
            planned_q_rad=self._ref,
            motor=self.motor,
            mci=self.mci,
            rapid=self.rapid,
            convergence_met=bool(np.all(np.abs(self._ref - q) <= self._cfg.convergence_rad)),
            utilization_pct=util,
            collision_triggered=self.collision,
        )
        if self._freeze > 0:
            self._freeze -= 1
        else:
            self.seqno += 1
        self.cycles += 1
        self._last_sent_s = self._clock()  # a dropped or delayed message leaves a full window
        if self._drop_out > 0:
            self._drop_out -= 1
            self.dropped_datagrams += 1
            return
        if self.delay_s > 0 or self._outbox:
            self._outbox.append((sim_time_s + self.delay_s, data))
            while self._outbox and self._outbox[0][0] <= sim_time_s + 1e-9:
                self._sendto(self._outbox.popleft()[1])
        else:
            self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self.sensor_addr)
        except OSError:
            pass  # nobody listening yet: UDP, like the real controller

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sock.close()

    def __enter__(self) -> "EgmControllerEmulator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
