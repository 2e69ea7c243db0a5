"""The arrange state machine, driven end to end by the real task planner on an in-memory cell.

The cell here is a test double of the robot only (what a move does to the racks, and scripted
faults); the state machine, the goal resolution, the task planner and the tube log are real.
"""

from __future__ import annotations

import threading

import pytest

from tube_common.plan import Arm, GraspSpec, HoleRef, MovePlan
from tube_common.problem import RackProblem
from tube_exec.arrange import (
    ArrangeJob,
    ArrangeRequest,
    ArrangeSettings,
    Observation,
    PlanReply,
    StepOutcome,
    apply_move,
    goal_met,
    held_against_the_move,
    move_outcome,
)
from tube_exec.tube_log import TubeLog, read_log
from tube_planner_daemon.task import TaskState, WeightMap, plan_task

GRASP = GraspSpec(0, 0.0, 0.08, 0.0, 0.02)


class Cell:
    """Racks in memory; a move changes them as the robot would, unless a fault is scripted."""

    def __init__(self, racks: dict[str, tuple[str, ...]], faults: dict[int, str] | None = None):
        self.racks = dict(racks)
        self.faults = dict(faults or {})
        self.attempts = 0
        self.loose = 0
        self.unexpected: tuple[str, ...] = ()
        self.phantom: tuple[str, int, int, str] | None = None
        self.recovered = 0
        self.calls: list[str] = []  # execute / home / recognise, in order

    # Perception
    def recognise(self) -> Observation:
        self.calls.append("recognise")
        racks = dict(self.racks)
        if self.phantom is not None:
            name, r, c, t = self.phantom
            row = racks[name][r]
            racks[name] = racks[name][:r] + (row[:c] + t + row[c + 1:],) + racks[name][r + 1:]
            self.phantom = None
        yaml_text = "racks:\n" + "".join(
            f"- name: {n}\n  state: |\n" + "".join(f"    {row}\n" for row in rows) for n, rows in racks.items()
        )
        return Observation(True, "", racks, yaml_text, self.loose, self.unexpected)

    # Executor
    def execute(self, move: MovePlan, cancel: threading.Event) -> StepOutcome:
        self.calls.append("execute")
        k = self.attempts
        self.attempts += 1
        fault = self.faults.get(k)
        src = self.racks[move.from_hole.rack][move.from_hole.row][move.from_hole.col]
        if src != move.tube_type:  # a phantom or a wrong detection: the fingers close on nothing
            return StepOutcome(False, "object_lost", "no tube between the fingers", "grip")
        if fault == "overload_place":  # the tube is released above its target and falls in
            self.racks = apply_move(self.racks, move)
            return StepOutcome(False, "motor_supervision", "joint 3 overload", "descend_place")
        if fault == "overload_retreat":  # released in its target; the arm hits something rising
            self.racks = apply_move(self.racks, move)
            return StepOutcome(False, "motor_supervision", "joint 4 overload", "retreat")
        if fault == "tracking_approach":  # far from the rack: the tube was never touched
            return StepOutcome(False, "tracking_error", "feedback 0.051 rad from the reference", "approach")
        if fault == "overload_approach":  # the arm hit something on its way to the pick
            return StepOutcome(False, "motor_supervision", "joint 2 overload", "approach")
        if fault == "egm_timeout_transit":  # recovery carries the tube back to its source hole
            return StepOutcome(False, "egm_timeout", "no EgmRobot for 140 ms (timeout 100 ms)", "transit")
        if fault == "slip_lift":  # slips while pulled out: it falls back into its own hole
            return StepOutcome(False, "object_lost", "fingers closed fully", "lift")
        if fault == "drop_table":
            self.racks = apply_move(self.racks, move)
            row = self.racks[move.to_hole.rack][move.to_hole.row]
            c = move.to_hole.col
            self.racks[move.to_hole.rack] = tuple(
                (row[:c] + "." + row[c + 1:]) if i == move.to_hole.row else r
                for i, r in enumerate(self.racks[move.to_hole.rack]))
            self.loose += 1
            return StepOutcome(False, "object_lost", "fell during transit", "transit")
        self.racks = apply_move(self.racks, move)
        return StepOutcome(True)

    def recover(self):
        self.recovered += 1
        return True, "session restarted, arm home"

    def home(self):
        self.calls.append("home")
        return True, "both arms home"


