"""The arrange job: recognise -> plan -> execute move by move -> verify; recover on fault (ROS-free).

This is the state machine of the executive (seed Figure 1 and Text S6): it owns no ROS and no
sockets. Perception, planning and execution are passed in as small interfaces, so that the ROS
node wires real services to it and tests can drive it with the real components in-process.

Phases: ``recognise`` -> ``plan`` -> ``execute`` -> ``verify`` -> ``done``; on a fault: ``recover``
(safe stop already done by the executor, session restart, gripper opened, arm home), then
``recognise`` again and re-plan from what is seen. A job ends ``done`` (the racks match the goal
as seen by vision) or ``failed`` with a reason; it never ends silently.

Planning ahead (``ArrangeSettings.plan_ahead``): ``plan`` asks for the first move only and the
rest is planned in a thread of the job while that move executes, from where it will leave the
racks and the arm; a fault in it drops what was planned ahead.
"""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Protocol, Sequence

import yaml

from tube_common.errors import TubeError
from tube_common.plan import Arm, MovePlan
from tube_exec.goals import GoalError, load_named_goals, resolve_goal
from tube_exec.tube_log import MoveRecord, TubeLog

__all__ = [
    "Observation",
    "PlanReply",
    "StepOutcome",
    "Perception",
    "Planner",
    "Executor",
    "ArrangeRequest",
    "ArrangeReport",
    "ArrangeSettings",
    "ArrangeJob",
    "goal_met",
    "apply_move",
    "observation_after",
    "held_against_the_move",
    "move_outcome",
]

Grid = tuple[str, ...]


@dataclass(frozen=True)
class Observation:
    """What vision sees: every rack's rows (``.``, ``1``-``9``, ``?`` unknown) and loose tubes.

    Attributes:
        ok: False when recognition itself failed (no rack, poor fit...); ``message`` says why.
        racks: rack name -> rows.
        state_yaml: the same in the problem format, with poses (what the planner is given).
        loose_tubes: tubes seen outside any hole (on the table or lying on a rack).
        unexpected_objects: other things seen in the workspace, one phrase each (a box, a hand,
            a tube sticking out of its hole): the planner does not know them, so nothing moves.
    """

    ok: bool
    message: str
    racks: Mapping[str, Grid] = field(default_factory=dict)
    state_yaml: str = ""
    loose_tubes: int = 0
    unexpected_objects: tuple[str, ...] = ()

    @property
    def unknown_holes(self) -> list[tuple[str, int, int]]:
        return [
            (name, r, c)
            for name, rows in self.racks.items()
            for r, row in enumerate(rows)
            for c, ch in enumerate(row)
            if ch == "?"
        ]

    @property
    def shapes(self) -> dict[str, tuple[int, int]]:
        return {name: (len(rows), len(rows[0]) if rows else 0) for name, rows in self.racks.items()}


@dataclass(frozen=True)
class PlanReply:
    """The planner's answer: ``status`` solved / infeasible / timeout / invalid / failed.

    ``more``: an answer to :meth:`Planner.plan_first` gives the first move(s) only; ``more`` is
    how many moves the planner's task plan has after them (0: these are all).
    """

    status: str
    reason: str
    moves: tuple[MovePlan, ...] = ()
    more: int = 0


@dataclass(frozen=True)
class StepOutcome:
    """How executing one move ended.

    Attributes:
        success: every step ran and the tube was placed.
        fault: the fault's name (``motor_supervision``, ``object_lost``...) or empty.
        cause: one line.
        failed_step: the name of the step that failed (``descend_pick``, ``grip``...) or empty.
        tube_released: False if the tube may still be in the fingers after the fault.
    """

    success: bool
    fault: str = ""
    cause: str = ""
    failed_step: str = ""


class Perception(Protocol):
    def recognise(self) -> Observation: ...


