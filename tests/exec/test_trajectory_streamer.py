"""TOPP-RA adapter and the ruckig streamer: limits respected, end state reached, safe stop."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import StateError
from tube_common.plan import Arm
from tube_exec.limits import load_arm_limits
from tube_exec.streamer import ArmStreamer, StreamMode
from tube_exec.trajectory import TimingStatus, line_optimum_s, time_parameterize, time_straight_line

LIMITS = load_arm_limits(Arm.RIGHT)
MID = (LIMITS.lower_rad + LIMITS.upper_rad) / 2
SPAN = (LIMITS.upper_rad - LIMITS.lower_rad) / 2


def _path(seed: int, n: int, reach: float = 0.4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    steps = rng.uniform(-1, 1, (n, 7)) * SPAN * reach / n
    return MID + np.cumsum(steps, axis=0)


def test_limits_come_from_urdf_and_robot_yaml():
    assert LIMITS.velocity_rad_s.shape == (7,) and LIMITS.velocity_rad_s[0] == pytest.approx(3.14159)
    assert np.all(LIMITS.acceleration_rad_s2 > 0) and np.all(LIMITS.jerk_rad_s3 > 0)
    with pytest.raises(ValueError):
        LIMITS.velocity_rad_s[0] = 1.0  # read-only


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 12))
def test_toppra_respects_limits_and_ends_at_rest(seed, n):
    wp = _path(seed, n)
    raw = time_parameterize(wp, LIMITS, acceleration_scale=0.85, jerk_limited=False)
    smooth = time_parameterize(wp, LIMITS, acceleration_scale=0.85)
    assert raw.ok and smooth.ok, raw.reason + smooth.reason
    assert raw.trajectory.duration_s == pytest.approx(smooth.trajectory.duration_s)
    assert abs((raw.trajectory.n_samples - 1) * 0.004 - raw.trajectory.duration_s) <= 0.004
    assert smooth.trajectory.n_samples >= raw.trajectory.n_samples
    for t in (raw.trajectory, smooth.trajectory):
        np.testing.assert_allclose(t.q_rad[0], wp[0])
        np.testing.assert_allclose(t.q_rad[-1], wp[-1])
        assert np.all(t.dq_rad_s[[0, -1]] == 0)
        assert np.all(np.abs(t.dq_rad_s) <= LIMITS.velocity_rad_s * 1.02)
        assert np.all(np.abs(t.ddq_rad_s2) <= LIMITS.acceleration_rad_s2 * 0.85 * 1.05)
        assert all(LIMITS.contains(q, 1e-6) for q in t.q_rad)


@pytest.mark.parametrize(
    "waypoints, status, words",
    [
        (np.zeros((1, 7)), TimingStatus.INVALID_PATH, "N>=2"),  # one waypoint
        (np.full((2, 7), np.nan), TimingStatus.INVALID_PATH, "not finite"),
        (np.array([[0.0] * 7, [9.0] + [0.0] * 6]), TimingStatus.INVALID_PATH, "outside its limits"),
    ],
)
def test_bad_paths_are_values_not_exceptions(waypoints, status, words):
    r = time_parameterize(waypoints, LIMITS)
    assert r.status is status and words in r.reason and r.trajectory is None


def test_repeated_waypoints_give_a_trajectory_at_rest():
    r = time_parameterize(np.tile(MID, (3, 1)), LIMITS)
    assert r.ok and r.trajectory.duration_s == 0.0 and r.trajectory.n_samples == 1


def _run(streamer: ArmStreamer, max_ticks: int):
    qs, dqs = [], []
    for _ in range(max_ticks):
        mode = streamer.step()
        qs.append(streamer.q_ref_rad.copy())
        dqs.append(streamer.dq_ref_rad_s.copy())
        if mode is StreamMode.HOLD:
            break
    return np.array(qs), np.array(dqs)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_streamed_reference_is_jerk_limited_and_near_optimal(seed):
    wp = _path(seed, 6)
    t = time_parameterize(wp, LIMITS, acceleration_scale=0.85).trajectory
    s = ArmStreamer(LIMITS)
    s.reset(wp[0])
    s.start(t)
    q, dq = _run(s, 10 * t.n_samples + 500)
    assert s.mode is StreamMode.HOLD and s.ruckig_errors == 0
    np.testing.assert_allclose(q[-1], wp[-1], atol=1e-6)
    assert np.all(np.abs(dq) <= LIMITS.velocity_rad_s * (1 + 1e-6))
    ddq = np.diff(np.vstack([np.zeros(7), dq]), axis=0) / 0.004
    assert np.all(np.abs(ddq) <= LIMITS.acceleration_rad_s2 * 1.02)
    jerk = np.diff(ddq, axis=0) / 0.004
    assert np.all(np.abs(jerk) <= LIMITS.jerk_rad_s3 * 1.05)
    # executed vs TOPP-RA's optimum: longer only by the smoothing window, at most 2 a / j
    window_s = float(np.max(2 * LIMITS.acceleration_rad_s2 * 0.85 / LIMITS.jerk_rad_s3))
    assert len(q) * 0.004 <= t.duration_s + window_s + 0.012


def test_stop_brings_the_reference_to_rest_within_limits():
    wp = _path(3, 4, reach=1.0)
    t = time_parameterize(wp, LIMITS).trajectory
    s = ArmStreamer(LIMITS)
    s.reset(wp[0])
    s.start(t)
    for _ in range(t.n_samples // 2):
        s.step()
    assert np.any(np.abs(s.dq_ref_rad_s) > 0.1)
    with pytest.raises(StateError):
        s.start(t)
    s.stop()
    q, dq = _run(s, 1000)
    assert s.mode is StreamMode.HOLD and np.all(s.dq_ref_rad_s == 0)
    ddq = np.diff(dq, axis=0) / 0.004
    assert np.all(np.abs(ddq) <= LIMITS.acceleration_rad_s2 * 1.02)
    assert len(q) < 1000


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_straight_segment_is_jerk_limited_and_stays_on_the_line(seed):
    wp = _path(seed, 2, reach=0.6)
    t = time_parameterize(wp, LIMITS).trajectory
    d = wp[1] - wp[0]
    s = (t.q_rad - wp[0]) @ d / (d @ d)
    np.testing.assert_allclose(t.q_rad, wp[0] + s[:, None] * d, atol=1e-9)  # on the segment
    assert np.all(np.diff(s) >= -1e-12)  # never backwards
    dq = np.diff(t.q_rad, axis=0) / 0.004
    ddq = np.diff(dq, axis=0) / 0.004
    jerk = np.diff(ddq, axis=0) / 0.004
    assert np.all(np.abs(dq) <= LIMITS.velocity_rad_s * 1.001)
    assert np.all(np.abs(ddq) <= LIMITS.acceleration_rad_s2 * 1.01)
    assert np.all(np.abs(jerk) <= LIMITS.jerk_rad_s3 * 1.05)
    assert (t.n_samples - 1) * 0.004 >= t.duration_s - 0.004  # never faster than TOPP-RA's optimum


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), vscale=st.sampled_from([1.0, 0.5, 0.3]), reach=st.floats(0.02, 1.0))
def test_straight_line_fast_path_streams_what_toppra_path_streams_and_its_optimum_is_toppras(seed, vscale, reach):
    """The executor's fast path for straight segments skips TOPP-RA: the same samples, and the
    closed-form optimum equals TOPP-RA's (the benchmark's reference is not redefined)."""
    wp = _path(seed, 2, reach=reach)
    fast = time_straight_line(wp, LIMITS, velocity_scale=vscale, acceleration_scale=0.98)
    full = time_parameterize(wp, LIMITS, velocity_scale=vscale, acceleration_scale=0.98)
    assert fast.ok and full.ok
    np.testing.assert_array_equal(fast.trajectory.q_rad, full.trajectory.q_rad)
    np.testing.assert_array_equal(fast.trajectory.dq_rad_s, full.trajectory.dq_rad_s)
    assert fast.trajectory.duration_s == pytest.approx(full.trajectory.duration_s, rel=1e-3)


def test_line_optimum_is_bang_bang():
    v, a = np.full(7, 2.0), np.full(7, 4.0)
    q0 = np.zeros(7)
    q1 = np.zeros(7)
    q1[0] = 0.25  # short: triangle, 2 sqrt(L / a)
    assert line_optimum_s(q0, q1, v, a) == pytest.approx(0.5)
    q1[0] = 3.0  # long: trapezoid, L / v + v / a
    assert line_optimum_s(q0, q1, v, a) == pytest.approx(1.5 + 0.5)
    q1[1] = 3.0  # two joints: the path bounds scale by sqrt(2)
    assert line_optimum_s(q0, q1, v, a) == pytest.approx(2.0)
    assert line_optimum_s(q0, q0, v, a) == 0.0


@pytest.mark.parametrize(
    "waypoints, status, words",
    [
        (np.zeros((3, 7)), TimingStatus.INVALID_PATH, "(2, 7)"),
        (np.full((2, 7), np.nan), TimingStatus.INVALID_PATH, "not finite"),
        (np.array([[0.0] * 7, [9.0] + [0.0] * 6]), TimingStatus.INVALID_PATH, "outside its limits"),
    ],
)
def test_straight_line_bad_input_is_a_value(waypoints, status, words):
    r = time_straight_line(waypoints, LIMITS)
    assert r.status is status and words in r.reason and r.trajectory is None


def test_straight_line_of_zero_length_is_one_sample_at_rest():
    r = time_straight_line(np.array([MID, MID]), LIMITS)
    assert r.ok and r.trajectory.n_samples == 1 and r.trajectory.duration_s == 0.0
