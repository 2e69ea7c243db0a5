"""Time-optimal parameterisation of joint paths with TOPP-RA: the one adapter (ROS-free).

TOPP-RA returns ``None`` when it cannot parameterise a path; here that becomes a
:class:`TimingResult` with a status and a reason. The successful result is sampled once on the
controller's 4 ms grid into read-only arrays, so the real-time loop only indexes.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from enum import Enum

import numpy as np

from tube_exec.limits import ArmLimits

__all__ = ["TimingStatus", "TimedTrajectory", "TimingResult", "time_parameterize", "time_straight_line", "line_optimum_s"]

# toppra logs at INFO/DEBUG on import and per call; keep library code quiet.
logging.getLogger("toppra").setLevel(logging.WARNING)


class TimingStatus(Enum):
    """Outcome of :func:`time_parameterize`."""

    OK = "ok"
    INVALID_PATH = "invalid_path"  # wrong shape, non-finite, outside position limits
    INFEASIBLE = "infeasible"  # TOPP-RA found no parameterisation (its None)


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class TimedTrajectory:
    """A joint trajectory sampled every ``dt_s`` from t = 0 to ``duration_s`` inclusive.

    Attributes:
        dt_s: sample period [s].
        duration_s: the jerk-unlimited time-optimal duration [s]: TOPP-RA's, or for
            :func:`time_straight_line` the closed form along the segment (which TOPP-RA
            reproduces to 1e-4; tests/exec/test_trajectory_streamer.py).
        q_rad: (M, 7) positions [rad]; row k is at t = k * dt_s. Without smoothing the last
            row is at duration_s; with it, (M - 1) * dt_s exceeds duration_s by the window.
        dq_rad_s: (M, 7) velocities [rad/s].
        ddq_rad_s2: (M, 7) accelerations [rad/s^2].
    """

    dt_s: float
    duration_s: float
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    ddq_rad_s2: np.ndarray

    @property
    def n_samples(self) -> int:
        """Number of rows M."""
        return int(self.q_rad.shape[0])


@dataclass(frozen=True)
class TimingResult:
    """What :func:`time_parameterize` returns.

    Attributes:
        status: OK or why not.
        reason: one readable line ("" when OK).
        trajectory: the sampled trajectory when OK, else None.
        compute_time_s: wall time spent in TOPP-RA and sampling [s].
    """

    status: TimingStatus
    reason: str
    trajectory: TimedTrajectory | None
    compute_time_s: float

    @property
    def ok(self) -> bool:
        """True when a trajectory was found."""
        return self.status is TimingStatus.OK


def _fail(status: TimingStatus, reason: str, t0: float) -> TimingResult:
    return TimingResult(status, reason, None, time.perf_counter() - t0)


def _check_scales(velocity_scale: float, acceleration_scale: float, dt_s: float) -> None:
    if not (0 < velocity_scale <= 1 and 0 < acceleration_scale <= 1 and dt_s > 0):
        raise ValueError("velocity_scale and acceleration_scale must be in (0, 1], dt_s > 0")


def _invalid_waypoints(wp: np.ndarray, limits: ArmLimits, t0: float) -> TimingResult | None:
    """INVALID_PATH for a non-finite waypoint or one outside the position limits, else None."""
    if not np.all(np.isfinite(wp)):
        return _fail(TimingStatus.INVALID_PATH, "a waypoint is not finite", t0)
    for i, q in enumerate(wp):
        if not limits.contains(q, 1e-9):
            j = int(np.argmax(np.maximum(limits.lower_rad - q, q - limits.upper_rad)))
            return _fail(TimingStatus.INVALID_PATH, f"waypoint {i} joint {j} = {q[j]:.4f} rad is outside its limits", t0)
    return None


def _at_rest(q_rad: np.ndarray, dt_s: float, t0: float) -> TimingResult:
    """Nothing to move: one sample at ``q_rad``, at rest."""
    z = np.zeros((1, 7))
    return TimingResult(TimingStatus.OK, "", TimedTrajectory(dt_s, 0.0, _ro(np.asarray(q_rad)[None]), _ro(z), _ro(z)),
                        time.perf_counter() - t0)


def time_parameterize(
    waypoints_rad,
    limits: ArmLimits,
    *,
    dt_s: float = 0.004,
    velocity_scale: float = 1.0,
    acceleration_scale: float = 1.0,
    jerk_limited: bool = True,
) -> TimingResult:
    """Time-parameterise a joint path through ``waypoints_rad`` at rest at both ends.

    The geometric path is a natural cubic spline through the waypoints over their cumulative
    joint-space chord length; TOPP-RA finds the fastest timing under the scaled velocity and
    acceleration limits.

    Args:
        waypoints_rad: (N >= 2, 7) joint waypoints, chain order [rad].
        limits: the arm's limits.
        dt_s: sample period of the result [s] (the EGM cycle, 0.004).
        velocity_scale: fraction of the velocity limits to use, in (0, 1].
        acceleration_scale: fraction of the acceleration limits to use, in (0, 1].
        jerk_limited: make the samples respect the arm's jerk limits too: a straight segment
            (2 waypoints) becomes ruckig's time-optimal jerk-limited motion along it; a longer
            path gets TOPP-RA's timing smoothed by a moving average whose length bounds the
            jerk. ``duration_s`` stays TOPP-RA's (jerk-unlimited) optimum; the samples run
            longer by what the jerk limit costs.

    Returns:
        A :class:`TimingResult`; never None, never raises for a bad path.
    """
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    t0 = time.perf_counter()
    _check_scales(velocity_scale, acceleration_scale, dt_s)
    wp = np.asarray(waypoints_rad, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 7 or wp.shape[0] < 2:
        return _fail(TimingStatus.INVALID_PATH, f"expected (N>=2, 7) waypoints, got shape {wp.shape}", t0)
    bad = _invalid_waypoints(wp, limits, t0)
    if bad is not None:
        return bad
    # drop repeated waypoints: a zero-length segment has no direction
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    wp = wp[keep]
    if wp.shape[0] < 2:  # nothing to move: a single sample at rest
        return _at_rest(wp[0], dt_s, t0)
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    path = ta.SplineInterpolator(ss, wp, bc_type="natural")  # two waypoints: a straight line
    v = np.asarray(limits.velocity_rad_s) * velocity_scale
    a = np.asarray(limits.acceleration_rad_s2) * acceleration_scale
    n_grid = int(min(1000, max(100, 60 * wp.shape[0])))
    instance = algo.TOPPRA(
        [constraint.JointVelocityConstraint(np.c_[-v, v]), constraint.JointAccelerationConstraint(np.c_[-a, a])],
        path,
        gridpoints=np.linspace(0.0, ss[-1], n_grid),
        parametrizer="ParametrizeConstAccel",
    )
    try:
        traj = instance.compute_trajectory(0.0, 0.0)
    except Exception as exc:  # toppra raises assorted errors on degenerate input
        return _fail(TimingStatus.INFEASIBLE, f"TOPP-RA failed: {type(exc).__name__}: {exc}", t0)
    if traj is None:
        code = getattr(getattr(instance, "problem_data", None), "return_code", "unknown")
        return _fail(TimingStatus.INFEASIBLE, f"TOPP-RA found no parameterisation ({code})", t0)
    duration = float(traj.duration)
    n = int(np.floor(duration / dt_s + 1e-9)) + 1
    ts = np.minimum(np.arange(n + 1) * dt_s, duration)
    if ts[-2] >= duration - 1e-12:
        ts = ts[:-1]
    q = traj(ts)
    dq = traj(ts, 1)
    ddq = traj(ts, 2)
    q[0], q[-1] = wp[0], wp[-1]
    dq[0] = dq[-1] = 0.0
    ddq[-1] = 0.0
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(ddq))):
        return _fail(TimingStatus.INFEASIBLE, "TOPP-RA returned non-finite samples", t0)
    if not np.all([limits.contains(row, 1e-6) for row in q]):
        return _fail(TimingStatus.INVALID_PATH, "the spline through the waypoints leaves the position limits", t0)
    if jerk_limited:
        line = _straight_line(wp[0], wp[-1], limits, v, a, dt_s) if wp.shape[0] == 2 else None
        if line is not None:
            q, dq, ddq = line
        else:
            q, dq, ddq = _box_smooth(q, dq, ddq, _box_length(ddq, limits, dt_s, q, dq))
    result = TimedTrajectory(dt_s, duration, _ro(q), _ro(dq), _ro(ddq))
    return TimingResult(TimingStatus.OK, "", result, time.perf_counter() - t0)


def line_optimum_s(q0_rad, q1_rad, velocity_rad_s, acceleration_rad_s2) -> float:
    """Time-optimal rest-to-rest duration along the straight joint-space segment q0 -> q1
    under per-joint velocity and acceleration bounds, jerk unlimited [s].

    Along the line every joint moves in proportion to its share of the segment, so the bounds
    become one path speed bound ``v_s = min_j v_j / |u_j|`` and one path acceleration bound
    ``a_s = min_j a_j / |u_j|`` (u: unit direction); the optimum is bang-bang: a triangular
    speed profile, ``2 sqrt(L / a_s)``, or a trapezoid, ``L / v_s + v_s / a_s``. This is the
    problem TOPP-RA solves on a two-waypoint path (there by discretisation).

    Args:
        q0_rad, q1_rad: (7,) start and end [rad].
        velocity_rad_s: (7,) velocity bounds [rad/s].
        acceleration_rad_s2: (7,) acceleration bounds [rad/s^2].
    """
    d = np.asarray(q1_rad, dtype=float) - np.asarray(q0_rad, dtype=float)
    length = float(np.linalg.norm(d))
    if length <= 0.0:
        return 0.0
    u = np.abs(d) / length
    moving = u > 0
    v_s = float(np.min(np.asarray(velocity_rad_s, dtype=float)[moving] / u[moving]))
    a_s = float(np.min(np.asarray(acceleration_rad_s2, dtype=float)[moving] / u[moving]))
    if length < v_s * v_s / a_s:
        return 2.0 * float(np.sqrt(length / a_s))
    return length / v_s + v_s / a_s


def time_straight_line(
    waypoints_rad,
    limits: ArmLimits,
    *,
    dt_s: float = 0.004,
    velocity_scale: float = 1.0,
    acceleration_scale: float = 1.0,
) -> TimingResult:
    """Time a straight joint-space segment without TOPP-RA: the fast path for two waypoints.

    The samples are exactly what :func:`time_parameterize` streams for a two-waypoint path
    (ruckig's time-optimal jerk-limited motion along the segment, phase-synchronised);
    ``duration_s`` is the closed-form jerk-unlimited optimum (:func:`line_optimum_s`, equal to
    TOPP-RA's to 1e-4). About 0.5 ms instead of TOPP-RA's 5-20 ms before the motion starts.

    Args:
        waypoints_rad: (2, 7) start and end, chain order [rad] (repeated waypoints allowed).
        limits: the arm's limits.
        dt_s: sample period [s].
        velocity_scale: fraction of the velocity limits, in (0, 1].
        acceleration_scale: fraction of the acceleration limits, in (0, 1].

    Returns:
        A :class:`TimingResult`; INVALID_PATH for a bad shape, non-finite values or a point
        outside the position limits; INFEASIBLE if ruckig cannot synchronise the joints.
    """
    t0 = time.perf_counter()
    _check_scales(velocity_scale, acceleration_scale, dt_s)
    wp = np.asarray(waypoints_rad, dtype=float)
    if wp.shape != (2, 7):
        return _fail(TimingStatus.INVALID_PATH, f"expected (2, 7) waypoints, got shape {wp.shape}", t0)
    bad = _invalid_waypoints(wp, limits, t0)
    if bad is not None:
        return bad
    if float(np.linalg.norm(wp[1] - wp[0])) <= 1e-9:
        return _at_rest(wp[0], dt_s, t0)
    v = np.asarray(limits.velocity_rad_s) * velocity_scale
    a = np.asarray(limits.acceleration_rad_s2) * acceleration_scale
    line = _straight_line(wp[0], wp[1], limits, v, a, dt_s)
    if line is None:
        return _fail(TimingStatus.INFEASIBLE, "ruckig cannot synchronise the joints along the segment", t0)
    q, dq, ddq = line
    result = TimedTrajectory(dt_s, line_optimum_s(wp[0], wp[1], v, a), _ro(q), _ro(dq), _ro(ddq))
    return TimingResult(TimingStatus.OK, "", result, time.perf_counter() - t0)


def _straight_line(q0, q1, limits: ArmLimits, v, a, dt_s: float):
    """Time-optimal jerk-limited rest-to-rest motion along the straight joint-space segment
    q0 -> q1: ruckig with phase synchronisation (every joint on the same profile shape, so the
    path stays on the line). None if ruckig cannot synchronise the phases."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    inp = InputParameter(7)
    inp.current_position = list(q0)
    inp.target_position = list(q1)
    inp.max_velocity = list(v)
    inp.max_acceleration = list(a)
    inp.max_jerk = list(limits.jerk_rad_s3)
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(7)
    try:
        res = Ruckig(7).calculate(inp, traj)
    except Exception:
        return None
    if res not in (Result.Working, Result.Finished):
        return None
    n = int(np.ceil(traj.duration / dt_s - 1e-9)) + 1
    q = np.empty((n, 7))
    dq = np.empty((n, 7))
    ddq = np.empty((n, 7))
    for k in range(n):
        p_, v_, a_ = traj.at_time(min(k * dt_s, traj.duration))
        q[k], dq[k], ddq[k] = p_, v_, a_
    # on the line: project out ruckig's rounding
    d = np.asarray(q1) - np.asarray(q0)
    s_ = np.clip((q - q0) @ d / float(d @ d), 0.0, 1.0)
    q = q0 + s_[:, None] * d
    q[-1], dq[-1], ddq[-1] = q1, 0.0, 0.0
    return q, dq, ddq


def _box_length(ddq: np.ndarray, limits: ArmLimits, dt_s: float, q=None, dq=None) -> int:
    """Samples n of the moving average that bounds the jerk by the arm's jerk limits.

    After a moving average over n samples the jerk is (a[k] - a[k - n]) / (n dt), with the
    trajectory at rest before and after: the smallest n for which that stays within every
    joint's jerk limit, for TOPP-RA's accelerations and for the finite-difference
    accelerations of the velocity and position samples (what the controller sees). At most
    the range of a joint's acceleration over its jerk limit (a full reversal, 2 a / j), often
    less.
    """
    jerk = np.asarray(limits.jerk_rad_s3)
    z = np.zeros((1, 7))
    series = [np.vstack([z, ddq, z])]
    if dq is not None:
        series.append(np.diff(np.vstack([z, dq, z]), axis=0) / dt_s)
    if q is not None:
        qq = np.vstack([q[:1], q[:1], q, q[-1:], q[-1:]])
        series.append(np.diff(qq, n=2, axis=0) / dt_s**2)
    spread = max(float(np.max(np.ptp(a, axis=0) / jerk)) for a in series)
    n_max = max(1, int(np.ceil(spread / dt_s)) + 1)
    for n in range(1, n_max):
        ok = True
        for a in series:
            pad = np.vstack([np.zeros((n, 7)), a, np.zeros((n, 7))])
            if np.any(np.abs(pad[n:] - pad[:-n]) > jerk * n * dt_s * (1 - 1e-9)):
                ok = False
                break
        if ok:
            return n
    return n_max


def _box_smooth(q, dq, ddq, n: int):
    """Moving average of n samples over a trajectory held at rest before and after.

    A moving average is a convex combination, so velocities and accelerations stay within the
    bounds they had; each acceleration jump becomes a ramp over n samples (bounded jerk), and
    the motion takes (n - 1) samples longer.
    """
    if n <= 1:
        return q, dq, ddq

    def avg(x, pad_first, pad_last):
        padded = np.vstack([np.tile(pad_first, (n - 1, 1)), x, np.tile(pad_last, (n - 1, 1))])
        c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), padded]), axis=0)
        return (c[n:] - c[:-n]) / n

    z = np.zeros(7)
    qs = avg(q, q[0], q[-1])
    qs[0], qs[-1] = q[0], q[-1]
    dqs = avg(dq, z, z)
    dqs[0] = dqs[-1] = 0.0
    return qs, dqs, avg(ddq, z, z)
