"""The fault monitor: named, edge-triggered, latched faults with explicit recovery (ROS-free).

Each check is cheap and is called by the real-time loop (one thread) with what it just saw.
A fault is reported once, on the transition into the faulty condition, as a frozen
:class:`Fault` value carrying its cause; it stays latched (motion on that arm is blocked) until
:meth:`FaultMonitor.clear` - the explicit recovery. The loop stops the arm on every new fault;
the ROS node publishes the faults (topic and log).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Iterable

import numpy as np

from tube_common.plan import Arm
from tube_exec.egm.codec import MciState, MotorState, RapidState, RobotCodec
from tube_exec.exec_config import FaultConfig

__all__ = ["FaultName", "Fault", "FaultMonitor", "ROBOT_STOPPED_FAULTS"]


class FaultName(str, Enum):
    """Every fault the executive knows, by its published name."""

    MOTOR_SUPERVISION = "motor_supervision"  # controller collision / overload stop
    EGM_SESSION_LOST = "egm_session_lost"  # states left RUNNING, or a new session began
    EGM_TIMEOUT = "egm_timeout"  # no EgmRobot within the timeout
    EGM_STALE = "egm_stale"  # repeated or decreasing seqno
    TRACKING_ERROR = "tracking_error"  # feedback far from every recent reference
    OBJECT_LOST = "object_lost"  # the fingers lost (or never got) the tube
    GRIPPER_HEARTBEAT = "gripper_heartbeat"  # the gripper's CAN heartbeat is missing
    GRIPPER_FAULT = "gripper_fault"  # the gripper reported a fault
    GRIPPER_TIMEOUT = "gripper_timeout"  # a gripper command not acknowledged (or not done) in time
    START_STATE_MISMATCH = "start_state_mismatch"  # arm not at the plan's first point


#: Faults after which the controller itself has stopped (the reference must restart from feedback).
ROBOT_STOPPED_FAULTS = frozenset({FaultName.MOTOR_SUPERVISION, FaultName.EGM_SESSION_LOST})


@dataclass(frozen=True)
class Fault:
    """One detected fault.

    Attributes:
        name: which fault.
        arm: on which arm.
        cause: one readable line with the numbers that tripped it.
        cycle: the loop cycle (received EgmRobot count on that arm) of the detection.
        stamp_s: monotonic time of the detection [s].
    """

    name: FaultName
    arm: Arm
    cause: str
    cycle: int
    stamp_s: float

    def __str__(self) -> str:
        return f"{self.name.value} on {self.arm.value} arm: {self.cause}"


class _ArmState:
    __slots__ = ("latched", "stale_run", "last_seqno", "have_seqno", "last_rx_s", "cycle", "was_ok", "armed")

    def __init__(self) -> None:
        self.latched: dict[FaultName, Fault] = {}
        self.stale_run = 0
        self.last_seqno = 0
        self.have_seqno = False
        self.last_rx_s = float("nan")
        self.cycle = 0
        self.was_ok = False
        self.armed = False  # timeouts are judged only after the first message


class FaultMonitor:
    """Edge-triggered fault detection for both arms.

    Args:
        config: thresholds.
        arms: the arms to watch.
    """

    def __init__(self, config: FaultConfig, arms: Iterable[Arm] = tuple(Arm)) -> None:
        self.config = config
        self._arms = {arm: _ArmState() for arm in arms}

    # -- state ------------------------------------------------------------------------------
    def latched(self, arm: Arm) -> tuple[Fault, ...]:
        """Faults latched on ``arm``, oldest first."""
        return tuple(self._arms[arm].latched.values())

    def is_faulted(self, arm: Arm) -> bool:
        """True while any fault is latched on ``arm`` (motion blocked)."""
        return bool(self._arms[arm].latched)

    def clear(self, arm: Arm, name: FaultName | None = None) -> None:
        """Explicit recovery: unlatch one fault (or all of ``arm``'s) and rearm the checks."""
        st = self._arms[arm]
        if name is None:
            st.latched.clear()
        else:
            st.latched.pop(name, None)
        st.stale_run = 0
        st.have_seqno = False
        st.was_ok = False

    def cycle(self, arm: Arm) -> int:
        """EgmRobot messages received on ``arm`` so far."""
        return self._arms[arm].cycle

    def _raise(self, arm: Arm, name: FaultName, cause: str, now_s: float) -> Fault | None:
        st = self._arms[arm]
        if name in st.latched:
            return None  # edge-triggered: already reported
        f = Fault(name, arm, cause, st.cycle, now_s)
        st.latched[name] = f
        return f

    # -- checks (called by the loop) ------------------------------------------------------
    def on_robot_message(self, arm: Arm, robot: RobotCodec, now_s: float) -> Fault | None:
        """Judge one decoded EgmRobot: supervision, session, seqno.

        Returns:
            The new fault, if this message made one appear (at most one per call; the most
            specific: supervision before session before stale).
        """
        st = self._arms[arm]
        st.cycle += 1
        st.last_rx_s = now_s
        st.armed = True
        ok = robot.motor == MotorState.ON and robot.mci == MciState.RUNNING and robot.rapid == RapidState.RUNNING
        fault = None
        if robot.collision_triggered or (robot.mci == MciState.ERROR and robot.motor == MotorState.ON):
            fault = self._raise(arm, FaultName.MOTOR_SUPERVISION,
                                f"controller stop: MCI {robot.mci.name}, RAPID {robot.rapid.name}, "
                                f"collision {'triggered' if robot.collision_triggered else 'not flagged'} "
                                f"(seqno {robot.seqno})", now_s)
        elif st.was_ok and not ok:
            fault = self._raise(arm, FaultName.EGM_SESSION_LOST,
                                f"states left RUNNING: motors {robot.motor.name}, MCI {robot.mci.name}, "
                                f"RAPID {robot.rapid.name} (seqno {robot.seqno})", now_s)
        elif st.have_seqno and robot.seqno == 0 and st.last_seqno > 0:
            fault = self._raise(arm, FaultName.EGM_SESSION_LOST,
                                f"a new EGM session began (seqno 0 after {st.last_seqno})", now_s)
        if st.have_seqno and robot.seqno != 0 and robot.seqno <= st.last_seqno:
            st.stale_run += 1
            if st.stale_run >= self.config.stale_reads and fault is None:
                fault = self._raise(arm, FaultName.EGM_STALE,
                                    f"{st.stale_run} EgmRobot messages without a rising seqno (last {st.last_seqno})", now_s)
        else:
            st.stale_run = 0
            st.last_seqno = robot.seqno
        st.have_seqno = True
        st.was_ok = ok
        return fault

    def check_timeout(self, arm: Arm, now_s: float) -> Fault | None:
        """Raise ``egm_timeout`` when no EgmRobot arrived for ``egm_timeout_s``."""
        st = self._arms[arm]
        if not st.armed:
            return None
        silent_s = now_s - st.last_rx_s
        if silent_s > self.config.egm_timeout_s:
            return self._raise(arm, FaultName.EGM_TIMEOUT,
                               f"no EgmRobot for {silent_s * 1e3:.0f} ms (timeout {self.config.egm_timeout_s * 1e3:.0f} ms)", now_s)
        return None

    def check_tracking(self, arm: Arm, feedback_q_rad: np.ndarray, recent_refs_rad: np.ndarray, now_s: float) -> Fault | None:
        """Raise ``tracking_error`` when the feedback is far from every recent reference.

        Args:
            feedback_q_rad: (7,) measured joints [rad].
            recent_refs_rad: (L, 7) the last L references sent [rad] (the controller lags).
        """
        err = float(np.min(np.max(np.abs(recent_refs_rad - feedback_q_rad), axis=1)))
        if err > self.config.tracking_tolerance_rad:
            j = int(np.argmax(np.abs(recent_refs_rad[-1] - feedback_q_rad)))
            return self._raise(arm, FaultName.TRACKING_ERROR,
                               f"feedback {err:.3f} rad from the reference (joint {j}; tolerance "
                               f"{self.config.tracking_tolerance_rad:.3f} rad)", now_s)
        return None

    def check_start_state(self, arm: Arm, feedback_q_rad, start_q_rad, now_s: float) -> Fault | None:
        """Raise ``start_state_mismatch`` when the arm is not at the plan's first point."""
        d = np.abs(np.asarray(feedback_q_rad, dtype=float) - np.asarray(start_q_rad, dtype=float))
        if float(d.max()) > self.config.start_tolerance_rad:
            j = int(np.argmax(d))
            return self._raise(arm, FaultName.START_STATE_MISMATCH,
                               f"joint {j} is {d[j]:.4f} rad from the plan's first point "
                               f"(tolerance {self.config.start_tolerance_rad} rad)", now_s)
        return None

    def check_gripper(self, arm: Arm, *, object_expected: bool, object_held: bool, object_lost: bool,
                      fault: str | None, fault_code: int, now_s: float, cause: str = "") -> Fault | None:
        """Judge a gripper status: heartbeat, device fault, object lost."""
        if fault == FaultName.GRIPPER_HEARTBEAT.value:
            return self._raise(arm, FaultName.GRIPPER_HEARTBEAT, cause or "gripper heartbeat missing", now_s)
        if fault:
            return self._raise(arm, FaultName.GRIPPER_FAULT, cause or f"gripper fault code {fault_code}", now_s)
        if object_expected and (object_lost or not object_held):
            return self._raise(arm, FaultName.OBJECT_LOST, cause or "the tube is no longer between the fingers", now_s)
        return None

    def raise_fault(self, arm: Arm, name: FaultName, cause: str, now_s: float) -> Fault | None:
        """Report a fault found elsewhere (e.g. a grip that closed on nothing); edge-triggered."""
        return self._raise(arm, name, cause, now_s)
