"""Execute one planned move: joint paths streamed over EGM, gripper actions (ROS-free).

:class:`MoveExecutor` runs the steps of a :class:`~tube_common.plan.MovePlan` in order:

* :class:`~tube_common.plan.JointPathStep`: check the start state (within 0.01 rad of the
  plan's first point), time-parameterise (slower for the linear pick-up / place-down
  segments): a straight segment (two distinct waypoints) directly as ruckig's jerk-limited
  optimum along it (``time_straight_line``, ~0.5 ms), a longer path with TOPP-RA; hand the
  trajectory to the real-time loop, wait for it to finish and for the feedback to settle,
  reading the gripper status while an object is held;
* :class:`~tube_common.plan.GripperStep`: call the arm's gripper (``open`` / ``grip``) and
  check that it holds (or does not hold) an object as the plan expects.

It returns a frozen :class:`MoveOutcome` (success, or the fault / reason and where), after the
arm has come to rest: a failed move leaves the robot stopped, its faults latched until
:meth:`MoveExecutor.recover`. Faults are also given to an optional ``on_fault`` callback (the
ROS node publishes them). One caller thread at a time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol, Sequence

import numpy as np

from tube_common.plan import Arm, GripperStep, JointPathStep, MovePlan
from tube_exec.exec_config import ExecutiveConfig
from tube_exec.faults import Fault, FaultName
from tube_exec.limits import ArmLimits
from tube_exec.rt_loop import LoopEvent, RtLoop
from tube_exec.streamer import StreamMode
from tube_exec.trajectory import time_parameterize, time_straight_line

__all__ = [
    "GripperCommandResult",
    "GripperState",
    "GripperInterface",
    "StepRecord",
    "MoveOutcome",
    "MoveExecutor",
]


class GripperCommandResult(Protocol):
    """What a gripper command returns (``tube_exec.gripper.GripperResult`` fits)."""

    @property
    def ok(self) -> bool: ...

    @property
    def object_held(self) -> bool: ...

    @property
    def reason(self) -> str: ...


class GripperState(Protocol):
    """A gripper status (``tube_exec.gripper.GripperStatus`` fits).

    ``fault`` is None, ``"gripper_heartbeat"`` or ``"gripper_fault"``.
    """

    @property
    def object_held(self) -> bool: ...

    @property
    def object_lost(self) -> bool: ...

    @property
    def fault(self) -> str | None: ...

    @property
    def fault_code(self) -> int: ...


class GripperInterface(Protocol):
    """One arm's gripper, as the executor drives it (implemented by ``tube_exec.gripper``)."""

    def open(self, width_m: float) -> GripperCommandResult:
        """Open to ``width_m`` [m]."""
        ...

    def grip(self, width_m: float, force_n: float) -> GripperCommandResult:
        """Close on an object expected ``width_m`` wide [m] with ``force_n`` [N]."""
        ...

    def status(self) -> GripperState:
        """The latest status (non-blocking)."""
        ...


@dataclass(frozen=True)
class StepRecord:
    """How one step went.

    Attributes:
        name: the step's name.
        kind: ``joint_path`` or ``gripper``.
        ok: it completed.
        duration_s: wall time from start to done (settled) [s].
        optimal_s: TOPP-RA's time-optimal duration of a joint path [s] (nan for gripper steps).
        timing_s: time spent computing the TOPP-RA parameterisation [s] (nan for gripper steps).
        streamed_s: duration of the streamed, jerk-limited reference [s] (nan for gripper steps).
        motion_s: wall time from the hand-over to the loop to settled [s] (nan for gripper
            steps): ``duration_s`` without the time-parameterisation before it.
    """

    name: str
    kind: str
    ok: bool
    duration_s: float
    optimal_s: float = float("nan")
    timing_s: float = float("nan")
    streamed_s: float = float("nan")
    motion_s: float = float("nan")


@dataclass(frozen=True)
class MoveOutcome:
    """Result of :meth:`MoveExecutor.execute` / :meth:`MoveExecutor.move_to`.

    Attributes:
        success: every step completed.
        fault: the fault that stopped it, or None (success, or a failure without a fault).
        completed_steps: how many steps completed.
        failed_step: name of the step that failed, or None.
        reason: one line: "" on success, else what went wrong.
        steps: a record per step attempted.
        final_q_rad: each arm's joints at the end (at rest) [rad].
        holding: per arm, whether the gripper is believed to hold an object at the end.
    """

    success: bool
    fault: Fault | None
    completed_steps: int
    failed_step: str | None
    reason: str
    steps: tuple[StepRecord, ...] = ()
    final_q_rad: Mapping[Arm, tuple[float, ...]] = field(default_factory=dict)
    holding: Mapping[Arm, bool] = field(default_factory=dict)


