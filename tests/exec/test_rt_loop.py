"""The executive's loop against the controller emulator, lock-step over loopback UDP:
streaming tracked within tolerance, every fault detected by name within 3 cycles, motion stopped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exec_rig import HOME, LIMITS, Rig
from tube_common.plan import Arm
from tube_exec.faults import FaultName
from tube_exec.streamer import StreamMode
from tube_exec.trajectory import time_parameterize

DT = 0.004


def _goal(arm, d=0.4):
    q = HOME[arm].copy()
    q[0] += d if arm is Arm.RIGHT else -d
    q[3] -= d / 2
    q[5] -= d / 2
    return q


def _traj(start, goal, mid=None):
    wps = [start, mid, goal] if mid is not None else [start, goal]
    r = time_parameterize(np.array(wps), LIMITS[Arm.RIGHT])
    assert r.ok, r.reason
    return r.trajectory


def _events(rig, kind=None):
    return [e for e in rig.loop.peek_events() if kind is None or e.kind == kind]


def test_both_arms_stream_a_trajectory_tracked_within_tolerance(rig):
    trajs, tokens = {}, {}
    for arm in Arm:
        mid = (HOME[arm] + _goal(arm)) / 2 + 0.05
        trajs[arm] = _traj(HOME[arm], _goal(arm), mid)
        tokens[arm] = rig.loop.start_trajectory(arm, trajs[arm])
    k0 = len(rig.feedback[Arm.LEFT])
    n = max(t.n_samples for t in trajs.values()) + 10
    rig.cycle(n)
    done = {e.token for e in _events(rig, "done")}
    assert set(tokens.values()) <= done and not _events(rig, "fault")
    for arm in Arm:
        fb = np.array(rig.feedback[arm][k0:])
        t = trajs[arm]
        # tracking: each feedback sample within 0.01 rad of the plan 1..3 cycles earlier
        for k in range(len(fb)):
            lagged = t.q_rad[np.clip(np.arange(k - 3, k + 1), 0, t.n_samples - 1)]
            assert np.min(np.max(np.abs(lagged - fb[k]), axis=1)) <= 0.01, k
        np.testing.assert_allclose(fb[-1], _goal(arm), atol=1e-6)
        v = np.diff(fb, axis=0) / DT
        assert np.all(np.abs(v) <= LIMITS[arm].velocity_rad_s * 1.001)
        a = np.diff(v, axis=0) / DT
        assert np.all(np.abs(a) <= LIMITS[arm].acceleration_rad_s2 * 1.05)
        assert rig.controllers[arm].stale_cycles == 0
    assert rig.loop.missed_messages() == {arm: 0 for arm in Arm}
    lat = rig.loop.latencies()
    assert lat.size > 0 and np.all(lat >= 0)
    reply = rig.loop.reply_latencies()  # from the kernel's receive timestamp
    assert reply.size == lat.size and np.all(np.isfinite(reply)) and np.all(reply >= lat - 1e-3)


# (fault, injection, cycles before the condition exists)
def _inject(rig, name):
    arm = Arm.RIGHT
    c = rig.controllers[arm]
    if name is FaultName.MOTOR_SUPERVISION:
        c.inject_overload()
        return 0
    if name is FaultName.EGM_TIMEOUT:
        c.silence()
        return math.floor(rig.cfg.faults.egm_timeout_s / DT)
    if name is FaultName.EGM_STALE:
        c.freeze_seqno(100)
        return rig.cfg.faults.stale_reads
    if name is FaultName.EGM_SESSION_LOST:
        c.drop_packets(10**6, outgoing=False)  # the controller hears nothing: its comm timeout
        return int(round(0.1 / DT))
    if name is FaultName.TRACKING_ERROR:
        rig.world.offset(arm, 1, 0.2)
        return 0
    kw = dict(object_expected=True, object_held=True, object_lost=False, fault=None, fault_code=0)
    if name is FaultName.OBJECT_LOST:
        kw.update(object_held=False, object_lost=True)
    elif name is FaultName.GRIPPER_HEARTBEAT:
        kw.update(fault="gripper_heartbeat")
    elif name is FaultName.GRIPPER_FAULT:
        kw.update(fault="gripper_fault", fault_code=3)
    rig.loop.report_gripper(arm, **kw)
    return 0


@pytest.mark.parametrize(
    "name",
    [
        FaultName.MOTOR_SUPERVISION,
        FaultName.EGM_TIMEOUT,
        FaultName.EGM_STALE,
        FaultName.EGM_SESSION_LOST,
        FaultName.TRACKING_ERROR,
        FaultName.OBJECT_LOST,
        FaultName.GRIPPER_HEARTBEAT,
        FaultName.GRIPPER_FAULT,
    ],
)
def test_each_fault_is_detected_by_name_within_3_cycles_and_motion_stops(kin_world, name):
    rig = Rig(kin_world, egm_overrides={"comm_timeout_s": 0.1})
    try:
        arm = Arm.RIGHT
        rig.cycle(3)
        traj = _traj(HOME[arm], _goal(arm, 1.0))
        rig.loop.start_trajectory(arm, traj)
        rig.cycle(traj.n_samples // 3)  # well under way
        assert np.max(np.abs(rig.world.arm_dq_rad_s(arm))) > 0.2
        grace = _inject(rig, name)
        rig.cycle(grace)
        found = None
        for k in range(1, 4):
            rig.cycle(1)
            faults = [e.fault for e in _events(rig, "fault") if e.fault.name is name]
            if faults:
                found = faults[0]
                break
        assert found is not None, f"{name.value} not detected within 3 cycles; events {rig.loop.peek_events()}"
        assert found.arm is arm and found.cause
        assert len([e for e in _events(rig, "fault") if e.fault.name is name]) == 1  # edge-triggered
        rig.cycle(150)
        assert len([e for e in _events(rig, "fault") if e.fault.name is name]) == 1
        assert np.all(np.abs(rig.world.arm_dq_rad_s(arm)) < 1e-9)  # the arm stands still
        assert rig.loop.snapshot(arm).mode is StreamMode.HOLD
        assert not np.allclose(rig.world.arm_q_rad(arm), _goal(arm, 1.0), atol=1e-3)  # it did not finish
        assert rig.loop.snapshot(Arm.LEFT).faults == ()  # the other arm is not concerned
        # motion is blocked while the fault is latched
        rig.loop.start_trajectory(arm, _traj(np.array(rig.loop.snapshot(arm).reference_q_rad), HOME[arm]))
        rig.cycle(2)
        assert _events(rig, "rejected")
    finally:
        rig.close()


def test_safe_stop_decelerates_within_limits(rig):
    arm = Arm.LEFT
    traj = _traj(HOME[arm], _goal(arm, 1.0))
    rig.loop.start_trajectory(arm, traj)
    rig.cycle(traj.n_samples // 2)
    k0 = len(rig.feedback[arm])
    rig.loop.stop(arm)
    rig.cycle(200)
    fb = np.array(rig.feedback[arm][k0 - 2:])
    v = np.diff(fb, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    assert np.all(np.abs(a) <= LIMITS[arm].acceleration_rad_s2 * 1.05)
    assert np.all(np.abs(v[-5:]) < 1e-9)
    assert rig.loop.snapshot(arm).mode is StreamMode.HOLD and not _events(rig, "fault")


def test_start_state_mismatch_is_refused(rig):
    arm = Arm.RIGHT
    start = HOME[arm] + np.array([0, 0, 0, 0.02, 0, 0, 0])
    rig.loop.start_trajectory(arm, _traj(start, _goal(arm)))
    rig.cycle(2)
    [f] = [e.fault for e in _events(rig, "fault")]
    assert f.name is FaultName.START_STATE_MISMATCH and "joint 3" in f.cause
    assert _events(rig, "rejected")
    np.testing.assert_allclose(rig.world.arm_q_rad(arm), HOME[arm], atol=1e-9)


def test_recovery_after_collision_stop(rig):
    arm = Arm.RIGHT
    traj = _traj(HOME[arm], _goal(arm))
    rig.loop.start_trajectory(arm, traj)
    rig.cycle(20)
    rig.controllers[arm].inject_overload()
    rig.cycle(10)
    assert rig.loop.snapshot(arm).faults[0].name is FaultName.MOTOR_SUPERVISION
    rig.controllers[arm].restart_session()  # the operator restarts RAPID
    rig.loop.clear_faults(arm)  # and the executive recovers explicitly
    rig.cycle(3)
    here = np.array(rig.loop.snapshot(arm).feedback_q_rad)
    rig.loop.start_trajectory(arm, _traj(here, HOME[arm]))
    rig.cycle(traj.n_samples + 10)
    assert _events(rig, "done")
    np.testing.assert_allclose(rig.world.arm_q_rad(arm), HOME[arm], atol=1e-6)


def test_spin_wait_answers_every_message_in_real_time(kin_world):
    """The loop process's wait (poll without sleeping around the due time) in real time: every
    EgmRobot answered before the controller's next tick, no stale cycle, the spin exercised,
    and a wait with nothing due returns empty-handed."""
    import time

    rig = Rig(kin_world, spin_s=0.0005)
    try:
        traj = _traj(HOME[Arm.RIGHT], _goal(Arm.RIGHT, 0.1))
        rig.loop.start_trajectory(Arm.RIGHT, traj)
        n = traj.n_samples + 5
        t_next = time.monotonic()
        for _ in range(n):
            t_next += DT
            kin_world.step()
            for c in rig.controllers.values():
                c.tick(kin_world.sim_time_s)
            rig.clock.t = 100.0 + kin_world.sim_time_s
            before = rig.loop.ticks
            while rig.loop.ticks < before + 2:
                assert rig.loop.poll_once(0.05) > 0
            time.sleep(max(0.0, t_next - time.monotonic()))
        assert rig.loop.ticks == 2 * n
        assert all(c.stale_cycles == 0 and c.late_cycles == 0 for c in rig.controllers.values())
        assert [e.kind for e in _events(rig)] == ["done"]
        assert rig.loop.spin_polls > 0
        assert rig.loop.poll_once(0.01) == 0  # the controller is quiet: nothing to answer
    finally:
        rig.close()


def test_spin_longer_than_half_a_cycle_is_refused():
    from tube_exec.exec_config import load_executive_config
    from tube_exec.rt_loop import RtLoop

    with pytest.raises(ValueError, match="spin_s"):
        RtLoop({}, LIMITS, load_executive_config(), spin_s=0.003)


def test_a_message_the_loop_read_too_late_to_answer_is_counted_as_missed(rig):
    """Two EgmRobot in the socket before the loop reads it: it answers the newest only, the
    older one counts as missed (and the controller saw a stale cycle)."""
    for _ in range(2):
        rig.world.step()
        for c in rig.controllers.values():
            c.tick(rig.world.sim_time_s)
    rig.clock.t = 100.0 + rig.world.sim_time_s
    rig.loop.poll_once(0.05)
    rig.cycle(2)
    assert rig.loop.missed_messages() == {arm: 1 for arm in Arm}
    assert all(c.stale_cycles == 1 for c in rig.controllers.values())


def test_a_snapshot_taken_mid_cycle_pairs_the_feedback_with_its_own_cycle(rig):
    # the executor judges rest from two snapshots one cycle apart: a snapshot that counted the new
    # EgmRobot but still showed the old feedback looked like a cycle without motion (CI, 2026-12-22)
    arm = Arm.RIGHT
    ch = rig.loop._arms[arm].channel
    send = ch.reply
    mid = []

    def reply(q_rad, dq_rad_s):  # the slow path reads while the loop thread is inside its tick
        mid.append(rig.loop.snapshot(arm))
        send(q_rad, dq_rad_s)

    ch.reply = reply
    rig.loop.start_trajectory(arm, _traj(HOME[arm], _goal(arm)))
    k0 = len(rig.feedback[arm])
    rig.cycle(40)
    fb = rig.feedback[arm][k0:]  # the feedback after each of the 40 whole cycles
    c_end = rig.loop.snapshot(arm).cycle
    after = {c_end - len(fb) + 1 + i: q for i, q in enumerate(fb)}  # keyed by the loop's cycle count
    moving = 0
    for s in mid[-30:]:
        assert s.cycle in after, s.cycle
        np.testing.assert_array_equal(np.array(s.feedback_q_rad), after[s.cycle])
        moving += s.cycle - 1 in after and bool(np.any(after[s.cycle] != after[s.cycle - 1]))
    assert moving >= 20  # the arm moved, so a stale pairing would have shown
