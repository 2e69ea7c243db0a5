"""Grasp reasoning for one logical move (seed: "geometric reasoning"; Figure S4's bouquets).

For a tube moved from one hole to another, every candidate grasp of its type is checked at the
pick pose and at the place pose: IK-feasible for the arm within its limits, then the whole robot
(gripper and fingers open to the grasp's width included) free of the racks, the other tubes and
the table. Each candidate gets an outcome: ``collided`` (pink), ``ik_infeasible`` (orange) or
``feasible`` (green). Common grasps are pairs of feasible candidates of the same ring (same
height and tilt; the tube may turn about its axis between pick and place); they become the
candidate *configuration pairs* that motion planning tries, best first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from enum import Enum
from typing import Any, Mapping, Sequence

import numpy as np

from tube_common.config import TubeType
from tube_common.plan import Arm, HoleRef
from tube_planner_daemon.grasps import GraspCandidate, T_tube_tcp
from tube_planner_daemon.kinematics import ArmKinematics
from tube_planner_daemon.planner_config import IKConfig
from tube_planner_daemon.planning_world import PlanningWorld

__all__ = ["Outcome", "PoseCheck", "ConfigPair", "GraspReasoning", "check_pose", "grip_width_m", "gripper_collisions", "reason_grasps"]


class Outcome(str, Enum):
    """What became of one candidate grasp at one pose."""

    COLLIDED = "collided"
    IK_INFEASIBLE = "ik_infeasible"
    FEASIBLE = "feasible"


@dataclass(frozen=True)
class PoseCheck:
    """All candidates of one tube type checked at one tube pose.

    Attributes:
        hole: where the tube stands.
        outcomes: per candidate, in table order.
        q_rad: per candidate, the IK solution (7 values) or None where IK failed.
        contacts: per candidate, the first contact found ('' when none or not checked).
    """

    hole: HoleRef
    outcomes: tuple[Outcome, ...]
    q_rad: tuple[tuple[float, ...] | None, ...]
    contacts: tuple[str, ...]

    def counts(self) -> dict[str, int]:
        """Number of candidates per outcome."""
        out = {o.value: 0 for o in Outcome}
        for o in self.outcomes:
            out[o.value] += 1
        return out

    def feasible_ids(self) -> list[int]:
        """Indices of the feasible candidates."""
        return [i for i, o in enumerate(self.outcomes) if o is Outcome.FEASIBLE]


@dataclass(frozen=True)
class ConfigPair:
    """A common grasp solved at both ends: the configurations motion planning connects.

    Attributes:
        pick_id, place_id: candidate indices at pick and at place (same ring).
        q_pick_rad, q_place_rad: arm configurations holding the tube in the holes [rad].
        cost_rad: joint-space distance between them [rad] (pairs are tried cheapest first).
    """

    pick_id: int
    place_id: int
    q_pick_rad: tuple[float, ...]
    q_place_rad: tuple[float, ...]
    cost_rad: float


@dataclass(frozen=True)
class GraspReasoning:
    """Result of grasp reasoning for one move and one arm.

    Attributes:
        arm: the arm reasoned for.
        tube_type: the tube type's name.
        pick, place: the candidate checks at both ends.
        pairs: common grasps as configuration pairs, best first (empty: reasoning failed).
        time_s: wall time [s].
        n_common: number of common (pick, place) grasp pairs before the cut to ``max_pairs``.
    """

    arm: Arm
    tube_type: str
    pick: PoseCheck
    place: PoseCheck
    pairs: tuple[ConfigPair, ...]
    time_s: float
    n_common: int = 0

    @property
    def ok(self) -> bool:
        """True when at least one common grasp exists."""
        return bool(self.pairs)

    @property
    def failure_stage(self) -> str:
        """``pick`` (nothing feasible at pick), ``place`` (nothing at place), ``pair`` (no common one) or ''."""
        if self.pairs:
            return ""
        if not self.pick.feasible_ids():
            return "pick"
        if not self.place.feasible_ids():
            return "place"
        return "pair"

    def summary(self) -> dict[str, Any]:
        """Plain-JSON summary for the exploration record."""
        return {
            "arm": self.arm.value,
            "pick": self.pick.counts(),
            "place": self.place.counts(),
            "common": self.n_common,
            "pairs_kept": len(self.pairs),
            "failure": self.failure_stage,
            "time_s": round(self.time_s, 4),
        }


def check_pose(
    world: PlanningWorld,
    kin: ArmKinematics,
    candidates: Sequence[GraspCandidate],
    hole: HoleRef,
    occupancy: Mapping[HoleRef, TubeType],
    seeds_rad: np.ndarray,
    ik_cfg: IKConfig,
    rng: np.random.Generator,
    known_collided: Mapping[int, str] | None = None,
) -> PoseCheck:
    """Check every candidate grasp of a tube standing in ``hole``.

    Args:
        world: the planning world; its tubes are set to ``occupancy`` (which holds the tube itself).
        kin: the arm's kinematics.
        candidates: the tube type's grasps.
        hole: where the tube stands.
        occupancy: every tube in the world at this moment (hole -> type).
        seeds_rad: (7,) or (N, 7) preferred configurations [rad].
        ik_cfg: IK settings.
        rng: seeded generator for IK restarts.
        known_collided: candidates whose *gripper* already collides with the environment at this
            pose (found for the other arm: the grippers are identical, so the outcome carries
            over), with that contact; they are not solved again.
    """
    arm = kin.arm
    known = dict(known_collided or {})
    world.set_tubes(occupancy)
    T_world_tube = world.hole_pose(hole)
    targets = np.stack([T_world_tube @ T_tube_tcp(c.spec) for c in candidates])
    seeds = np.asarray(seeds_rad, dtype=float)
    if seeds.ndim == 1:
        seeds = _yaw_seeds(kin, candidates, targets, seeds, ik_cfg, rng)
    results = kin.ik_batch(targets, seeds, ik_cfg, rng)
    outcomes: list[Outcome] = []
    qs: list[tuple[float, ...] | None] = []
    contacts: list[str] = []
    with world.saved():
        for i, (cand, res) in enumerate(zip(candidates, results)):
            if i in known:
                outcomes.append(Outcome.COLLIDED)
                qs.append(tuple(float(v) for v in res.q_rad) if res.success else None)
                contacts.append(known[i])
                continue
            if not res.success:
                outcomes.append(Outcome.IK_INFEASIBLE)
                qs.append(None)
                contacts.append("")
                continue
            world.set_arm(arm, res.q_rad)
            world.set_gripper(arm, cand.spec.width_m)
            hit = world.contacts()
            outcomes.append(Outcome.COLLIDED if hit else Outcome.FEASIBLE)
            qs.append(tuple(float(v) for v in res.q_rad))
            contacts.append(str(hit[0]) if hit else "")
        # Closed on the tube (the tube itself in the hand, out of the world): the finger pads'
        # corners sweep towards the neighbours while closing.
        tube = occupancy.get(hole)
        if tube is not None:
            world.set_tubes({h: t for h, t in occupancy.items() if h != hole})
            for i, o in enumerate(outcomes):
                if o is not Outcome.FEASIBLE:
                    continue
                world.set_arm(arm, np.asarray(qs[i]))
                world.set_gripper(arm, grip_width_m(tube))
                hit = world.contacts()
                if hit:
                    outcomes[i] = Outcome.COLLIDED
                    contacts[i] = f"closed: {hit[0]}"
            world.set_tubes(occupancy)
    return PoseCheck(hole=hole, outcomes=tuple(outcomes), q_rad=tuple(qs), contacts=tuple(contacts))


_ENV_PREFIXES = ("tube", "rack", "table")


def grip_width_m(tube: TubeType) -> float:
    """Width the fingers close to on a tube [m] (the wider of body and cap)."""
    return max(tube.diameter_m, tube.cap_diameter_m)


def gripper_collisions(check: PoseCheck) -> dict[int, str]:
    """Candidates of a pose check whose contact is between a gripper link and the environment."""
    out = {}
    for i, (o, c) in enumerate(zip(check.outcomes, check.contacts)):
        if o is not Outcome.COLLIDED or not c:
            continue
        a, _, rest = c.removeprefix("closed: ").partition(" <-> ")
        b = rest.rsplit(" (", 1)[0]
        if (a.startswith("gripper_") and b.startswith(_ENV_PREFIXES)) or (b.startswith("gripper_") and a.startswith(_ENV_PREFIXES)):
            out[i] = c
    return out


def _yaw_seeds(kin: ArmKinematics, candidates: Sequence[GraspCandidate], targets: np.ndarray, seed: np.ndarray,
               ik_cfg: IKConfig, rng: np.random.Generator) -> np.ndarray:
    """IK seeds per candidate: one solve per ring, then the flange joint turned by the yaw.

    A grasp's yaw about the (vertical) tube axis is a turn of the TCP about its own z axis, which
    is the last joint's axis: ``q7 = q7(ring's first candidate) - (yaw - its yaw)``.
    """
    first: dict[int, int] = {}
    for i, c in enumerate(candidates):
        first.setdefault(c.ring, i)
    idx = list(first.values())
    base = kin.ik_batch(targets[idx], seed, ik_cfg, rng)
    solved = {candidates[i].ring: (candidates[i].spec.yaw_rad, r.q_rad) for i, r in zip(idx, base) if r.success}
    out = np.broadcast_to(seed, (len(candidates), 7)).copy()
    lo, hi = kin.lower_rad[6], kin.upper_rad[6]
    for i, c in enumerate(candidates):
        if c.ring not in solved:
            continue
        yaw0, q0 = solved[c.ring]
        q = q0.copy()
        v = q0[6] - (c.spec.yaw_rad - yaw0)
        # Of v and v +- 2 pi, the one inside the limits nearest the ring's solution.
        options = [w for w in (v, v - 2 * np.pi, v + 2 * np.pi) if lo <= w <= hi]
        q[6] = min(options, key=lambda w: abs(w - q0[6])) if options else float(np.clip(v, lo, hi))
        out[i] = q
    return out


def reason_grasps(
    world: PlanningWorld,
    kin: ArmKinematics,
    candidates: Sequence[GraspCandidate],
    tube: TubeType,
    src: HoleRef,
    dst: HoleRef,
    occupancy_before: Mapping[HoleRef, TubeType],
    seed_rad: Sequence[float],
    ik_cfg: IKConfig,
    rng: np.random.Generator,
    max_pairs: int,
    prior: "GraspReasoning | None" = None,
) -> GraspReasoning:
    """Grasp reasoning for moving a tube from ``src`` to ``dst`` with one arm.

    Args:
        world: the planning world (the other arm is taken where it stands).
        kin: the arm's kinematics.
        candidates: the tube type's candidate grasps.
        tube: the tube type.
        src, dst: pick and place holes.
        occupancy_before: tubes before the move (holds ``src``, not ``dst``).
        seed_rad: preferred configuration for the pick [rad].
        ik_cfg: IK settings.
        rng: seeded generator.
        max_pairs: at most this many configuration pairs are returned.
        prior: the other arm's reasoning for the same move; its gripper-only collisions carry over.
    """
    t0 = time.perf_counter()
    after = dict(occupancy_before)
    after.pop(src, None)
    after[dst] = tube
    pick = check_pose(world, kin, candidates, src, occupancy_before, np.asarray(seed_rad, dtype=float), ik_cfg, rng,
                      gripper_collisions(prior.pick) if prior is not None else None)
    if not pick.feasible_ids():
        # Nothing to carry: the place pose is not examined (its outcomes stay unknown).
        place = PoseCheck(hole=dst, outcomes=(), q_rad=(), contacts=())
        world.set_tubes(occupancy_before)
        return GraspReasoning(arm=kin.arm, tube_type=tube.name, pick=pick, place=place, pairs=(),
                              time_s=time.perf_counter() - t0, n_common=0)
    # Place seeds: the pick solution of the same candidate keeps the wrist where it was.
    seeds = np.array([q if q is not None else tuple(seed_rad) for q in pick.q_rad], dtype=float)
    place = check_pose(world, kin, candidates, dst, after, seeds, ik_cfg, rng,
                       gripper_collisions(prior.place) if prior is not None else None)
    world.set_tubes(occupancy_before)
    pairs: list[ConfigPair] = []
    place_ok = place.feasible_ids()
    for i in pick.feasible_ids():
        qa = np.asarray(pick.q_rad[i])
        for j in place_ok:
            if candidates[j].ring != candidates[i].ring:
                continue
            qb = np.asarray(place.q_rad[j])
            cost = float(np.linalg.norm(qb - qa))
            pairs.append(ConfigPair(i, j, pick.q_rad[i], place.q_rad[j], cost))  # type: ignore[arg-type]
    pairs.sort(key=lambda p: (p.cost_rad, p.pick_id, p.place_id))
    # Diversity: at most one pair per pick candidate among the first ones tried.
    chosen: list[ConfigPair] = []
    used: set[int] = set()
    for p in pairs:
        if p.pick_id not in used:
            chosen.append(p)
            used.add(p.pick_id)
        if len(chosen) >= max_pairs:
            break
    return GraspReasoning(arm=kin.arm, tube_type=tube.name, pick=pick, place=place, pairs=tuple(chosen),
                          time_s=time.perf_counter() - t0, n_common=len(pairs))