#: Outcomes of a grip (tube_exec.gripper.GripperOutcome values) after which the fingers may be
#: closed on the tube: no acknowledgement in time, a fault, the heartbeat lost during the command.
_GRIP_UNKNOWN = frozenset({"gripper_timeout", "gripper_fault", "gripper_heartbeat"})


class _Failure(Exception):
    """Internal: ends a move with a fault and/or a reason."""

    def __init__(self, reason: str, fault: Fault | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.fault = fault


class MoveExecutor:
    """Runs moves on the real-time loop.

    Args:
        loop: the running real-time loop (its thread started, or driven by the caller).
        grippers: each arm's gripper.
        limits: each arm's limits (TOPP-RA).
        config: the executive configuration.
        on_fault: called with every fault seen (from the caller's thread).
        clock: monotonic clock [s].
        sleep: how to wait between polls (``time.sleep``; a lock-step rig passes its own).
    """

    def __init__(
        self,
        loop: RtLoop,
        grippers: Mapping[Arm, GripperInterface],
        limits: Mapping[Arm, ArmLimits],
        config: ExecutiveConfig,
        *,
        on_fault: Callable[[Fault], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.loop = loop
        self.grippers = dict(grippers)
        self.limits = dict(limits)
        self.config = config
        self.on_fault = on_fault
        self.clock = clock
        self.sleep = sleep
        self.holding: dict[Arm, bool] = {arm: False for arm in Arm}
        self._poll_s = 0.002

    # -- public -----------------------------------------------------------------------------
    def execute(self, plan: MovePlan) -> MoveOutcome:
        """Run every step of ``plan``; stop at the first failure (the arm comes to rest)."""
        return self._run(plan.steps)

    def run_steps(self, steps: Sequence[JointPathStep | GripperStep]) -> MoveOutcome:
        """Run loose steps that belong to no planned move (e.g. a recovery path retracing a move)."""
        return self._run(tuple(steps))

    def move_to(self, arm: Arm, q_goal_rad: Sequence[float], *, name: str = "home") -> MoveOutcome:
        """Move ``arm`` from where it is to ``q_goal_rad`` (7,) [rad] along a straight joint path."""
        snap = self.loop.snapshot(arm)
        if not snap.have_feedback:
            return self._outcome(False, None, 0, name, f"no EGM feedback from the {arm.value} arm", [])
        step = JointPathStep(name=name, arm=arm, waypoints_rad=(snap.feedback_q_rad, tuple(float(v) for v in q_goal_rad)))
        return self._run((step,))

    def recover(self, arm: Arm, timeout_s: float = 1.0) -> bool:
        """Explicit recovery: unlatch ``arm``'s faults (after the cause was dealt with, e.g. the
        controller's session restarted); the arm holds at its feedback.

        Returns:
            True once the loop has applied it (within ``timeout_s`` [s] of loop time).
        """
        self.loop.clear_faults(arm)
        end = self.clock() + timeout_s
        while self.clock() < end:
            if not self.loop.snapshot(arm).faults:
                self._drain_stale_events((arm,))
                return True
            self.sleep(self._poll_s)
        return False

    # -- internals --------------------------------------------------------------------------
    def _outcome(self, ok, fault, done, failed, reason, records) -> MoveOutcome:
        final = {arm: self.loop.snapshot(arm).feedback_q_rad for arm in self.loop.arms}
        return MoveOutcome(ok, fault, done, failed, reason, tuple(records), final, dict(self.holding))

    def _run(self, steps) -> MoveOutcome:
        records: list[StepRecord] = []
        self._drain_stale_events(step.arm for step in steps)
        for i, step in enumerate(steps):
            t0 = self.clock()
            try:
                if isinstance(step, JointPathStep):
                    optimal, timing, streamed, t_handover = self._joint_step(step)
                    now = self.clock()
                    records.append(StepRecord(step.name, "joint_path", True, now - t0, optimal, timing, streamed,
                                              now - t_handover))
                else:
                    self._gripper_step(step)
                    records.append(StepRecord(step.name, "gripper", True, self.clock() - t0))
            except _Failure as f:
                kind = "joint_path" if isinstance(step, JointPathStep) else "gripper"
                records.append(StepRecord(step.name, kind, False, self.clock() - t0))
                if f.fault is not None and f.fault.name is FaultName.OBJECT_LOST:
                    self.holding[step.arm] = False  # the tube is gone (vision will find it)
                self._come_to_rest(step.arm)
                return self._outcome(False, f.fault, i, step.name, f.reason, records)
        return self._outcome(True, None, len(steps), None, "", records)

    def _drain_stale_events(self, arms) -> None:
        for arm in set(arms):
            while self._next_event(arm) is not None:
                pass

    def _next_event(self, arm: Arm) -> LoopEvent | None:
        ev = self.loop.pop_event(arm)
        if ev is None:
            return None
        if ev.kind == "fault" and ev.fault is not None and self.on_fault is not None:
            self.on_fault(ev.fault)
        return ev

    def _check_arm_ready(self, arm: Arm):
        snap = self.loop.snapshot(arm)
        if snap.faults:
            f = snap.faults[0]
            raise _Failure(f"motion blocked by a latched fault: {f}", f)
        if not snap.have_feedback or self.clock() - snap.rx_monotonic_s > self.config.faults.egm_timeout_s * 4:
            raise _Failure(f"no fresh EGM feedback from the {arm.value} arm")
        if snap.mode is not StreamMode.HOLD:
            raise _Failure(f"the {arm.value} arm is still moving ({snap.mode.name})")
        return snap

    def _wait_fault(self, arm: Arm, timeout_s: float = 0.5) -> Fault | None:
        """Wait for the loop to latch and report a fault we raised."""
        end = self.clock() + timeout_s
        while self.clock() < end:
            ev = self._next_event(arm)
            if ev is not None and ev.kind == "fault":
                return ev.fault
            if ev is None:
                self.sleep(self._poll_s)
        faults = self.loop.snapshot(arm).faults
        return faults[0] if faults else None

    def _joint_step(self, step: JointPathStep) -> tuple[float, float, float, float]:
        arm = step.arm
        snap = self._check_arm_ready(arm)
        wp = np.array(step.waypoints_rad, dtype=float)
        fb = np.array(snap.feedback_q_rad)
        d = np.abs(fb - wp[0])
        if float(d.max()) > self.config.faults.start_tolerance_rad:
            j = int(np.argmax(d))
            cause = (f"step {step.name}: joint {j} is {d[j]:.4f} rad from the plan's first point "
                     f"(tolerance {self.config.faults.start_tolerance_rad} rad)")
            self.loop.raise_fault(arm, FaultName.START_STATE_MISMATCH, cause)
            fault = self._wait_fault(arm)
            raise _Failure(cause, fault)
        wp[0] = snap.reference_q_rad  # start exactly where the reference holds (no jump)
        timing = self.config.timing
        vscale = timing.velocity_scale * (timing.linear_velocity_scale if step.linear else 1.0)
        distinct = wp[np.concatenate([[True], np.any(np.abs(np.diff(wp, axis=0)) > 1e-9, axis=1)])]
        timer = time_straight_line if distinct.shape[0] == 2 else time_parameterize
        result = timer(distinct if distinct.shape[0] == 2 else wp, self.limits[arm], velocity_scale=vscale,
                       acceleration_scale=timing.acceleration_scale)
        if not result.ok:
            raise _Failure(f"step {step.name}: cannot time the path: {result.reason}")
        traj = result.trajectory
        t_handover = self.clock()
        token = self.loop.start_trajectory(arm, traj)
        planned_s = (traj.n_samples - 1) * traj.dt_s
        deadline = self.clock() + planned_s * self.config.execution.step_timeout_factor + 1.0
        next_poll = self.clock()
        while True:
            ev = self._next_event(arm)
            if ev is not None:
                if ev.kind == "done" and ev.token == token:
                    break
                if ev.kind in ("fault", "rejected"):
                    raise _Failure(f"step {step.name}: {ev.reason}", ev.fault)
                continue
            now = self.clock()
            if now >= next_poll:
                self._poll_gripper(arm)
                next_poll = now + self.config.faults.gripper_poll_s
            if now > deadline:
                self.loop.stop(arm)
                raise _Failure(f"step {step.name}: not done {now - deadline + planned_s:.2f} s after a {planned_s:.2f} s plan")
            self.sleep(self._poll_s)
        self._settle(step, arm, wp[-1])
        return result.trajectory.duration_s, result.compute_time_s, planned_s, t_handover

    def _settle(self, step: JointPathStep, arm: Arm, goal: np.ndarray) -> None:
        ex = self.config.execution
        end = self.clock() + ex.settle_timeout_s
        while True:
            snap = self.loop.snapshot(arm)
            err = float(np.max(np.abs(np.array(snap.feedback_q_rad) - goal)))
            if err <= ex.settle_tolerance_rad:
                return
            if snap.faults:
                raise _Failure(f"step {step.name}: {snap.faults[0]}", snap.faults[0])
            if self.clock() > end:
                raise _Failure(f"step {step.name}: the arm stopped {err:.4f} rad from the goal "
                               f"(tolerance {ex.settle_tolerance_rad} rad)")
            ev = self._next_event(arm)
            if ev is not None and ev.kind == "fault":
                raise _Failure(f"step {step.name}: {ev.reason}", ev.fault)
            self.sleep(self._poll_s)

    def _poll_gripper(self, arm: Arm) -> None:
        g = self.grippers.get(arm)
        if g is None:
            return
        st = g.status()
        fault = getattr(st, "fault", None)
        if not self.holding[arm] and not fault:
            return
        self.loop.report_gripper(
            arm,
            object_expected=self.holding[arm],
            object_held=bool(st.object_held),
            object_lost=bool(getattr(st, "object_lost", False)),
            fault=fault,
            fault_code=int(getattr(st, "fault_code", 0)),
        )

    def _gripper_step(self, step: GripperStep) -> None:
        arm = step.arm
        g = self.grippers.get(arm)
        if g is None:
            raise _Failure(f"step {step.name}: no gripper configured for the {arm.value} arm")
        snap = self.loop.snapshot(arm)
        if snap.faults:
            raise _Failure(f"step {step.name}: blocked by a latched fault: {snap.faults[0]}", snap.faults[0])
        if step.command == "open":
            res = g.open(step.width_m)
        else:
            res = g.grip(step.width_m, step.force_n)
        held = bool(res) if isinstance(res, bool) else bool(res.object_held)
        ok = True if isinstance(res, bool) else bool(res.ok)
        reason = "" if isinstance(res, bool) else str(getattr(res, "reason", ""))
        outcome = getattr(res, "outcome", None)
        outcome = getattr(outcome, "value", outcome)
        unknown = step.expect_object and outcome in _GRIP_UNKNOWN
        if step.expect_object and not ok and (held or unknown):
            # the fingers may be closed on the tube (an acknowledgement late or lost, a fault during
            # the grip, something of another width): the recovery opens them where the tube stands
            # before the arm rises (cell_executor.plan_retreat), so that it cannot carry the tube off
            self.holding[arm] = True
        maybe = "; the fingers may hold the tube" if step.expect_object and self.holding[arm] else ""
        if outcome in (FaultName.GRIPPER_FAULT.value, FaultName.GRIPPER_HEARTBEAT.value, FaultName.GRIPPER_TIMEOUT.value):
            name = FaultName(outcome)
            cause = f"step {step.name}: {reason or name.value}{maybe}"
            self.loop.raise_fault(arm, name, cause)
            raise _Failure(cause, self._wait_fault(arm))
        if step.expect_object and not held and not unknown:
            self.holding[arm] = False
            cause = f"step {step.name}: the fingers closed without the tube ({reason or 'no object'})"
            self.loop.raise_fault(arm, FaultName.OBJECT_LOST, cause)
            raise _Failure(cause, self._wait_fault(arm))
        if not ok:
            raise _Failure(f"step {step.name}: gripper {step.command} failed: {reason or outcome}{maybe}")
        if not step.expect_object and held:
            raise _Failure(f"step {step.name}: the gripper still holds an object")
        self.holding[arm] = step.expect_object

    def _come_to_rest(self, arm: Arm, timeout_s: float = 3.0, still_rad: float = 1e-6, settle_s: float = 0.5) -> None:
        """Wait until the arm's reference is at rest (the loop stops it on every fault), then
        until its feedback stops too: two consecutive EGM cycles less than ``still_rad`` [rad]
        apart (the arm follows its reference a cycle or more later), for at most ``settle_s`` [s]."""
        end = self.clock() + timeout_s
        while self.clock() < end:
            if self.loop.snapshot(arm).mode is StreamMode.HOLD:
                break
            ev = self._next_event(arm)
            if ev is None:
                self.sleep(self._poll_s)
        else:
            self.loop.stop(arm)
            return
        prev = self.loop.snapshot(arm)
        end = self.clock() + settle_s
        while self.clock() < end:
            snap = self.loop.snapshot(arm)
            if snap.cycle != prev.cycle:
                if snap.cycle == prev.cycle + 1 and max(abs(a - b) for a, b in zip(snap.feedback_q_rad, prev.feedback_q_rad)) < still_rad:
                    return
                prev = snap
            ev = self._next_event(arm)
            if ev is None:
                self.sleep(self._poll_s)