class TaskOnlyPlanner:
    """The real task planner; every task move becomes a MovePlan for the right arm.

    ``calls`` lists what was asked: ``plan``, ``first`` or ``after`` (with the moves it was after).
    """

    def __init__(self):
        self.weights = WeightMap()
        self.reports: list[tuple[str, str]] = []
        self.reported_racks: list[dict] = []
        self.calls: list[tuple] = []
        self.after_started = threading.Event()

    def _plan_racks(self, racks, goals) -> PlanReply:
        problem = tuple(RackProblem(name=n, rack_type=None, state=rows, goal=goals[n], raw={})
                        for n, rows in racks.items())
        res = plan_task(TaskState.from_problem(problem), weight_map=self.weights, timeout_s=5.0)
        moves = tuple(MovePlan(m.tube_type, m.src, m.dst, Arm.RIGHT, GRASP, ()) for m in res.moves)
        return PlanReply(res.status.value if hasattr(res.status, "value") else str(res.status), res.reason, moves)

    def plan(self, obs, goals, arm_policy) -> PlanReply:
        self.calls.append(("plan",))
        return self._plan_racks(obs.racks, goals)

    def plan_first(self, obs, goals, arm_policy) -> PlanReply:
        self.calls.append(("first",))
        full = self._plan_racks(obs.racks, goals)
        return PlanReply(full.status, full.reason, full.moves[:1], max(len(full.moves) - 1, 0))

    def plan_after(self, obs, goals, arm_policy, done) -> PlanReply:
        self.calls.append(("after", tuple(done)))
        self.after_started.set()
        racks = dict(obs.racks)
        for m in done:
            racks = apply_move(racks, m)
        return self._plan_racks(racks, goals)

    def report_failure(self, obs, move, failure, cause):
        self.reports.append((failure, cause))
        self.reported_racks.append(dict(obs.racks))


START = ("1.2.", "2..1", "....")
GOAL = "11..;..22;...."


def job(cell, planner, tmp_path, **settings):
    return ArrangeJob(cell, planner, cell, TubeLog(tmp_path / "log.jsonl"),
                      ArrangeSettings(**settings), named_goals={"halves": GOAL})


