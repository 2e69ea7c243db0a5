"""The combined task and motion planner with backward updates (seed Figure 1, Text S4-S5).

Hierarchy: the task planner proposes logical moves (TP: with the gripper's footprint,
:mod:`tube_planner_daemon.footprint_task`, else the simple filters,
:mod:`tube_planner_daemon.task`); for each, grasp reasoning finds common
grasps and their configuration pairs (GR); motion planning connects them (MP). Backward updates:

- a failed GR records the move in the weight map and re-plans the task from the present state
  (the state after the moves already planned);
- a failed MP tries the next configuration pair (and the other arm); when all fail it acts as a
  failed GR.

The effort is bounded (task-plan count and wall time), and every failure says why. The result is
a tuple of :class:`tube_common.plan.MovePlan` the executive runs step by step, plus the
exploration record (:mod:`tube_planner_daemon.exploration`).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tube_common.config import TubeType
from tube_common.errors import StateError
from tube_common.plan import Arm, GraspSpec, GripperStep, HoleRef, JointPathStep, MovePlan, Step, move_plan_to_dict
from tube_planner_daemon.exploration import ExplorationRecord
from tube_planner_daemon.footprint import FootprintFilter, GripperFootprint, footprint_for, packing_limit
from tube_planner_daemon.footprint_task import frozen_misplaced, plan_footprint_task
from tube_planner_daemon.grasp_reasoning import ConfigPair, GraspReasoning, grip_width_m, reason_grasps
from tube_planner_daemon.grasps import GraspCandidate, T_tube_tcp, load_grasp_table
from tube_planner_daemon.kinematics import ArmKinematics, load_arm_kinematics
from tube_planner_daemon.motion import ArmMotion
from tube_planner_daemon.planner_config import PlannerConfig, load_planner_config
from tube_planner_daemon.planning_world import CellConfig, PlanningWorld, RackPlacement, load_cell_config
from tube_planner_daemon.task import TaskMove, TaskPlanResult, TaskState, TaskStatus, WeightMap, is_legal, plan_task
from tube_planner_daemon.transforms import make_transform, rot_x

__all__ = ["ARM_POLICIES", "CombinedResult", "CombinedPlanner", "MoveOutcome"]

#: Values of ``arm_policy``.
ARM_POLICIES = ("both", "left", "right")

_AT_HOME_RAD = 1e-3
#: After a task plan with the footprint filter failed, plan this many moves without it before the next try.
_FOOTPRINT_RETRY_MOVES = 3


@dataclass(frozen=True)
class MoveOutcome:
    """What became of one logical move (internal to the loop, exposed for tests and markers).

    Attributes:
        plan: the solved move, or None.
        stage: weight-map stage of a failure (``pick``, ``place``, ``pair``), '' on success.
        reason: one line, why it failed.
        reasonings: grasp reasoning per arm tried.
        q_after: both arms' configurations after the move [rad].
        gr_time_s, mp_time_s: time spent in grasp reasoning and in motion planning [s].
    """

    plan: MovePlan | None
    stage: str
    reason: str
    reasonings: tuple[GraspReasoning, ...]
    q_after: Mapping[Arm, tuple[float, ...]]
    gr_time_s: float
    mp_time_s: float


@dataclass(frozen=True)
class CombinedResult:
    """Result of :meth:`CombinedPlanner.plan`.

    Attributes:
        status: ``solved``, ``infeasible`` (the task planner proved no sequence avoids the recorded
            failures), ``timeout``, ``invalid`` or ``failed`` (effort bound reached).
        reason: one line, empty when solved.
        moves: the solved moves, in execution order.
        remaining: logical moves of the last task plan not planned yet (incremental mode).
        final_state: the rack state after ``moves``.
        final_q: both arms' configurations after ``moves`` [rad].
        exploration: the record (plain-JSON form).
        weight_map: the weight map after planning (plain-JSON form).
        lower_bound: misplaced tubes at the start.
        expanded: task-planner expansions over all TPs.
        time_s: wall time [s].
        gr_times_s, mp_times_s: per GR / MP attempt [s].
        reasonings: every grasp reasoning run, with the logical move (for markers).
    """

    status: str
    reason: str
    moves: tuple[MovePlan, ...]
    remaining: tuple[TaskMove, ...]
    final_state: TaskState
    final_q: Mapping[Arm, tuple[float, ...]]
    exploration: Mapping[str, Any]
    weight_map: Mapping[str, Any]
    lower_bound: int
    expanded: int
    time_s: float
    gr_times_s: tuple[float, ...] = ()
    mp_times_s: tuple[float, ...] = ()
    reasonings: tuple[tuple[TaskMove, GraspReasoning], ...] = field(default=(), repr=False)

    @property
    def solved(self) -> bool:
        """True when status is ``solved``."""
        return self.status == "solved"

    def to_dict(self) -> dict[str, Any]:
        """The spec's plan format, every move extended with arm, grasp and steps, plus ``exploration``."""
        return {
            "status": self.status,
            "reason": self.reason,
            "moves": [move_plan_to_dict(m) for m in self.moves],
            "n_moves": len(self.moves),
            "lower_bound": self.lower_bound,
            "optimal": False,
            "expanded": self.expanded,
            "time_s": round(self.time_s, 4),
            "remaining": [m.to_dict() for m in self.remaining],
            "exploration": dict(self.exploration),
            "weight_map": dict(self.weight_map),
        }