class Planner(Protocol):
    def plan(
        self, obs: Observation, goals: Mapping[str, Grid], arm_policy: str
    ) -> PlanReply: ...

    def plan_first(
        self, obs: Observation, goals: Mapping[str, Grid], arm_policy: str
    ) -> PlanReply:
        """The first move of a plan, as soon as it is planned (``more`` says how many follow)."""
        ...

    def plan_after(
        self, obs: Observation, goals: Mapping[str, Grid], arm_policy: str, done: tuple[MovePlan, ...]
    ) -> PlanReply:
        """The whole plan from where ``done`` (moves not executed yet) will leave the racks and
        the arms; called from another thread while they execute."""
        ...

    def report_failure(self, obs: Observation, move: MovePlan, failure: str, cause: str) -> None: ...


class Executor(Protocol):
    def execute(self, move: MovePlan, cancel: threading.Event) -> StepOutcome: ...

    def recover(self) -> tuple[bool, str]: ...

    def home(self) -> tuple[bool, str]:
        """Both arms home (out of the sensor's view) where they are not; (ok, why not)."""
        ...


@dataclass(frozen=True)
class ArrangeRequest:
    goal_pattern: str
    arm_policy: str = "both"
    dry_run: bool = False


@dataclass(frozen=True)
class ArrangeReport:
    """The final answer of a job (the fields of the ``Arrange`` service response)."""

    job_id: str
    success: bool
    message: str
    n_moves: int
    n_replans: int
    faults: tuple[str, ...]
    final_state_yaml: str
    elapsed_s: float
    planning_s: float = 0.0
    executing_s: float = 0.0
    recognising_s: float = 0.0
    planning_ahead_s: float = 0.0


@dataclass(frozen=True)
class ArrangeSettings:
    """Limits of a job (``config/executive.yaml`` section ``arrange``)."""

    max_replans: int = 6
    max_rescans: int = 2
    verify_every_move: bool = False
    plan_ahead: bool = True  #: plan the moves after the first while the first executes


ProgressFn = Callable[[str, int, int, int, str], None]

#: Steps before which a failure means the pick itself failed (tube still in its source hole).
_PICK_STEPS = frozenset({"open", "approach", "descend_pick", "grip"})
#: Steps during which a failure concerns the place (tube held or just released).
_PLACE_STEPS = frozenset({"descend_place", "release"})
#: Faults of a link or of the operator, not of the hole or the grasp: the planner's weight map
#: learns nothing from them (a timeout on a loaded machine must not make a good grasp look bad).
_NOT_RECORDED = frozenset({"cancelled", "egm_timeout", "egm_stale", "egm_session_lost", "gripper_heartbeat",
                           "gripper_timeout"})
#: Steps in free space, away from every hole: only a collision there says something about the move.
_FREE_SPACE_STEPS = frozenset({"open", "approach"})


def move_outcome(fault: str | None, failed_step: str | None) -> tuple[str, str]:
    """The tube log's outcome of a failed move, and the failure kind for the weight map.

    Before the grip the tube stands in its source hole (``failed_before_pick``, a pick
    failure); from the lift to the release it is in the fingers (``failed_holding``: recovery
    puts it into its target or back into its source), unless it slipped out (``object_lost``:
    ``dropped``); a fault in the ``retreat`` comes after the release (``placed``).
    """
    if failed_step in _PICK_STEPS:
        return "failed_before_pick", "pick"
    if failed_step == "retreat" and fault != "object_lost":
        return "placed", "pair"
    failure = "place" if failed_step in _PLACE_STEPS else "pair"
    return ("dropped" if fault == "object_lost" else "failed_holding"), failure


def held_against_the_move(fault: str | None, failed_step: str | None) -> bool:
    """Whether a failed move is reported to the planner's weight map.

    Not for a link fault or a cancel, and not for a fault in free space (``open``,
    ``approach``) other than a collision: a tracking error far from the rack is no reason to
    avoid picking that tube from that neighbourhood (the plan would grow around it).
    """
    if fault in _NOT_RECORDED:
        return False
    return failed_step not in _FREE_SPACE_STEPS or fault == "motor_supervision"


