"""The planner daemon's ROS-free core: requests in plain values, replies as plain values.

:class:`PlannerDaemon` keeps one :class:`CombinedPlanner` per rack set (rebuilt when the racks
move) and one weight map per rack layout, so failures that execution reports
(:meth:`PlannerDaemon.report_failure`) shape the next plan. ``node.py`` only converts messages.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import yaml

from tube_common.config import config_dir, load_tube_types
from tube_common.errors import TubeError
from tube_common.plan import Arm, MovePlan
from tube_common.problem import parse_problem
from tube_common.robot import ARM_JOINT_NAMES
from tube_planner_daemon.combined import ARM_POLICIES, CombinedPlanner, CombinedResult
from tube_planner_daemon.markers import MarkerSpec, build_markers
from tube_planner_daemon.planning_world import rack_placements_from_problem
from tube_planner_daemon.task import TaskMove, TaskState, WeightMap

__all__ = ["DaemonReply", "PlannerDaemon", "default_tube_types"]


@dataclass(frozen=True)
class DaemonReply:
    """Reply to a plan request.

    Attributes:
        status: ``solved``, ``infeasible``, ``timeout``, ``invalid`` or ``failed``.
        reason: one line, empty when solved.
        moves: the planned moves.
        plan_json: the full plan (plan format with steps and exploration).
        markers: rviz markers of the plan (plain values).
    """

    status: str
    reason: str
    moves: tuple[MovePlan, ...]
    plan_json: str
    markers: tuple[MarkerSpec, ...] = ()


def default_tube_types() -> dict[str, str]:
    """Type characters of the cell's default scene (``config/scenes/default.yaml``), else empty."""
    path = config_dir() / "scenes" / "default.yaml"
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError):
        return {}
    return {str(k): str(v) for k, v in (doc.get("tube_types") or {}).items()}


def _invalid(reason: str) -> DaemonReply:
    return DaemonReply("invalid", reason, (), json.dumps({"status": "invalid", "reason": reason, "moves": []}))


