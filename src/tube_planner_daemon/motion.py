"""Motion planning for one arm in the planning world: linear segments, transits, fine re-checks.

- Linear pick-up / place-down: a straight line of the TCP along the hole axis, followed in joint
  space by IK seeded with the previous waypoint (continuity is checked).
- Transit: first the straight joint-space segment; if that is not valid, OMPL plans in joint space.
  With a tube in hand the held tube must stay upright: OMPL's ``ProjectedStateSpace`` with a
  :class:`TiltConstraint` (a hinge on the tube axis' angle from vertical), plus a validity check
  of collisions (the held tube included). The path is simplified, then every path that leaves
  this module has been re-checked at fine resolution (``motion.check_step_rad``): collisions and,
  with a tube in hand, the tilt bound.

OMPL's conventions (status objects, state types, log output) stay in this module.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tube_common.plan import Arm
from tube_planner_daemon.kinematics import ArmKinematics
from tube_planner_daemon.planner_config import PlannerConfig
from tube_planner_daemon.planning_world import PlanningWorld

__all__ = ["MotionResult", "ArmMotion", "TiltConstraint", "interpolate_path", "tilt_of"]

#: Largest joint change allowed between two waypoints of a linear segment [rad].
LINEAR_MAX_JOINT_STEP_RAD = 0.1


@dataclass(frozen=True)
class MotionResult:
    """Outcome of one motion query.

    Attributes:
        ok: a valid path was found.
        reason: why not (empty when ``ok``).
        waypoints_rad: the path (N >= 2 waypoints of 7 values) [rad]; empty when not ``ok``.
        method: ``linear``, ``direct`` (straight joint segment) or ``ompl``.
        time_s: wall time spent [s].
    """

    ok: bool
    reason: str
    waypoints_rad: tuple[tuple[float, ...], ...]
    method: str
    time_s: float


def interpolate_path(waypoints: np.ndarray, step_rad: float) -> np.ndarray:
    """Densify a joint path so that no joint moves more than ``step_rad`` between samples.

    Args:
        waypoints: (N, 7) joint path [rad].
        step_rad: largest joint change between consecutive samples [rad].

    Returns:
        (M, 7) samples, M >= N, including every original waypoint.
    """
    wp = np.asarray(waypoints, dtype=float)
    out = [wp[0]]
    for a, b in zip(wp[:-1], wp[1:]):
        n = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / step_rad)))
        for k in range(1, n + 1):
            out.append(a + (b - a) * (k / n))
    return np.array(out)


def tilt_of(kin: ArmKinematics, q_rad: np.ndarray, axis_tcp: np.ndarray) -> np.ndarray:
    """Angle of a TCP-fixed direction from world +z for a batch of configurations (N,) [rad]."""
    T = kin.fk_batch(np.atleast_2d(q_rad))
    a = T[:, :3, :3] @ axis_tcp
    return np.arccos(np.clip(a[:, 2] / np.linalg.norm(a, axis=1), -1.0, 1.0))


def _make_tilt_constraint_class():
    import ompl.base as ob

    class _Tilt(ob.Constraint):
        """Hinge constraint f(q) = max(0, tilt(q) - max_tilt) on the held tube's axis [rad]."""

        def __init__(self, kin: ArmKinematics, axis_tcp: np.ndarray, max_tilt_rad: float) -> None:
            super().__init__(7, 1)
            self.kin = kin
            self.axis_tcp = np.asarray(axis_tcp, dtype=float) / np.linalg.norm(axis_tcp)
            self.max_tilt_rad = float(max_tilt_rad)
            self._last = None

        def _tilt(self, x):
            x = np.array(x, dtype=float)
            if self._last is not None and np.array_equal(self._last[0], x):
                return self._last[1]  # OMPL asks for function and jacobian at the same point
            T, axes_w, _ = self.kin.fk_batch(x[None, :], with_joints=True)
            a = T[0, :3, :3] @ self.axis_tcp
            out = (a, axes_w[0], math.acos(max(-1.0, min(1.0, float(a[2])))))
            self._last = (x, out)
            return out

        def function(self, x, out):
            _, _, tilt = self._tilt(x)
            out[0] = max(0.0, tilt - self.max_tilt_rad)

        def jacobian(self, x, out):
            a, axes_w, tilt = self._tilt(x)
            if tilt <= self.max_tilt_rad or math.sin(tilt) < 1e-9:
                out[0, :] = 0.0
                return
            da_z = np.cross(axes_w, a)[:, 2]  # d a_z / d q_i
            out[0, :] = -da_z / math.sin(tilt)

    return _Tilt