def goal_met(racks: Mapping[str, Grid], goals: Mapping[str, Grid]) -> bool:
    """True when every tube stands in a hole whose goal admits its type (the spec's definition)."""
    for name, rows in racks.items():
        goal = goals.get(name)
        if goal is None:
            return False
        for row, grow in zip(rows, goal):
            for ch, g in zip(row, grow):
                if ch == ".":
                    continue
                if ch == "?" or not (g == "*" or g == ch):
                    return False
    return True


def apply_move(racks: Mapping[str, Grid], move: MovePlan) -> dict[str, Grid]:
    """The racks after ``move`` (the tube leaves its source hole and stands in its target)."""
    out = {k: list(v) for k, v in racks.items()}
    s, d = move.from_hole, move.to_hole
    src_row = out[s.rack][s.row]
    out[s.rack][s.row] = src_row[: s.col] + "." + src_row[s.col + 1 :]
    dst_row = out[d.rack][d.row]
    out[d.rack][d.row] = dst_row[: d.col] + move.tube_type + dst_row[d.col + 1 :]
    return {k: tuple(v) for k, v in out.items()}


def observation_after(obs: Observation, moves: tuple[MovePlan, ...]) -> Observation:
    """What vision should see once ``moves`` have run: the racks with each tube moved, and the
    same ``state_yaml`` (poses, tube types, everything else) with each rack's ``state`` rows
    rewritten. For planning ahead while the moves execute.

    Raises:
        TubeError: ``obs`` is not a successful recognition, or a move names a rack or hole it
            does not have, its source does not hold the move's tube type, or its target is not
            empty.
    """
    if not obs.ok:
        raise TubeError(f"cannot plan ahead from a failed recognition: {obs.message}")
    racks = dict(obs.racks)
    for m in moves:
        s, d = m.from_hole, m.to_hole
        for hole, what in ((s, "source"), (d, "target")):
            rows = racks.get(hole.rack)
            if rows is None or not (0 <= hole.row < len(rows) and 0 <= hole.col < len(rows[hole.row])):
                raise TubeError(f"move {m.tube_type} {s} -> {d}: no {what} hole {hole} in the racks seen")
        if racks[s.rack][s.row][s.col] != m.tube_type:
            raise TubeError(f"move {m.tube_type} {s} -> {d}: {s} holds {racks[s.rack][s.row][s.col]!r}")
        if racks[d.rack][d.row][d.col] != ".":
            raise TubeError(f"move {m.tube_type} {s} -> {d}: {d} is not empty")
        racks = apply_move(racks, m)
    doc = yaml.safe_load(obs.state_yaml) or {}
    for rack in doc.get("racks", []) or []:
        name = str(rack.get("name"))
        if name in racks:
            rack["state"] = "".join(" ".join(row) + "\n" for row in racks[name])
    return Observation(ok=True, message=obs.message, racks=racks,
                       state_yaml=yaml.safe_dump(doc, sort_keys=False), loose_tubes=obs.loose_tubes,
                       unexpected_objects=obs.unexpected_objects)


def _count_tubes(racks: Mapping[str, Grid]) -> int:
    return sum(ch not in ".?" for rows in racks.values() for row in rows for ch in row)


class _PlanAhead:
    """:meth:`Planner.plan_after` in a thread of its own, started at once; :meth:`result` waits."""

    def __init__(self, planner: Planner, obs: Observation, goals: Mapping[str, Grid], arm_policy: str,
                 done: tuple[MovePlan, ...]) -> None:
        self._reply: PlanReply | None = None
        self.busy_s = 0.0
        self._thread = threading.Thread(target=self._run, args=(planner, obs, goals, arm_policy, done),
                                        name="plan_ahead", daemon=True)
        self._thread.start()

    def _run(self, planner: Planner, obs: Observation, goals: Mapping[str, Grid], arm_policy: str,
             done: tuple[MovePlan, ...]) -> None:
        t0 = time.monotonic()
        try:
            self._reply = planner.plan_after(obs, goals, arm_policy, done)
        except Exception as exc:  # noqa: BLE001 - a planner bug must not hang or kill the job
            self._reply = PlanReply("failed", f"planning ahead raised {type(exc).__name__}: {exc}")
        self.busy_s = time.monotonic() - t0

    def result(self) -> PlanReply:
        self._thread.join()
        assert self._reply is not None
        return self._reply