def _move_text(move: TaskMove) -> str:
    return f"{move.tube_type}: {move.src} -> {move.dst}"


class CombinedPlanner:
    """The combined planner over one set of racks. Owns a planning world; call :meth:`close`.

    Args:
        racks: the racks in the world.
        tube_types: type character -> tube type.
        cell: the robot cell (``config/robot.yaml``) by default.
        cfg: the planner configuration (``config/planner.yaml``) by default.
    """

    def __init__(self, racks: Sequence[RackPlacement], tube_types: Mapping[str, TubeType],
                 cell: CellConfig | None = None, cfg: PlannerConfig | None = None) -> None:
        self.cell = cell or load_cell_config()
        self.cfg = cfg or load_planner_config()
        self.tube_types = dict(tube_types)
        self.grasps: dict[str, tuple[GraspCandidate, ...]] = {
            ch: load_grasp_table(t.name) for ch, t in self.tube_types.items()
        }
        self.world = PlanningWorld(self.cell, racks, self.cfg.motion.penetration_tolerance_m)
        self.kin: dict[Arm, ArmKinematics] = {
            arm: load_arm_kinematics(self.cell.urdf_path, arm, self.cell.lower_rad, self.cell.upper_rad) for arm in Arm
        }
        self.home = {arm: tuple(self.cell.home_rad[arm]) for arm in Arm}
        # The pick-up and place-down segments: long enough that the held tube's bottom clears the
        # tallest tube's cap (all stand on the hole floor) before the transit starts; a lift of just
        # the tallest height left the corner to the transit, and the executed corner grazed caps.
        m = self.cfg.motion
        tallest_m = max((t.height_m for t in self.tube_types.values()), default=0.0)
        self.linear_m = max(m.linear_length_m, tallest_m + m.lift_clearance_m)
        self.rng = np.random.default_rng(self.cfg.effort.seed)
        self.motion = ArmMotion(self.world, self.kin, self.cfg, seed=self.cfg.effort.seed)
        self.ready = {arm: self._ready_seed(arm, racks) for arm in Arm}
        # The gripper's footprint per rack (a cheap, exact test of the gripper against the
        # neighbouring tubes, applied to each logical move before grasp reasoning).
        self.footprints: dict[str, GripperFootprint] = {}
        if self.cfg.effort.footprint_filter:
            for r in racks:
                self.footprints[r.name] = footprint_for(self.cell.urdf_path, r.rack_type, self.tube_types, self.grasps,
                                                        self.world.tolerance_m)

    def close(self) -> None:
        """Release the planning world."""
        self.world.close()

    def __enter__(self) -> "CombinedPlanner":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _ready_seed(self, arm: Arm, racks: Sequence[RackPlacement]) -> tuple[float, ...]:
        """A configuration with the gripper pointing down above the racks: the IK seed for grasps."""
        if not racks:
            return self.home[arm]
        rack = racks[0]
        T = rack.T_world_rack @ make_transform(rot_x(math.pi), (0.0, 0.0, rack.rack_type.height_m + 0.06))
        side = 1.0 if arm is Arm.LEFT else -1.0
        T[1, 3] += side * 0.05
        best = None
        for k in range(8):
            seed = np.asarray(self.home[arm]) if k == 0 else self.rng.uniform(self.kin[arm].lower_rad, self.kin[arm].upper_rad)
            res = self.kin[arm].ik(T, seed, self.cfg.ik, self.rng)
            if res.success:
                self.world.set_arm(arm, res.q_rad)
                if not self.world.in_collision():
                    best = res.q_rad
                    break
        self.world.set_arm(arm, self.home[arm])
        return tuple(float(v) for v in best) if best is not None else self.home[arm]

    # ------------------------------------------------------------------ helpers
    def occupancy(self, state: TaskState) -> dict[HoleRef, TubeType]:
        """Tubes of a state as hole -> tube type."""
        out = {}
        for hole, ch in state.tubes():
            if ch not in self.tube_types:
                raise StateError(f"tube type {ch!r} at {hole} has no tube type name; known: {sorted(self.tube_types)}")
            out[hole] = self.tube_types[ch]
        return out

    def _arm_order(self, move: TaskMove, policy: str, q: Mapping[Arm, Sequence[float]] | None = None) -> list[Arm]:
        """Arms to try for a move: the policy's one; with ``both``, the arm that made the last move
        first when ``effort.keep_arm`` (a switch sends the other arm home first), else the arm on
        the source hole's side."""
        if policy == "left":
            return [Arm.LEFT]
        if policy == "right":
            return [Arm.RIGHT]
        if q is not None and self.cfg.effort.keep_arm:
            away = [a for a in Arm if not self._at_home(a, q[a])]
            if len(away) == 1:
                return [away[0], Arm.RIGHT if away[0] is Arm.LEFT else Arm.LEFT]
        y = float(self.world.hole_pose(move.src)[1, 3])
        return [Arm.LEFT, Arm.RIGHT] if y >= 0.0 else [Arm.RIGHT, Arm.LEFT]

    def _at_home(self, arm: Arm, q: Sequence[float]) -> bool:
        return float(np.max(np.abs(np.asarray(q) - np.asarray(self.home[arm])))) < _AT_HOME_RAD

    # ------------------------------------------------------------------ one move
    def plan_move(self, state: TaskState, move: TaskMove, q: Mapping[Arm, Sequence[float]],
                  arm_policy: str = "both") -> MoveOutcome:
        """Grasp reasoning and motion planning for one logical move from ``state``.

        Args:
            state: the rack state before the move.
            move: the logical move.
            q: both arms' present configurations [rad].
            arm_policy: ``both``, ``left`` or ``right``.
        """
        if arm_policy not in ARM_POLICIES:
            raise StateError(f"arm policy {arm_policy!r} is not one of {', '.join(ARM_POLICIES)}")
        tube = self.tube_types[move.tube_type]
        cands = self.grasps[move.tube_type]
        occ = self.occupancy(state)
        reasonings: list[GraspReasoning] = []
        reasons: list[str] = []
        stages: list[str] = []
        gr_time = mp_time = 0.0
        self.world.detach()
        for arm in self._arm_order(move, arm_policy, q):
            other = Arm.RIGHT if arm is Arm.LEFT else Arm.LEFT
            t0 = time.perf_counter()
            # The other arm goes home first when it is elsewhere (a "home" step).
            home_steps: list[Step] = []
            if not self._at_home(other, q[other]):
                self.world.set_tubes(occ)
                self.world.set_arm(arm, q[arm])
                self.world.set_gripper(other, self.world.width_m[other])
                res = self.motion.transit(other, np.asarray(q[other]), np.asarray(self.home[other]))
                if not res.ok:
                    mp_time += time.perf_counter() - t0
                    reasons.append(f"{other.value} arm cannot go home: {res.reason}")
                    stages.append("pair")
                    continue
                home_steps.append(JointPathStep("home", other, res.waypoints_rad))
            self.world.set_arm(other, self.home[other])
            self.world.set_arm(arm, q[arm])
            t1 = time.perf_counter()
            gr = reason_grasps(self.world, self.kin[arm], cands, tube, move.src, move.dst, occ,
                               self.ready[arm], self.cfg.ik, self.rng, self.cfg.motion.max_config_pairs,
                               prior=reasonings[-1] if reasonings else None)
            gr_time += time.perf_counter() - t1
            mp_time += t1 - t0
            reasonings.append(gr)
            if not gr.ok:
                reasons.append(f"{arm.value} arm: no common grasp ({gr.failure_stage} failed: "
                               f"pick {gr.pick.counts()}, place {gr.place.counts()})")
                stages.append(gr.failure_stage)
                continue
            for k, pair in enumerate(gr.pairs):
                t2 = time.perf_counter()
                plan, why, q_end, methods = self._motion_for_pair(arm, move, tube, cands, pair, q[arm], occ)
                mp_time += time.perf_counter() - t2
                if plan is not None:
                    steps = tuple(home_steps) + plan
                    q_after = {arm: q_end, other: self.home[other]}
                    info = {"tube_type_name": tube.name, "pick_grasp": pair.pick_id, "place_grasp": pair.place_id,
                            "pair_index": k, "gr_time_s": round(gr_time, 4), "mp_time_s": round(mp_time, 4),
                            "methods": methods}
                    mp = MovePlan(tube_type=move.tube_type, from_hole=move.src, to_hole=move.dst, arm=arm,
                                  grasp=cands[pair.pick_id].spec, steps=steps, info=info)
                    return MoveOutcome(mp, "", "", tuple(reasonings), q_after, gr_time, mp_time)
                reasons.append(f"{arm.value} arm pair {pair.pick_id}->{pair.place_id}: {why}")
            stages.append("pair")
        if stages and all(s == "pick" for s in stages):
            stage = "pick"
        elif stages and all(s == "place" for s in stages):
            stage = "place"
        else:
            stage = "pair"
        return MoveOutcome(None, stage, "; ".join(reasons) or "no arm allowed", tuple(reasonings),
                           {a: tuple(q[a]) for a in Arm}, gr_time, mp_time)

    def _motion_for_pair(self, arm: Arm, move: TaskMove, tube: TubeType, cands: Sequence[GraspCandidate],
                         pair: ConfigPair, q_arm: Sequence[float], occ: Mapping[HoleRef, TubeType]):
        """Every segment of one configuration pair, checked.

        Returns:
            (steps, '', q_end, methods) on success, (None, why, None, {}) on failure.
        """
        world, motion = self.world, self.motion
        g_pick = cands[pair.pick_id].spec
        g_place = cands[pair.place_id].spec
        axis_src = world.hole_pose(move.src)[:3, 2]
        axis_dst = world.hole_pose(move.dst)[:3, 2]
        up_pick = motion.linear(arm, np.asarray(pair.q_pick_rad), axis_src, self.linear_m)
        if not up_pick.ok:
            return None, f"pick-up: {up_pick.reason}", None, {}
        up_place = motion.linear(arm, np.asarray(pair.q_place_rad), axis_dst, self.linear_m)
        if not up_place.ok:
            return None, f"place-down: {up_place.reason}", None, {}
        up_pick_wp = np.asarray(up_pick.waypoints_rad)
        up_place_wp = np.asarray(up_place.waypoints_rad)
        occ_mid = dict(occ)
        occ_mid.pop(move.src)
        occ_after = dict(occ_mid)
        occ_after[move.dst] = tube
        T_tcp_tube = np.linalg.inv(T_tube_tcp(g_pick))
        tube_axis_tcp = T_tcp_tube[:3, 2].copy()
        try:
            # Empty-handed segments around the pick: fingers open, the tube still in its hole.
            world.detach()
            world.set_tubes(occ)
            world.set_gripper(arm, g_pick.width_m)
            why = motion.check_path(arm, up_pick_wp[::-1], None)
            if why:
                return None, f"descend_pick: {why}", None, {}
            # Tube in hand: fingers closed on it, the tube follows the TCP.
            world.set_tubes(occ_mid)
            world.set_gripper(arm, grip_width_m(tube))
            world.attach(arm, tube, T_tcp_tube)
            why = motion.check_path(arm, up_pick_wp, tube_axis_tcp)
            if why:
                return None, f"lift: {why}", None, {}
            why = motion.check_path(arm, up_place_wp[::-1], tube_axis_tcp)
            if why:
                return None, f"descend_place: {why}", None, {}
            transit = motion.transit(arm, up_pick_wp[-1], up_place_wp[-1], tube_axis_tcp)
            if not transit.ok:
                return None, f"transit: {transit.reason}", None, {}
            # Released: the tube stands in its new hole, the fingers open.
            world.detach()
            world.set_tubes(occ_after)
            world.set_gripper(arm, g_place.width_m)
            why = motion.check_path(arm, up_place_wp, None)
            if why:
                return None, f"retreat: {why}", None, {}
            # Approach from where the arm is, empty-handed, fingers open, tube in its source hole.
            world.set_tubes(occ)
            world.set_gripper(arm, g_pick.width_m)
            approach = motion.transit(arm, np.asarray(q_arm), up_pick_wp[-1], None)
            if not approach.ok:
                return None, f"approach: {approach.reason}", None, {}
        finally:
            world.detach()
        tup = lambda wp: tuple(tuple(float(v) for v in q) for q in wp)  # noqa: E731
        steps: tuple[Step, ...] = (
            GripperStep("open", arm, "open", g_pick.width_m),
            JointPathStep("approach", arm, approach.waypoints_rad),
            JointPathStep("descend_pick", arm, tup(up_pick_wp[::-1]), linear=True),
            GripperStep("grip", arm, "grip", grip_width_m(tube), self.cfg.grasps.grip_force_n, expect_object=True),
            JointPathStep("lift", arm, tup(up_pick_wp), linear=True),
            JointPathStep("transit", arm, transit.waypoints_rad),
            JointPathStep("descend_place", arm, tup(up_place_wp[::-1]), linear=True),
            GripperStep("release", arm, "open", g_place.width_m),
            JointPathStep("retreat", arm, tup(up_place_wp), linear=True),
        )
        methods = {"approach": approach.method, "transit": transit.method}
        return steps, "", tuple(float(v) for v in up_place_wp[-1]), methods

    def home_step(self, arm: Arm, q_arm: Sequence[float], q_other: Sequence[float],
                  state: TaskState) -> tuple[JointPathStep | None, str]:
        """A ``home`` step for ``arm`` from ``q_arm`` (the other arm at ``q_other``), or (None, why)."""
        other = Arm.RIGHT if arm is Arm.LEFT else Arm.LEFT
        self.world.detach()
        self.world.set_tubes(self.occupancy(state))
        self.world.set_arm(other, q_other)
        res = self.motion.transit(arm, np.asarray(q_arm), np.asarray(self.home[arm]))
        if not res.ok:
            return None, res.reason
        return JointPathStep("home", arm, res.waypoints_rad), ""

    @staticmethod
    def _footprint_failure(filt: FootprintFilter, state: TaskState, move: TaskMove) -> tuple[str, str] | None:
        """(stage, reason) when the gripper's footprint rules the move out, else None."""
        lay = state.layout
        s, d = lay.index(move.src), lay.index(move.dst)
        cells = state.cells
        if not filt.pick_ok(cells, s):
            names = ", ".join(str(lay.holes[j]) for j in filt.blockers(cells, s)[:3])
            return "pick", f"footprint: every grasp at the pick is blocked by neighbours ({names})"
        if filt.move_ok(cells, s, d):
            return None
        after = bytearray(cells)
        after[s] = ord(".")
        if filt.free(bytes(after), d, cells[s]) == 0:
            return "place", "footprint: every grasp at the place is blocked by neighbours"
        return "pair", "footprint: no grasp ring is free at both the pick and the place"

    # ------------------------------------------------------------------ clearing moves
    _TUBE_AT = re.compile(r"tube at ([a-z0-9_]+)\[(\d+),(\d+)\]")

    def _blockers(self, out: MoveOutcome, move: TaskMove) -> list[HoleRef]:
        """Holes of the tubes the gripper hit at the pick, most frequent first."""
        counts: dict[HoleRef, int] = {}
        for gr in out.reasonings:
            for c in gr.pick.contacts:
                for rack, r, col in self._TUBE_AT.findall(c):
                    h = HoleRef(rack, int(r), int(col))
                    if h != move.src:
                        counts[h] = counts.get(h, 0) + 1
        return sorted(counts, key=lambda h: (-counts[h], h))

    def clearing_move(self, state: TaskState, out: MoveOutcome | None, move: TaskMove, q: Mapping[Arm, Sequence[float]],
                      arm_policy: str, max_tries: int = 4, *, filt: FootprintFilter | None = None
                      ) -> tuple[TaskMove, MoveOutcome] | None:
        """After a failed pick, move one of the tubes that blocked the gripper out of the way.

        The task planner's weight map keys failures by the 3x3 pattern around a hole, but the
        gripper's body reaches further (it hits taller tubes two holes away). A blocking tube is
        moved, with grasp reasoning and motion planning as usual, to an empty hole that admits it
        (its goal region first, the farthest from the blocked tube otherwise); the task is then
        re-planned from the new state. Returns (logical move, outcome) or None.

        With a footprint filter, the blockers are the neighbours the footprint names (``out`` may
        be None), and a clearing move must pass the footprint test and leave the blocked tube
        with one more free grasp at least.
        """
        lay = state.layout
        src_xy = self.world.hole_pose(move.src)[:2, 3]
        tries = 0
        s = lay.index(move.src)
        if filt is not None:
            blockers = [lay.holes[j] for j in filt.blockers(state.cells, s)]
            before = bin(max(filt.free(state.cells, s, state.cells[s]), 0)).count("1")
        else:
            blockers = self._blockers(out, move) if out is not None else []
        for blocker in blockers[:3]:
            ch = state.tube_at(blocker)
            if ch is None:
                continue
            empties = [h for h in lay.holes if h is not None and state.tube_at(h) is None]
            def key(h: HoleRef) -> tuple:
                i = lay.index(h)
                far = float(np.linalg.norm(self.world.hole_pose(h)[:2, 3] - src_xy))
                return (not lay.admits(i, ch), -far)
            for dst in sorted(empties, key=key):
                cand = TaskMove(ch, blocker, dst)
                if float(np.linalg.norm(self.world.hole_pose(dst)[:2, 3] - src_xy)) < 0.045:
                    continue
                if filt is None and not is_legal(state, cand):
                    continue  # without the footprint, the simple filters at least
                if filt is not None:
                    b, d = lay.index(blocker), lay.index(dst)
                    if not filt.move_ok(state.cells, b, d):
                        continue
                    after = state.apply(cand).cells
                    if bin(max(filt.free(after, s, after[s]), 0)).count("1") <= before:
                        continue
                tries += 1
                res = self.plan_move(state, cand, q, arm_policy)
                if res.plan is not None:
                    return cand, res
                if tries >= max_tries:
                    return None
        return None

    def redirected_move(self, state: TaskState, move: TaskMove, q: Mapping[Arm, Sequence[float]], arm_policy: str,
                        filt: FootprintFilter, max_tries: int = 3) -> tuple[TaskMove, MoveOutcome] | None:
        """After the footprint ruled out a move's place, the same tube to another hole that it allows.

        Holes that admit the tube come first, then those where the placed tube keeps the most
        grasps free and blocks the fewest picks of the other misplaced tubes. Each candidate is
        planned (grasp reasoning, motion planning) as usual. Returns (logical move, outcome) or None.
        """
        lay = state.layout
        cells = state.cells
        s = lay.index(move.src)
        k = cells[s]
        scored = []
        for d, hole in enumerate(lay.holes):
            if hole is None or cells[d] != ord(".") or d == s or hole == move.dst:
                continue
            cand = TaskMove(move.tube_type, move.src, hole)
            if not filt.move_ok(cells, s, d):
                continue
            after = state.apply(cand).cells
            newly_blocked = 0
            for j in filt.neighbours(d):
                b = after[j]
                if b != ord(".") and not lay.admits(j, chr(b)) and filt.pick_ok(cells, j) and not filt.pick_ok(after, j):
                    newly_blocked += 1
            scored.append((not lay.admits(d, move.tube_type), newly_blocked,
                           -bin(max(filt.free(after, d, k), 0)).count("1"), d, cand))
        for *_, cand in sorted(scored)[:max_tries]:
            res = self.plan_move(state, cand, q, arm_policy)
            if res.plan is not None:
                return cand, res
        return None

    # ------------------------------------------------------------------ the loop
    def plan(
        self,
        state: TaskState,
        q_start: Mapping[Arm, Sequence[float]] | None = None,
        *,
        weight_map: WeightMap | None = None,
        arm_policy: str = "both",
        max_moves: int | None = None,
        go_home: bool = True,
        on_move: Callable[[MovePlan], None] | None = None,
        task_plan: Sequence[TaskMove] | None = None,
    ) -> CombinedResult:
        """Plan the whole arrangement (or its first ``max_moves`` moves) from ``state``.

        Args:
            state: the present rack state (with goals).
            q_start: both arms' present configurations [rad] (home by default).
            weight_map: recorded failures to start from; it is updated in place.
            arm_policy: ``both``, ``left`` or ``right``.
            max_moves: incremental mode: stop after this many solved moves.
            go_home: when all moves are planned, end with the arms at home.
            on_move: called with each solved move as soon as it is planned.
            task_plan: a task plan to go on with instead of searching afresh (the ``remaining``
                moves of an incremental result, now that its moves have run); used only if it
                solves ``state``, every move legal in turn (the gripper's footprint, else the
                simple filters) and allowed by the weight map; otherwise the task search runs.

        Returns:
            The result; expected failures are values with a one-line reason.
        """
        if arm_policy not in ARM_POLICIES:
            raise StateError(f"arm policy {arm_policy!r} is not one of {', '.join(ARM_POLICIES)}")
        t0 = time.perf_counter()
        eff = self.cfg.effort
        # Same request, same grasp reasoning: the IK restarts are re-seeded per call.
        self.rng = np.random.default_rng(eff.seed)
        self.motion.rng = np.random.default_rng(eff.seed + 1)
        wm = weight_map if weight_map is not None else WeightMap()
        record = ExplorationRecord()
        q = {arm: tuple(float(v) for v in (q_start or self.home)[arm]) for arm in Arm}
        moves: list[MovePlan] = []
        reasonings: list[tuple[TaskMove, GraspReasoning]] = []
        gr_times: list[float] = []
        mp_times: list[float] = []
        expanded = 0
        lower_bound = state.misplaced()
        last_failure = ""
        remaining: tuple[TaskMove, ...] = ()
        failed: dict[tuple[TaskState, TaskMove], int] = {}

        filt = FootprintFilter(state.layout, self.footprints) if self.footprints else None
        next_footprint_tp = 0
        # the records the task planner sees: ``wm`` (grasp-reasoning and motion-planning failures,
        # kept) plus the footprint failures found in the present state (dropped after each move)
        local, local_state = wm.copy(), state

        def take_clearing(j: int, move: TaskMove, cmove: TaskMove, cout: MoveOutcome, key: str = "clearing_for"):
            """Record and keep a clearing (or redirected) move; returns the new (state, q)."""
            reasonings.extend((cmove, r) for r in cout.reasonings)
            gr_times.append(cout.gr_time_s)
            mp_times.append(cout.mp_time_s)
            record.step("GR", j + 1, "success", cout.gr_time_s, _move_text(cmove),
                        arms=[r.summary() for r in cout.reasonings], **{key: _move_text(move)})
            record.step("MP", j + 1, "success", cout.mp_time_s, _move_text(cmove),
                        arm=cout.plan.arm.value, reason="", **{key: _move_text(move)})
            info = dict(cout.plan.info)
            info["exploration"] = [f"GR{record.n_task_plans}.{j + 1}", f"MP{record.n_task_plans}.{j + 1}"]
            info[key] = _move_text(move)
            plan = replace(cout.plan, info=info)
            moves.append(plan)
            if on_move is not None:
                on_move(plan)
            return state.apply(cmove), {a: tuple(cout.q_after[a]) for a in Arm}

        def result(status: str, reason: str) -> CombinedResult:
            return CombinedResult(status, reason, tuple(moves), remaining, state, dict(q), record.to_dict(),
                                  wm.to_dict(), lower_bound, expanded, time.perf_counter() - t0,
                                  tuple(gr_times), tuple(mp_times), tuple(reasonings))

        if filt is not None:
            frozen = frozen_misplaced(filt, state)
            if frozen:
                names = ", ".join(str(state.layout.holes[i]) for i in frozen)
                return result("infeasible",
                              f"the gripper can never pick the tubes at {names}: each has every grasp blocked by "
                              f"the others, so none can be picked first, and a misplaced one is among them")
            limit = packing_limit(filt, state)
            if limit is not None:
                ch, n, holes, most = limit
                name = self.tube_types[ch].name if ch in self.tube_types else ch
                return result("infeasible",
                              f"the gripper cannot arrange {n} tubes of type {ch} ({name}) in the {holes} holes its "
                              f"goal admits: at most {most} can be put in, any further one would stand between "
                              f"neighbours that block every grasp")
        while True:
            elapsed = time.perf_counter() - t0
            if elapsed > eff.total_timeout_s:
                return result("timeout", f"combined planning exceeded {eff.total_timeout_s:.0f} s"
                              + (f"; last failure: {last_failure}" if last_failure else ""))
            if record.n_task_plans >= eff.max_task_plans:
                return result("failed", f"gave up after {eff.max_task_plans} task plans; last failure: {last_failure}")
            if local_state != state:
                # a move was planned since: footprint records of the last state no longer apply
                local, local_state = wm.copy(), state
            tp = None
            if task_plan is not None and not moves and record.n_task_plans == 0:
                tp = _continued_plan(state, tuple(task_plan), local, filt)
                task_plan = None
                if tp is not None:
                    record.task_plan(tp.status.value, 0.0, n_moves=tp.n_moves, expanded=0,
                                     reason="the rest of the previous (incremental) plan", weight_map_records=len(local))
            if tp is None and self.footprints and len(moves) >= next_footprint_tp:
                # First the task search built around the gripper's footprint (footprint_task.py); the
                # simple-filter task planner when that fails (and the footprint search again only once
                # a few more moves are planned: a smaller problem).
                next_footprint_tp = len(moves) + _FOOTPRINT_RETRY_MOVES
                tp = plan_footprint_task(state, filt, weight_map=local,
                                         timeout_s=min(eff.footprint_task_timeout_s,
                                                       max(0.05, eff.total_timeout_s - elapsed)))
                expanded += tp.expanded
                record.task_plan(tp.status.value, tp.time_s, n_moves=tp.n_moves, expanded=tp.expanded,
                                 reason=tp.reason, weight_map_records=len(local), footprint=True)
                if not tp.solved:
                    tp = None
                    elapsed = time.perf_counter() - t0
            if tp is None:
                tp = plan_task(state, weight_map=local,
                               timeout_s=min(eff.task_timeout_s, max(0.05, eff.total_timeout_s - elapsed)))
                expanded += tp.expanded
                record.task_plan(tp.status.value, tp.time_s, n_moves=tp.n_moves, expanded=tp.expanded,
                                 reason=tp.reason, weight_map_records=len(local))
            if not tp.solved:
                why = tp.reason or tp.status.value
                if last_failure:
                    why += f" (after {len(local)} recorded failures; last: {last_failure})"
                return result(tp.status.value, why)
            if tp.n_moves == 0:
                break
            replan = False
            for j, move in enumerate(tp.moves):
                if max_moves is not None and len(moves) >= max_moves:
                    remaining = tp.moves[j:]
                    return result("solved", f"incremental: {len(moves)} move(s) planned, {len(remaining)} left")
                if time.perf_counter() - t0 > eff.total_timeout_s:
                    return result("timeout", f"combined planning exceeded {eff.total_timeout_s:.0f} s")
                if (state, move) in failed:
                    # The task planner proposed a move that already failed in this very state (its
                    # record did not keep it out): widen the record instead of trying it again.
                    n = failed[(state, move)]
                    failed[(state, move)] = n + 1
                    stage = "place" if n == 1 else "pick"
                    try:
                        wm.record_move_failure(state, move, stage)
                        local.record_move_failure(state, move, stage)
                    except StateError:
                        pass
                    why = f"already failed in this state; record widened to {stage}"
                    record.step("GR", j, "failed", 0.0, _move_text(move), arms=[], reason=why)
                    last_failure = f"{_move_text(move)}: {why}"
                    replan = True
                    break
                if filt is not None:
                    blocked = self._footprint_failure(filt, state, move)
                    if blocked:
                        stage, why = blocked
                        # Only for this state: the footprint decides exactly and cheaply in any
                        # other, where a 3x3-pattern record would over- or under-generalise.
                        local.record_move_failure(state, move, stage)
                        failed[(state, move)] = 1
                        record.step("GR", j, "failed", 0.0, _move_text(move), arms=[], reason=why, stage=stage)
                        last_failure = f"{_move_text(move)}: {why}"
                        replan = True
                        if eff.clearing_moves:
                            if stage == "pick":
                                extra = self.clearing_move(state, None, move, q, arm_policy, filt=filt)
                            else:
                                extra = self.redirected_move(state, move, q, arm_policy, filt)
                            if extra is not None:
                                state, q = take_clearing(j, move, *extra, key="clearing_for" if stage == "pick"
                                                         else "redirected_from")
                                if max_moves is not None and len(moves) >= max_moves:
                                    return result("solved", f"incremental: {len(moves)} move(s) planned (a {stage} repair)")
                        break
                out = self.plan_move(state, move, q, arm_policy)
                reasonings.extend((move, r) for r in out.reasonings)
                gr_times.append(out.gr_time_s)
                gr_ok = any(r.ok for r in out.reasonings)
                record.step("GR", j, "success" if gr_ok else "failed", out.gr_time_s, _move_text(move),
                            arms=[r.summary() for r in out.reasonings])
                if gr_ok:
                    mp_times.append(out.mp_time_s)
                    record.step("MP", j, "success" if out.plan is not None else "failed", out.mp_time_s,
                                _move_text(move), arm=out.plan.arm.value if out.plan else "",
                                reason=out.reason)
                if out.plan is None:
                    wm.record_move_failure(state, move, out.stage)
                    local.record_move_failure(state, move, out.stage)
                    failed[(state, move)] = 1
                    last_failure = f"{_move_text(move)}: {out.reason}"
                    replan = True
                    if out.stage == "pick" and eff.clearing_moves:
                        cleared = self.clearing_move(state, out, move, q, arm_policy, filt=filt)
                        if cleared is None and filt is not None:
                            cleared = self.clearing_move(state, out, move, q, arm_policy)
                        if cleared is not None:
                            state, q = take_clearing(j, move, *cleared)
                            if max_moves is not None and len(moves) >= max_moves:
                                return result("solved", f"incremental: {len(moves)} move(s) planned (a clearing move)")
                    break
                info = dict(out.plan.info)
                info["exploration"] = [f"GR{record.n_task_plans}.{j}", f"MP{record.n_task_plans}.{j}"]
                plan = replace(out.plan, info=info)
                moves.append(plan)
                if on_move is not None:
                    on_move(plan)
                state = state.apply(move)
                q = {a: tuple(out.q_after[a]) for a in Arm}
            if not replan:
                break
        if go_home and moves:
            extra: list[Step] = []
            for arm in Arm:
                if not self._at_home(arm, q[arm]):
                    other = Arm.RIGHT if arm is Arm.LEFT else Arm.LEFT
                    step, why = self.home_step(arm, q[arm], q[other], state)
                    if step is None:
                        return result("failed", f"all moves planned but the {arm.value} arm cannot go home: {why}")
                    extra.append(step)
                    q[arm] = self.home[arm]
            if extra:
                moves[-1] = replace(moves[-1], steps=moves[-1].steps + tuple(extra))
        return result("solved", "")


def _continued_plan(state: TaskState, moves: tuple[TaskMove, ...], wm: WeightMap,
                    filt: FootprintFilter | None) -> TaskPlanResult | None:
    """``moves`` as a task plan from ``state`` if each is legal in turn (under the gripper's
    footprint when there is one, which is what made the plan, else the simple filters) and allowed
    by ``wm``, and they end solved; else None."""
    here = state
    lay = state.layout
    for m in moves:
        try:
            s, d = lay.index(m.src), lay.index(m.dst)
            if here.cells[s] != ord(m.tube_type) or here.cells[d] != ord("."):
                return None
            legal = filt.move_ok(here.cells, s, d) if filt is not None else is_legal(here, m)
            if not legal or not wm.allows(here, m):
                return None
        except StateError:
            return None
        here = here.apply(m)
    if not here.is_solved():
        return None
    return TaskPlanResult(TaskStatus.SOLVED, "", moves, len(moves), state.misplaced(), False, 0, 0.0)
