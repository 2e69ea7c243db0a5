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

__all__ = ["Outcome", "PoseCheck", "ConfigPair", "GraspReasoning", "check_pose", "reason_grasps"]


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
    """
    arm = kin.arm
    world.set_tubes(occupancy)
    T_world_tube = world.hole_pose(hole)
    targets = np.stack([T_world_tube @ T_tube_tcp(c.spec) for c in candidates])
    results = kin.ik_batch(targets, seeds_rad, ik_cfg, rng)
    outcomes: list[Outcome] = []
    qs: list[tuple[float, ...] | None] = []
    contacts: list[str] = []
    with world.saved():
        for cand, res in zip(candidates, results):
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
    return PoseCheck(hole=hole, outcomes=tuple(outcomes), q_rad=tuple(qs), contacts=tuple(contacts))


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
    """
    t0 = time.perf_counter()
    after = dict(occupancy_before)
    after.pop(src, None)
    after[dst] = tube
    pick = check_pose(world, kin, candidates, src, occupancy_before, np.asarray(seed_rad, dtype=float), ik_cfg, rng)
    # Place seeds: the pick solution of the same candidate keeps the wrist where it was.
    seeds = np.array([q if q is not None else tuple(seed_rad) for q in pick.q_rad], dtype=float)
    place = check_pose(world, kin, candidates, dst, after, seeds, ik_cfg, rng)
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