class ArrangeJob:
    """Runs one arrange request to its end. One job at a time per executive."""

    def __init__(
        self,
        perception: Perception,
        planner: Planner,
        executor: Executor,
        log: TubeLog,
        settings: ArrangeSettings = ArrangeSettings(),
        named_goals: Mapping[str, object] | None = None,
        progress: ProgressFn | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._perception = perception
        self._planner = planner
        self._executor = executor
        self._log = log
        self._settings = settings
        self._named = dict(named_goals) if named_goals is not None else load_named_goals()
        self._progress = progress or (lambda *a: None)
        self._clock = clock
        self._t = {"plan": 0.0, "exec": 0.0, "recog": 0.0, "ahead": 0.0}

    # -- helpers -------------------------------------------------------------------------------
    def _scan(self) -> Observation:
        t0 = time.monotonic()
        obs = self._perception.recognise()
        self._t["recog"] += time.monotonic() - t0
        return obs

    def _recognise(self, n_replans: int, baseline: int | None) -> Observation:
        """Look at the racks, robust to a single bad scan.

        Without a baseline (the job's first look) two scans must agree. With one, a scan whose
        tube count differs from it, or that has unknown holes, is repeated up to ``max_rescans``
        times; a scan that agrees wins, otherwise the last scan is returned and the caller stops.
        """
        self._progress("recognise", -1, 0, n_replans, "looking at the racks")
        scans: list[Observation] = []
        for _ in range(self._settings.max_rescans + 2):
            obs = self._scan()
            scans.append(obs)
            if not obs.ok or obs.unknown_holes:
                continue
            if baseline is not None:
                if _count_tubes(obs.racks) + obs.loose_tubes == baseline:
                    return obs
                continue
            for prev in scans[:-1]:
                if (prev.ok and dict(prev.racks) == dict(obs.racks) and prev.loose_tubes == obs.loose_tubes
                        and prev.unexpected_objects == obs.unexpected_objects):
                    return obs
        return scans[-1]

    def _report(self, job_id, t0, success, message, n_moves, n_replans, faults, obs) -> ArrangeReport:
        report = ArrangeReport(
            job_id=job_id,
            success=success,
            message=message,
            n_moves=n_moves,
            n_replans=n_replans,
            faults=tuple(faults),
            final_state_yaml=obs.state_yaml if obs is not None else "",
            elapsed_s=self._clock() - t0,
            planning_s=self._t["plan"],
            executing_s=self._t["exec"],
            recognising_s=self._t["recog"],
            planning_ahead_s=self._t["ahead"],
        )
        self._log.job(
            job_id,
            {
                "success": success,
                "message": message,
                "n_moves": n_moves,
                "n_replans": n_replans,
                "faults": list(faults),
                "elapsed_s": round(report.elapsed_s, 3),
                "planning_s": round(report.planning_s, 3),
                "executing_s": round(report.executing_s, 3),
                "recognising_s": round(report.recognising_s, 3),
                "planning_ahead_s": round(report.planning_ahead_s, 3),
            },
        )
        self._progress("done" if success else "failed", -1, n_moves, n_replans, message)
        return report

    # -- the job -------------------------------------------------------------------------------
    def run(self, request: ArrangeRequest, cancel: threading.Event | None = None) -> ArrangeReport:
        """Arrange the racks in front of the robot; returns the final report (never raises on faults)."""
        cancel = cancel or threading.Event()
        job_id = time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
        t0 = self._clock()
        faults: list[str] = []
        n_moves = 0
        n_replans = 0
        if request.arm_policy not in ("both", "left", "right"):
            return self._report(job_id, t0, False,
                                f"arm_policy {request.arm_policy!r} is not both, left or right; nothing moved",
                                0, 0, faults, None)

        obs = self._recognise(n_replans, None)
        if not obs.ok:
            return self._report(job_id, t0, False, f"recognition failed: {obs.message}; nothing moved",
                                0, 0, faults, obs)
        try:
            goals = resolve_goal(request.goal_pattern, obs.shapes, self._named)
        except GoalError as exc:
            return self._report(job_id, t0, False, f"bad goal: {exc}; nothing moved", 0, 0, faults, obs)
        n_tubes_start = _count_tubes(obs.racks) + obs.loose_tubes

        while True:
            if cancel.is_set():
                return self._report(job_id, t0, False, "cancelled by the operator; robot stopped safely",
                                    n_moves, n_replans, faults, obs)
            if not obs.ok:
                return self._report(job_id, t0, False, f"recognition failed: {obs.message}",
                                    n_moves, n_replans, faults, obs)
            if obs.unknown_holes:
                holes = ", ".join(f"{r}[{i},{j}]" for r, i, j in obs.unknown_holes[:5])
                return self._report(
                    job_id, t0, False,
                    f"cannot tell what stands in {len(obs.unknown_holes)} hole(s) ({holes}) after "
                    f"{self._settings.max_rescans + 2} scans (a tube leaning or not seated, or the hole hidden): "
                    f"check the hole(s) and call again; stopped safely",
                    n_moves, n_replans, faults, obs)
            seen = _count_tubes(obs.racks) + obs.loose_tubes
            if obs.unexpected_objects:
                what = "; ".join(obs.unexpected_objects[:3])
                return self._report(
                    job_id, t0, False,
                    f"{len(obs.unexpected_objects)} unexpected object(s) in the workspace ({what}): remove them "
                    f"and call again; stopped safely", n_moves, n_replans, faults, obs)
            if obs.loose_tubes:
                return self._report(
                    job_id, t0, False,
                    f"{obs.loose_tubes} tube(s) lie outside the racks' holes: put them back and call "
                    f"again; stopped safely", n_moves, n_replans, faults, obs)
            if seen != n_tubes_start:
                return self._report(
                    job_id, t0, False,
                    f"{n_tubes_start} tubes at the start but {seen} seen now, in "
                    f"{self._settings.max_rescans + 1} scans: check the cell; stopped safely",
                    n_moves, n_replans, faults, obs)
            if goal_met(obs.racks, goals):
                msg = "arranged" if n_moves else "already arranged; nothing to do"
                return self._report(job_id, t0, True, f"{msg}: {n_moves} moves, {n_replans} re-plans",
                                    n_moves, n_replans, faults, obs)
            if n_replans > self._settings.max_replans:
                return self._report(
                    job_id, t0, False,
                    f"gave up after {n_replans - 1} re-plans (faults: {', '.join(faults) or 'none'}); "
                    f"stopped safely", n_moves, n_replans, faults, obs)

            # Planning ahead: the first move first, the rest planned while it executes.
            ahead_mode = self._settings.plan_ahead and not request.dry_run
            self._progress("plan", -1, 0, n_replans, "planning")
            tp = time.monotonic()
            if ahead_mode:
                reply = self._planner.plan_first(obs, goals, request.arm_policy)
            else:
                reply = self._planner.plan(obs, goals, request.arm_policy)
            self._t["plan"] += time.monotonic() - tp
            if reply.status != "solved":
                nothing = "; nothing moved" if n_moves == 0 else "; stopped safely"
                return self._report(job_id, t0, False, f"planning {reply.status}: {reply.reason}{nothing}",
                                    n_moves, n_replans, faults, obs)
            if request.dry_run:
                return self._report(job_id, t0, True,
                                    f"dry run: {len(reply.moves)} moves planned; nothing moved",
                                    len(reply.moves), 0, faults, obs)

            moves = list(reply.moves)
            n_planned = len(moves) + (reply.more if ahead_mode else 0)
            ahead = (_PlanAhead(self._planner, obs, goals, request.arm_policy, tuple(moves))
                     if ahead_mode and reply.more > 0 and moves else None)
            before = obs  # the racks as the next move will find them (what vision should see)
            interrupted = False
            k = 0
            try:
                while True:
                    if k == len(moves) and ahead is not None:
                        tw = time.monotonic()
                        rest = ahead.result()
                        self._t["plan"] += time.monotonic() - tw
                        self._t["ahead"] += ahead.busy_s
                        ahead = None
                        if rest.status != "solved":
                            ok, why = self._executor.recover()  # the arm home, out of the sensor's view
                            return self._report(
                                job_id, t0, False,
                                f"planning {rest.status} after {n_moves} move(s): {rest.reason}; stopped safely"
                                + ("" if ok else f" (the arm did not go home: {why})"),
                                n_moves, n_replans, faults, self._recognise(n_replans, n_tubes_start))
                        moves += rest.moves
                        n_planned = len(moves)
                        continue
                    if k >= len(moves):
                        break
                    move = moves[k]
                    if cancel.is_set():
                        interrupted = True
                        break
                    self._progress("execute", k, n_planned, n_replans,
                                   f"{move.tube_type} {move.from_hole} -> {move.to_hole} ({move.arm.value} arm)")
                    start = self._clock()
                    te = time.monotonic()
                    out = self._executor.execute(move, cancel)
                    self._t["exec"] += time.monotonic() - te
                    end = self._clock()
                    if out.success:
                        n_moves += 1
                        try:
                            before = observation_after(before, (move,))
                        except TubeError:  # a plan that contradicts the racks: track the racks alone
                            before = replace(before, racks=apply_move(before.racks, move))
                        self._log.move(MoveRecord(job_id, n_moves - 1, move.tube_type, move.from_hole,
                                                  move.to_hole, move.arm.value, start, end, "placed"))
                        if self._settings.verify_every_move:
                            self._progress("verify", k, n_planned, n_replans, "checking the move")
                            check = self._recognise(n_replans, n_tubes_start)
                            if not (check.ok and dict(check.racks) == dict(before.racks)):
                                faults.append("verify_mismatch")
                                obs = check
                                interrupted = True
                                break
                        k += 1
                        continue
                    # A fault: the executor has already stopped safely.
                    faults.append(out.fault or "unknown_fault")
                    outcome, failure = move_outcome(out.fault, out.failed_step)
                    self._log.move(MoveRecord(job_id, n_moves, move.tube_type, move.from_hole, move.to_hole,
                                              move.arm.value, start, end, outcome, out.fault, out.cause))
                    if outcome == "placed":  # released in its target; the arm failed rising from it
                        n_moves += 1
                    if held_against_the_move(out.fault, out.failed_step):
                        # recorded in the state the move was tried in (its holes' neighbourhoods)
                        self._planner.report_failure(before, move, failure, out.cause)
                    self._progress("recover", k, n_planned, n_replans, f"{out.fault}: {out.cause}")
                    ok, why = self._executor.recover()
                    if not ok:
                        return self._report(job_id, t0, False,
                                            f"fault {out.fault} ({out.cause}) and recovery failed: {why}",
                                            n_moves, n_replans, faults, obs)
                    interrupted = True
                    break
            finally:
                if ahead is not None:  # a fault or a cancel: the moves planned ahead are dropped
                    ahead.result()
                    self._t["ahead"] += ahead.busy_s
            if cancel.is_set():
                return self._report(job_id, t0, False, "cancelled by the operator; robot stopped safely",
                                    n_moves, n_replans, faults, self._recognise(n_replans, n_tubes_start))
            if interrupted:
                n_replans += 1
            else:
                # Every move ran. A plan's last move normally ends at home; one that does not (a
                # repair of one move) would leave an arm over the racks, hiding holes from the sensor.
                ok, why = self._executor.home()
                if not ok:
                    return self._report(job_id, t0, False,
                                        f"the arms did not go home before the last look: {why}; stopped safely",
                                        n_moves, n_replans, faults, obs)
            self._progress("verify", -1, n_planned, n_replans, "looking again")
            obs = self._recognise(n_replans, n_tubes_start)
            if not interrupted and obs.ok and not goal_met(obs.racks, goals):
                # All moves ran but the racks do not match: a wrong detection or an unseen slip.
                faults.append("verify_mismatch")
                n_replans += 1