def test_arranges_and_logs_every_tube(tmp_path):
    cell = Cell({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest("halves"))
    assert report.success, report.message
    assert goal_met(cell.racks, {"main": ("11..", "..22", "....")})
    log = read_log(tmp_path / "log.jsonl")
    moves = [r for r in log if r["record"] == "move"]
    assert len(moves) == report.n_moves > 0 and all(m["outcome"] == "placed" for m in moves)
    assert log[-1]["record"] == "job" and log[-1]["success"] is True
    assert report.n_replans == 0 and report.faults == ()
    # the arms go home after the last move, before vision looks again (an arm over a rack hides holes)
    last = max(i for i, c in enumerate(cell.calls) if c == "execute")
    assert cell.calls[last + 1:last + 3] == ["home", "recognise"]


def test_arms_that_cannot_go_home_before_the_last_look_stop_the_job_safely(tmp_path):
    class Stuck(Cell):
        def home(self):
            self.calls.append("home")
            return False, "right arm home: joint 2 overload"

    cell = Stuck({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest("halves"))
    assert not report.success and report.message == (
        "the arms did not go home before the last look: right arm home: joint 2 overload; stopped safely")
    assert cell.calls[-1] == "home"  # nothing moved or looked after it


@pytest.mark.parametrize(
    "fault, expected_fault, failure",
    [
        ("overload_place", "motor_supervision", "place"),  # the seed's overload at place-down
        ("slip_lift", "object_lost", "pair"),               # the tube slips while pulled out
    ],
)
def test_recovers_from_a_fault_by_looking_again_and_replanning(tmp_path, fault, expected_fault, failure):
    cell = Cell({"main": START}, faults={0: fault})
    planner = TaskOnlyPlanner()
    report = job(cell, planner, tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert report.n_replans == 1 and report.faults == (expected_fault,)
    assert planner.reports[0][0] == failure and cell.recovered == 1
    log = [r for r in read_log(tmp_path / "log.jsonl") if r["record"] == "move"]
    assert log[0]["fault"] == expected_fault and log[0]["outcome"] != "placed"


def test_a_link_fault_is_recovered_but_not_held_against_the_hole(tmp_path):
    cell = Cell({"main": START}, faults={0: "egm_timeout_transit"})
    planner = TaskOnlyPlanner()
    report = job(cell, planner, tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert report.faults == ("egm_timeout",) and report.n_replans == 1 and cell.recovered == 1
    assert planner.reports == []  # the weight map learns nothing from a timeout


@pytest.mark.parametrize("fault, name, reported", [("tracking_approach", "tracking_error", []),
                                                   ("overload_approach", "motor_supervision", ["pick"])])
def test_a_fault_in_free_space_is_held_against_the_pick_only_if_the_arm_hit_something(tmp_path, fault, name, reported):
    cell = Cell({"main": START}, faults={0: fault})
    planner = TaskOnlyPlanner()
    report = job(cell, planner, tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert report.faults == (name,) and [f for f, _ in planner.reports] == reported


@pytest.mark.parametrize("fault, step, outcome, failure", [
    ("tracking_error", "approach", "failed_before_pick", "pick"),
    ("object_lost", "grip", "failed_before_pick", "pick"),
    ("object_lost", "lift", "dropped", "pair"),
    ("tracking_error", "transit", "failed_holding", "pair"),
    ("motor_supervision", "descend_place", "failed_holding", "place"),
    ("gripper_heartbeat", "release", "failed_holding", "place"),
    ("tracking_error", "retreat", "placed", "pair"),
])
def test_the_log_says_where_the_tube_was_when_a_move_failed(fault, step, outcome, failure):
    assert move_outcome(fault, step) == (outcome, failure)


@pytest.mark.parametrize("fault, step, recorded", [
    ("gripper_timeout", "grip", False),  # a late acknowledgement says nothing about the hole or the grasp
    ("gripper_heartbeat", "grip", False),
    ("egm_timeout", "descend_pick", False),
    ("object_lost", "grip", True),
    ("tracking_error", "approach", False),
    ("motor_supervision", "approach", True),
])
def test_only_faults_that_say_something_about_the_move_reach_the_weight_map(fault, step, recorded):
    assert held_against_the_move(fault, step) is recorded


def test_a_tube_released_before_the_fault_counts_as_moved(tmp_path):
    cell = Cell({"main": START}, faults={0: "overload_retreat"})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    moves = [r for r in read_log(tmp_path / "log.jsonl") if r["record"] == "move"]
    assert moves[0]["outcome"] == "placed" and moves[0]["fault"] == "motor_supervision"
    assert report.n_moves == len(moves) == sum(m["outcome"] == "placed" for m in moves)


def test_a_single_wrong_detection_is_outvoted(tmp_path):
    cell = Cell({"main": START})
    cell.phantom = ("main", 2, 0, "2")  # the first scan sees a type-2 tube where there is none
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert goal_met(cell.racks, {"main": ("11..", "..22", "....")})


def test_a_tube_that_vanishes_stops_the_job(tmp_path):
    class Vanishing(Cell):
        def execute(self, move, cancel):
            out = super().execute(move, cancel)
            if self.attempts == 1:  # the tube just placed leaves the workspace entirely
                r = self.racks[move.to_hole.rack]
                row = r[move.to_hole.row]
                c = move.to_hole.col
                self.racks[move.to_hole.rack] = tuple(
                    (row[:c] + "." + row[c + 1:]) if i == move.to_hole.row else x for i, x in enumerate(r))
            return out

    cell = Vanishing({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL))
    assert not report.success
    assert report.message == "4 tubes at the start but 3 seen now, in 3 scans: check the cell; stopped safely"


def test_tube_on_the_table_is_reported_never_ignored(tmp_path):
    cell = Cell({"main": START}, faults={0: "drop_table"})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL))
    assert not report.success
    assert report.message.startswith("1 tube(s) lie outside the racks' holes")


def test_an_unexpected_object_stops_the_job_before_anything_moves(tmp_path):
    cell = Cell({"main": START})
    cell.unexpected = ("50 x 35 x 30 mm at (0.280, -0.220) m",)
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL))
    assert not report.success and report.n_moves == 0 and cell.attempts == 0
    assert report.message == ("1 unexpected object(s) in the workspace (50 x 35 x 30 mm at (0.280, -0.220) m): "
                              "remove them and call again; stopped safely")


def test_bad_goal_moves_nothing(tmp_path):
    cell = Cell({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest("11..;..22"))
    assert not report.success and cell.attempts == 0
    assert report.message == "bad goal: goal for rack 'main' has 2 rows, the rack has 3; nothing moved"


def test_impossible_goal_moves_nothing(tmp_path):
    cell = Cell({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest("1...;....;...."))
    assert not report.success and cell.attempts == 0
    assert report.message.startswith("planning invalid: ") and report.message.endswith("; nothing moved")


def test_dry_run_plans_and_moves_nothing(tmp_path):
    cell = Cell({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL, dry_run=True))
    assert report.success and report.n_moves > 0 and cell.attempts == 0
    assert cell.racks == {"main": START}


def test_gives_up_safely_after_the_replan_budget(tmp_path):
    cell = Cell({"main": START}, faults={k: "slip_lift" for k in range(50)})
    report = job(cell, TaskOnlyPlanner(), tmp_path, max_replans=2).run(ArrangeRequest(GOAL))
    assert not report.success and report.message.startswith("gave up after 2 re-plans")
    assert cell.racks == {"main": START}  # nothing was lost on the way


def test_unknown_holes_stop_the_job(tmp_path):
    class Blurry(Cell):
        def recognise(self):
            obs = super().recognise()
            racks = dict(obs.racks)
            racks["main"] = ("1?2.",) + racks["main"][1:]
            return Observation(True, "", racks, obs.state_yaml)

    cell = Blurry({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL))
    assert not report.success and cell.attempts == 0
    assert report.message.startswith("cannot tell what stands in 1 hole(s) (main[0,1]) after 4 scans")


def test_cancel_before_a_move_stops(tmp_path):
    cell = Cell({"main": START})
    cancel = threading.Event()
    cancel.set()
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL), cancel)
    assert not report.success and "cancelled" in report.message and cell.attempts == 0


def test_already_arranged(tmp_path):
    cell = Cell({"main": ("11..", "..22", "....")})
    report = job(cell, TaskOnlyPlanner(), tmp_path).run(ArrangeRequest(GOAL))
    assert report.success and report.n_moves == 0 and "already arranged" in report.message


# -- planning ahead ---------------------------------------------------------------------------

class Watching(Cell):
    """A cell that notes, per move, whether the planner was already planning ahead."""

    def __init__(self, racks, planner, faults=None):
        super().__init__(racks, faults)
        self.planner = planner
        self.ahead_during: list[bool] = []
        self.done: list[MovePlan] = []

    def execute(self, move, cancel):
        self.ahead_during.append(self.planner.after_started.wait(2.0) if self.attempts == 0 else False)
        out = super().execute(move, cancel)
        if out.success:
            self.done.append(move)
        return out


def test_the_rest_is_planned_while_the_first_move_executes(tmp_path):
    planner = TaskOnlyPlanner()
    cell = Watching({"main": START}, planner)
    report = job(cell, planner, tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert [c[0] for c in planner.calls] == ["first", "after"]
    assert planner.calls[1][1] == tuple(cell.done[:1])  # planned from where the first move leaves the rack
    assert cell.ahead_during[0] is True  # the planner ran while the first move executed
    assert report.n_moves == len(cell.done) >= 2 and report.planning_ahead_s > 0.0
    job_rec = [r for r in read_log(tmp_path / "log.jsonl") if r["record"] == "job"][-1]
    assert job_rec["planning_ahead_s"] > 0.0


def test_without_planning_ahead_the_whole_plan_comes_first(tmp_path):
    planner = TaskOnlyPlanner()
    cell = Cell({"main": START})
    report = job(cell, planner, tmp_path, plan_ahead=False).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert planner.calls == [("plan",)] and report.planning_ahead_s == 0.0


def test_a_fault_in_the_first_move_drops_the_moves_planned_ahead(tmp_path):
    planner = TaskOnlyPlanner()
    cell = Watching({"main": START}, planner, faults={0: "slip_lift"})
    report = job(cell, planner, tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert report.n_replans == 1 and cell.recovered == 1
    # after the fault: looked again and planned afresh from what was seen (first + after again)
    assert [c[0] for c in planner.calls] == ["first", "after", "first", "after"]
    assert goal_met(cell.racks, {"main": ("11..", "..22", "....")})


def test_a_failure_is_recorded_in_the_state_the_move_was_tried_in(tmp_path):
    planner = TaskOnlyPlanner()
    cell = Watching({"main": START}, planner, faults={1: "overload_place"})
    report = job(cell, planner, tmp_path).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert [f for f, _ in planner.reports] == ["place"]
    # the racks after the first move, not as they were when the plan was made
    assert planner.reported_racks[0] == apply_move({"main": START}, cell.done[0])


def test_when_planning_ahead_fails_the_job_stops_safely_with_the_reason(tmp_path):
    class Stuck(TaskOnlyPlanner):
        def plan_after(self, obs, goals, arm_policy, done):
            super().plan_after(obs, goals, arm_policy, done)
            return PlanReply("timeout", "no plan within 5 s")

    planner = Stuck()
    cell = Cell({"main": START})
    report = job(cell, planner, tmp_path).run(ArrangeRequest(GOAL))
    assert not report.success and report.n_moves == 1 and cell.recovered == 1
    assert report.message == "planning timeout after 1 move(s): no plan within 5 s; stopped safely"


def test_a_planner_that_raises_while_planning_ahead_does_not_hang_the_job(tmp_path):
    class Broken(TaskOnlyPlanner):
        def plan_after(self, obs, goals, arm_policy, done):
            raise RuntimeError("daemon bug")

    cell = Cell({"main": START})
    report = job(cell, Broken(), tmp_path).run(ArrangeRequest(GOAL))
    assert not report.success and report.n_moves == 1
    assert report.message == ("planning failed after 1 move(s): planning ahead raised RuntimeError: daemon bug; "
                              "stopped safely")


def test_looking_after_every_move_catches_a_move_that_did_not_happen(tmp_path):
    class Liar(Cell):  # reports the first move done but leaves the tube where it was
        def execute(self, move, cancel):
            if self.attempts == 0:
                self.attempts += 1
                return StepOutcome(True)
            return super().execute(move, cancel)

    cell = Liar({"main": START})
    report = job(cell, TaskOnlyPlanner(), tmp_path, verify_every_move=True).run(ArrangeRequest(GOAL))
    assert report.success, report.message
    assert report.faults == ("verify_mismatch",) and report.n_replans == 1
    assert goal_met(cell.racks, {"main": ("11..", "..22", "....")})
