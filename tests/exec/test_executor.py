"""MoveExecutor on the lock-step rig run in a background thread (the loop's own thread)."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import pytest

from exec_rig import HOME, LIMITS, Rig
from tube_common.plan import Arm, GraspSpec, GripperStep, HoleRef, JointPathStep, MovePlan
from tube_exec.executor import MoveExecutor
from tube_exec.faults import FaultName

ARM = Arm.RIGHT


@dataclass(frozen=True)
class Result:
    ok: bool
    object_held: bool
    reason: str = ""


@dataclass(frozen=True)
class Status:
    object_held: bool
    object_lost: bool = False
    fault: str | None = None
    fault_code: int = 0


class TestGripper:
    """A gripper that holds whatever the test says (the CAN one is tested with its bus)."""

    __test__ = False

    def __init__(self, finds_object=True):
        self.finds_object = finds_object
        self.held = False
        self.lost = False
        self.calls = []

    def open(self, width_m):
        self.calls.append(("open", width_m))
        self.held = False
        return Result(True, False)

    def grip(self, width_m, force_n):
        self.calls.append(("grip", width_m, force_n))
        self.held = self.finds_object
        return Result(self.held, self.held, "" if self.held else "closed on nothing")

    def status(self):
        return Status(self.held and not self.lost, self.lost)


class Running:
    """The rig cycling in a background thread, as fast as it goes."""

    def __init__(self, rig):
        self.rig = rig
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            with self.lock:
                self.rig.cycle(1)

    def close(self):
        self.stop.set()
        self.thread.join(5)


@pytest.fixture
def env(kin_world):
    rig = Rig(kin_world)
    rig.cycle(3)
    run = Running(rig)
    grippers = {arm: TestGripper() for arm in Arm}
    faults = []
    ex = MoveExecutor(rig.loop, grippers, LIMITS, rig.cfg, on_fault=faults.append, clock=rig.clock,
                      sleep=lambda s: threading.Event().wait(0.0005))
    try:
        yield rig, run, ex, grippers, faults
    finally:
        run.close()
        rig.close()


def _q(*d):
    q = HOME[ARM].copy()
    q[[0, 3, 5]] += np.array(d)
    return tuple(q)


def _plan(first=None):
    a, b, c = _q(0.3, -0.2, -0.2), _q(0.3, -0.25, -0.2), _q(0.6, -0.3, 0.1)
    steps = (
        JointPathStep("approach", ARM, (first or tuple(HOME[ARM]), _q(0.15, -0.1, -0.1), a)),
        GripperStep("grip", ARM, "grip", 0.016, 10.0, expect_object=True),
        JointPathStep("lift", ARM, (a, b), linear=True),
        JointPathStep("transit", ARM, (b, _q(0.45, -0.3, 0.0), c)),
        GripperStep("release", ARM, "open", 0.03, expect_object=False),
    )
    return MovePlan("blood", HoleRef("rack", 0, 0), HoleRef("rack", 1, 1), ARM,
                    GraspSpec(0, 0.0, 0.08, 0.0, 0.03), steps)


def test_a_move_runs_every_step_and_ends_at_rest_at_the_goal(env):
    rig, run, ex, grippers, faults = env
    out = ex.execute(_plan())
    assert out.success, out.reason
    assert out.completed_steps == 5 and out.fault is None and not faults
    np.testing.assert_allclose(out.final_q_rad[ARM], _plan().steps[3].waypoints_rad[-1], atol=0.005)
    assert [c[0] for c in grippers[ARM].calls] == ["grip", "open"]
    joint = [r for r in out.steps if r.kind == "joint_path"]
    assert all(r.ok and r.optimal_s > 0 for r in joint)
    assert out.holding[ARM] is False
    # and back home
    home = ex.move_to(ARM, HOME[ARM])
    assert home.success, home.reason
    np.testing.assert_allclose(home.final_q_rad[ARM], HOME[ARM], atol=0.005)


def test_start_state_mismatch_fails_before_moving(env):
    rig, run, ex, grippers, faults = env
    off = list(HOME[ARM])
    off[4] += 0.02
    out = ex.execute(_plan(first=tuple(off)))
    assert not out.success and out.completed_steps == 0 and out.failed_step == "approach"
    assert out.fault is not None and out.fault.name is FaultName.START_STATE_MISMATCH
    np.testing.assert_allclose(out.final_q_rad[ARM], HOME[ARM], atol=1e-9)
    assert grippers[ARM].calls == []


def test_grip_on_nothing_is_object_lost(env):
    rig, run, ex, grippers, faults = env
    grippers[ARM].finds_object = False
    out = ex.execute(_plan())
    assert not out.success and out.completed_steps == 1 and out.failed_step == "grip"
    assert out.fault.name is FaultName.OBJECT_LOST and "without the tube" in out.fault.cause


@dataclass(frozen=True)
class Outcome:
    value: str


@dataclass(frozen=True)
class OutcomeResult:
    ok: bool
    object_held: bool
    reason: str
    outcome: Outcome


@pytest.mark.parametrize("result, fault", [
    (OutcomeResult(False, False, "right gripper: grip not acknowledged within 0.4 s", Outcome("gripper_timeout")),
     FaultName.GRIPPER_TIMEOUT),
    (OutcomeResult(False, False, "right gripper: heartbeat missing", Outcome("gripper_heartbeat")),
     FaultName.GRIPPER_HEARTBEAT),
    (OutcomeResult(False, True, "right gripper: holding 9.0 mm, expected 16.0 mm", Outcome("unexpected_width")), None),
    (OutcomeResult(False, False, "right gripper: closed on nothing", Outcome("no_object")), FaultName.OBJECT_LOST),
])
def test_a_grip_that_may_have_closed_on_the_tube_keeps_it_held(env, result, fault):
    # a late acknowledgement is no proof of empty fingers: the recovery must open them before rising
    rig, run, ex, grippers, faults = env
    grippers[ARM].grip = lambda width_m, force_n: result
    out = ex.execute(_plan())
    assert not out.success and out.failed_step == "grip"
    assert (out.fault.name if out.fault is not None else None) is fault
    lost = fault is FaultName.OBJECT_LOST
    assert out.holding[ARM] is (not lost)
    if lost:
        assert "without the tube" in out.fault.cause
    else:
        assert result.reason in out.reason and "may hold the tube" in out.reason


def test_tube_lost_in_transit_stops_the_arm(env):
    rig, run, ex, grippers, faults = env
    g = grippers[ARM]
    orig = g.status
    calls = {"n": 0}

    def status():
        calls["n"] += 1
        if calls["n"] > 15:  # drops during the lift or transit
            g.lost = True
        return orig()

    g.status = status
    out = ex.execute(_plan())
    assert not out.success and out.fault.name is FaultName.OBJECT_LOST
    assert out.failed_step in ("lift", "transit")
    assert np.all(np.abs(rig.world.arm_dq_rad_s(ARM)) < 1e-9)
    # motion stays blocked until the explicit recovery
    again = ex.move_to(ARM, HOME[ARM])
    assert not again.success and "latched" in again.reason
    ex.recover(ARM)
    g.lost = False
    g.held = False
    back = ex.move_to(ARM, HOME[ARM])
    assert back.success, back.reason


def test_collision_stop_mid_move_is_reported(env):
    rig, run, ex, grippers, faults = env
    timer = threading.Timer(0.05, rig.controllers[ARM].inject_overload)
    timer.start()
    try:
        out = ex.execute(_plan())
    finally:
        timer.cancel()
    assert not out.success and out.fault.name is FaultName.MOTOR_SUPERVISION
    assert faults and faults[0].name is FaultName.MOTOR_SUPERVISION