_TILT_CLASS = None


def TiltConstraint(kin: ArmKinematics, axis_tcp: np.ndarray, max_tilt_rad: float):
    """An OMPL ``Constraint`` keeping a TCP-fixed axis within ``max_tilt_rad`` of vertical."""
    global _TILT_CLASS
    if _TILT_CLASS is None:
        _TILT_CLASS = _make_tilt_constraint_class()
    return _TILT_CLASS(kin, axis_tcp, max_tilt_rad)


class ArmMotion:
    """Motion queries against one planning world.

    Args:
        world: the planning world (its held tube and the other arm are taken as they are).
        kinematics: per arm.
        cfg: planner configuration.
        seed: seed of OMPL's random generator.
    """

    def __init__(self, world: PlanningWorld, kinematics: dict[Arm, ArmKinematics], cfg: PlannerConfig,
                 seed: int = 0) -> None:
        import ompl.util as ou

        self.world = world
        self.kin = kinematics
        self.cfg = cfg
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        ou.RNG.setSeed(int(seed) + 1)
        self.rng = np.random.default_rng(seed)
        self.checks = 0

    # ------------------------------------------------------------------ validity
    def state_ok(self, arm: Arm, q: np.ndarray, tilt_axis_tcp: np.ndarray | None) -> str:
        """Empty string when a configuration is valid, else the reason (collision or tilt)."""
        kin = self.kin[arm]
        if not kin.within_limits(q, 1e-6):
            return "outside joint limits"
        T = kin.fk(q)
        if tilt_axis_tcp is not None:
            a = T[:3, :3] @ tilt_axis_tcp
            tilt = math.acos(max(-1.0, min(1.0, float(a[2]) / float(np.linalg.norm(a)))))
            if tilt > self.cfg.motion.max_tilt_rad + 1e-6:
                return f"held tube tilts {math.degrees(tilt):.1f} deg > {math.degrees(self.cfg.motion.max_tilt_rad):.1f} deg"
        self.world.set_arm(arm, q)
        self.checks += 1
        contacts = self.world.contacts(T if self.world.held_arm == arm else None)
        if contacts:
            return f"collision {contacts[0]}"
        return ""

    def check_path(self, arm: Arm, waypoints: np.ndarray, tilt_axis_tcp: np.ndarray | None) -> str:
        """Fine re-check of a path: empty string when every sample is valid, else the first reason."""
        with self.world.saved():
            for i, q in enumerate(interpolate_path(waypoints, self.cfg.motion.check_step_rad)):
                why = self.state_ok(arm, q, tilt_axis_tcp)
                if why:
                    return f"sample {i}: {why}"
        return ""

    # ------------------------------------------------------------------ linear
    def linear(self, arm: Arm, q_start: np.ndarray, direction_world: np.ndarray, length_m: float) -> MotionResult:
        """Follow a straight TCP line from ``q_start`` along ``direction_world`` for ``length_m``.

        Orientation is kept; waypoints every ``motion.linear_step_m``. Collisions are *not*
        checked here (the caller checks the path under the right gripper/held-tube condition).
        """
        t0 = time.perf_counter()
        kin = self.kin[arm]
        T0 = kin.fk(q_start)
        d = np.asarray(direction_world, dtype=float)
        d = d / np.linalg.norm(d)
        n = max(2, int(math.ceil(length_m / self.cfg.motion.linear_step_m)))
        q = np.asarray(q_start, dtype=float)
        path = [q.copy()]
        for k in range(1, n + 1):
            T = T0.copy()
            T[:3, 3] = T0[:3, 3] + d * (length_m * k / n)
            res = kin.ik(T, q, self.cfg.ik, self.rng)
            if not res.success:
                return MotionResult(False, f"linear segment: no IK {1000 * length_m * k / n:.0f} mm along",
                                    (), "linear", time.perf_counter() - t0)
            if float(np.max(np.abs(res.q_rad - q))) > LINEAR_MAX_JOINT_STEP_RAD:
                return MotionResult(False, "linear segment: joint jump (near a singularity)", (), "linear",
                                    time.perf_counter() - t0)
            q = res.q_rad
            path.append(q.copy())
        return MotionResult(True, "", tuple(tuple(float(v) for v in p) for p in path), "linear",
                            time.perf_counter() - t0)

    # ------------------------------------------------------------------ transit
    def transit(self, arm: Arm, q_start: np.ndarray, q_goal: np.ndarray,
                tilt_axis_tcp: np.ndarray | None = None, time_s: float | None = None) -> MotionResult:
        """Collision-free joint path from ``q_start`` to ``q_goal`` (tube upright when held).

        Args:
            arm: the moving arm.
            q_start, q_goal: (7,) [rad].
            tilt_axis_tcp: the held tube's axis in the TCP frame, or None without a tube.
            time_s: OMPL budget [s] (``motion.ompl_time_s`` by default).
        """
        t0 = time.perf_counter()
        qa = np.asarray(q_start, dtype=float)
        qb = np.asarray(q_goal, dtype=float)
        for q, what in ((qa, "start"), (qb, "goal")):
            with self.world.saved():
                why = self.state_ok(arm, q, tilt_axis_tcp)
            if why:
                return MotionResult(False, f"transit {what} invalid: {why}", (), "direct", time.perf_counter() - t0)
        direct = np.stack([qa, qb])
        if not self.check_path(arm, direct, tilt_axis_tcp):
            return MotionResult(True, "", _as_tuple(direct), "direct", time.perf_counter() - t0)
        ok, reason, path = self._ompl(arm, qa, qb, tilt_axis_tcp, time_s or self.cfg.motion.ompl_time_s)
        if not ok:
            return MotionResult(False, reason, (), "ompl", time.perf_counter() - t0)
        return MotionResult(True, "", _as_tuple(path), "ompl", time.perf_counter() - t0)

    def _ompl(self, arm: Arm, qa: np.ndarray, qb: np.ndarray, tilt_axis_tcp: np.ndarray | None,
              time_s: float) -> tuple[bool, str, np.ndarray]:
        import ompl.base as ob
        import ompl.geometric as og

        kin = self.kin[arm]
        m = self.cfg.motion
        space = ob.RealVectorStateSpace(7)
        bounds = ob.RealVectorBounds(7)
        for i in range(7):
            bounds.setLow(i, float(kin.lower_rad[i]))
            bounds.setHigh(i, float(kin.upper_rad[i]))
        space.setBounds(bounds)
        constrained = tilt_axis_tcp is not None
        if constrained:
            # A little inside the bound, so that the fine re-check of interpolated segments holds.
            constraint = TiltConstraint(kin, tilt_axis_tcp, 0.8 * m.max_tilt_rad)
            cspace = ob.ProjectedStateSpace(space, constraint)
            cspace.setDelta(m.check_step_rad * 2.0)
            si = ob.ConstrainedSpaceInformation(cspace)
            start, goal = cspace.allocState(), cspace.allocState()
            start.copy(qa)
            goal.copy(qb)
        else:
            cspace = space
            si = ob.SpaceInformation(space)
            start, goal = space.allocState(), space.allocState()
            for i in range(7):
                start[i] = float(qa[i])
                goal[i] = float(qb[i])
        world = self.world

        def valid(state) -> bool:
            q = np.fromiter((state[i] for i in range(7)), dtype=float, count=7)
            return not self.state_ok(arm, q, tilt_axis_tcp)

        ss = og.SimpleSetup(si)
        ss.setStateValidityChecker(valid)
        extent = float(np.linalg.norm(kin.upper_rad - kin.lower_rad))
        si.setStateValidityCheckingResolution(min(0.5, m.check_step_rad * 2.0 / extent))
        ss.setStartAndGoalStates(start, goal)
        planner = og.RRTConnect(si) if m.ompl_planner == "RRTConnect" else og.RRT(si)
        planner.setRange(m.ompl_range_rad)
        ss.setPlanner(planner)
        with world.saved():
            status = ss.solve(time_s)
            if status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION:
                return False, f"OMPL {m.ompl_planner}: {status.asString().lower()} within {time_s:.1f} s", np.empty((0, 7))
            if m.simplify_time_s > 0:
                ss.simplifySolution(m.simplify_time_s)
            path = ss.getSolutionPath()
            sparse = np.array([[path.getState(k)[i] for i in range(7)] for k in range(path.getStateCount())])
        sparse[0], sparse[-1] = qa, qb
        why = self.check_path(arm, sparse, tilt_axis_tcp)
        if not why:
            return True, "", sparse
        with world.saved():
            path.interpolate()
            dense = np.array([[path.getState(k)[i] for i in range(7)] for k in range(path.getStateCount())])
        dense[0], dense[-1] = qa, qb
        why = self.check_path(arm, dense, tilt_axis_tcp)
        if why:
            return False, f"OMPL path fails the fine re-check: {why}", np.empty((0, 7))
        return True, "", dense


def _as_tuple(path: Sequence[Sequence[float]]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in q) for q in path)