class PlannerDaemon:
    """Plans arrangements on request and remembers reported failures.

    Args:
        tube_types: fallback type character -> tube type name when a request names none.
    """

    def __init__(self, tube_types: Mapping[str, str] | None = None) -> None:
        self._fallback_types = dict(tube_types if tube_types is not None else default_tube_types())
        self._lock = threading.Lock()
        self._planner: CombinedPlanner | None = None
        self._planner_key: Any = None
        self._weights: dict[Any, WeightMap] = {}
        self._goals: dict[str, tuple[str, ...]] = {}
        #: the last incremental reply's (state after its moves, arm policy, the rest of its task plan)
        self._continuation: tuple[TaskState, str, tuple[TaskMove, ...]] | None = None

    def warm_up(self) -> tuple[str, ...]:
        """Build the gripper's footprint tables (about 2 s each) for every rack type of
        ``config/racks.yaml`` with the fallback tube types, so that the first plan request does
        not wait for them (they are cached per process). Returns the rack types built; types
        the cell does not know are skipped (a request then builds what it needs)."""
        from tube_common.config import load_rack_types
        from tube_planner_daemon.footprint import footprint_for
        from tube_planner_daemon.grasps import load_grasp_table
        from tube_planner_daemon.planner_config import load_planner_config
        from tube_planner_daemon.planning_world import load_cell_config

        cfg = load_planner_config()
        if not cfg.effort.footprint_filter:
            return ()
        known = load_tube_types()
        types = {ch: known[name] for ch, name in self._fallback_types.items() if name in known}
        if not types:
            return ()
        grasps = {ch: load_grasp_table(t.name) for ch, t in types.items()}
        urdf = load_cell_config().urdf_path
        built = []
        for name, rt in sorted(load_rack_types().items()):
            footprint_for(urdf, rt, types, grasps, cfg.motion.penetration_tolerance_m)
            built.append(name)
        return tuple(built)

    def close(self) -> None:
        """Release the planning world."""
        with self._lock:
            if self._planner is not None:
                self._planner.close()
                self._planner = None

    # ------------------------------------------------------------------ parsing
    def _problem(self, state_yaml: str, goal_yaml: str | None):
        try:
            doc = yaml.safe_load(state_yaml)
        except yaml.YAMLError as exc:
            raise TubeError(f"state_yaml is malformed YAML: {str(exc).splitlines()[0]}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("racks"), list):
            raise TubeError("state_yaml must hold a 'racks' list (problem format with poses)")
        goals: dict[str, Any] = {}
        if goal_yaml:
            try:
                goals = yaml.safe_load(goal_yaml) or {}
            except yaml.YAMLError as exc:
                raise TubeError(f"goal_yaml is malformed YAML: {str(exc).splitlines()[0]}") from None
            if not isinstance(goals, dict):
                raise TubeError("goal_yaml must map rack names to goal rows")
        names = [str(r.get("name")) for r in doc["racks"] if isinstance(r, dict)]
        for name in goals:
            if str(name) not in names:
                raise TubeError(f"goal_yaml names rack {name!r}; racks are {', '.join(names)}")
        for rack in doc["racks"]:
            if not isinstance(rack, dict):
                continue
            name = str(rack.get("name"))
            if name in goals:
                g = goals[name]
                rack["goal"] = "\n".join(g) if isinstance(g, list) else str(g)
            elif "goal" not in rack and name in self._goals:
                rack["goal"] = "\n".join(self._goals[name])
        types = {str(k): str(v) for k, v in (doc.get("tube_types") or {}).items()} or dict(self._fallback_types)
        doc["tube_types"] = types
        problem = parse_problem(yaml.safe_dump(doc), "state_yaml")
        known = load_tube_types()
        by_char = {}
        for ch, name in types.items():
            if name not in known:
                raise TubeError(f"tube type {name!r} (character {ch!r}) is not one of {', '.join(sorted(known))}")
            by_char[ch] = known[name]
        return problem, by_char

    def _planner_for(self, problem, types) -> CombinedPlanner:
        racks = rack_placements_from_problem(problem)
        key = (tuple((r.name, r.rack_type.name, tuple(round(float(v), 5) for v in r.T_world_rack.ravel()))
                     for r in racks), tuple(sorted((k, v.name) for k, v in types.items())))
        if self._planner is None or key != self._planner_key:
            if self._planner is not None:
                self._planner.close()
            self._planner = CombinedPlanner(racks, types)
            self._planner_key = key
        return self._planner

    @staticmethod
    def _layout_key(state: TaskState) -> Any:
        return tuple((h.rack if h else None) for h in state.layout.holes)

    @staticmethod
    def joints_from_state(names: Sequence[str], positions: Sequence[float],
                          home: Mapping[Arm, Sequence[float]]) -> dict[Arm, tuple[float, ...]]:
        """Both arms' configurations from a joint state; arms it does not name stay at ``home``.

        Raises:
            TubeError: lengths differ, or an arm is named only in part.
        """
        if len(names) != len(positions):
            raise TubeError(f"joint_state has {len(names)} names but {len(positions)} positions")
        value = dict(zip(names, positions))
        out = {}
        for arm in Arm:
            present = [n for n in ARM_JOINT_NAMES[arm] if n in value]
            if not present:
                out[arm] = tuple(float(v) for v in home[arm])
            elif len(present) < 7:
                missing = [n for n in ARM_JOINT_NAMES[arm] if n not in value]
                raise TubeError(f"joint_state lacks {', '.join(missing)}")
            else:
                out[arm] = tuple(float(value[n]) for n in ARM_JOINT_NAMES[arm])
        return out

    # ------------------------------------------------------------------ requests
    def plan(self, state_yaml: str, goal_yaml: str, joint_names: Sequence[str] = (),
             joint_positions: Sequence[float] = (), arm_policy: str = "both",
             incremental: bool = False) -> DaemonReply:
        """Plan from a recognised state and goals; expected failures are replies, never exceptions."""
        policy = arm_policy or "both"
        if policy not in ARM_POLICIES:
            return _invalid(f"arm_policy {arm_policy!r} is not one of {', '.join(ARM_POLICIES)}")
        with self._lock:
            try:
                problem, types = self._problem(state_yaml, goal_yaml)
                planner = self._planner_for(problem, types)
                state = TaskState.from_problem(problem)
                q = self.joints_from_state(joint_names, joint_positions, planner.home)
                for rack in problem.racks:
                    if rack.goal is not None:
                        self._goals[rack.name] = rack.goal
                wm = self._weights.setdefault(self._layout_key(state), WeightMap())
                # Asked for the plan from where the last incremental reply's moves leave the racks
                # (planning ahead): go on with the rest of that task plan, so the moves are those
                # a whole plan would have had; a failure reported since, or another state, plans afresh.
                cont = self._continuation
                self._continuation = None
                rest = cont[2] if cont is not None and cont[0] == state and cont[1] == policy else None
                result: CombinedResult = planner.plan(state, q, weight_map=wm, arm_policy=policy,
                                                      max_moves=1 if incremental else None, go_home=True,
                                                      task_plan=rest)
                if incremental and result.status == "solved" and result.remaining:
                    self._continuation = (result.final_state, policy, tuple(result.remaining))
                markers = tuple(build_markers(result.moves, result.reasonings, planner.world.hole_pose,
                                              planner.kin, planner.grasps))
            except TubeError as exc:
                return _invalid(str(exc))
        return DaemonReply(result.status, result.reason, result.moves, json.dumps(result.to_dict()), markers)

    def report_failure(self, state_yaml: str, move: Mapping[str, Any], failure: str, cause: str = "") -> tuple[bool, str]:
        """Record a failure execution met, so that later plans avoid it.

        Args:
            state_yaml: the rack state in which the move was tried (problem format).
            move: the move (``move_plan_to_dict`` form, or at least type/from/to).
            failure: ``pick``, ``place`` or ``pair``.
            cause: free text, echoed in the message.

        Returns:
            (ok, message).
        """
        with self._lock:
            try:
                problem, _ = self._problem(state_yaml, None)
                state = TaskState.from_problem(problem)
                tm = TaskMove.from_dict(move)
                self._continuation = None  # a move failed: the next plan searches afresh
                wm = self._weights.setdefault(self._layout_key(state), WeightMap())
                wm.record_move_failure(state, tm, failure)
            except TubeError as exc:
                return False, str(exc)
        return True, f"recorded {failure} failure of {tm} ({len(wm)} records){': ' + cause if cause else ''}"

    def weight_map_size(self) -> int:
        """Total number of failure records kept."""
        return sum(len(w) for w in self._weights.values())

