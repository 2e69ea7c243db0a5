"""The executive's ROS node: the ``arrange`` service and action, progress and fault topics.

A thin adapter (see ``tube_exec.arrange`` for the logic): it reads and validates its
configuration once, wires vision and the planner daemon through their ROS services, runs the
move executor in this process (EGM and CAN sockets), and publishes what happens.

Interfaces (names are part of the product):
- service ``/tube_exec/arrange`` (``tube_arrange/Arrange``): blocks until the job ends.
- action ``/tube_exec/arrange_action`` (``tube_arrange/ArrangeAction``): feedback and cancel.
- topic ``/tube_exec/progress`` (``tube_arrange/ArrangeProgress``), latched.
- topic ``/tube_exec/faults`` (``tube_arrange/Fault``).
- service ``/tube_exec/capture_goal`` (``tube_arrange/CaptureGoal``): read a goal pattern from a
  rack under the sensor, for ``goal_pattern: from_rack`` (or the name given).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path
from typing import Any, Mapping

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError, TubeError
from tube_exec.arrange import (
    ArrangeJob,
    ArrangeReport,
    ArrangeRequest,
    ArrangeSettings,
    Observation,
    PlanReply,
    observation_after,
)
from tube_exec.conversions import (
    goals_to_yaml,
    joints_after,
    move_to_msg,
    moves_from_msgs,
    observation_from_state_yaml,
)
from tube_exec.goals import CapturedGoals, GoalError, goal_from_rows, load_named_goals
from tube_exec.markers import ExecMarkers
from tube_exec.tube_log import TubeLog

__all__ = ["main", "load_arrange_config", "ArrangeConfig"]


class ArrangeConfig:
    """``config/arrange.yaml``, validated once."""

    def __init__(self, raw: Mapping[str, Any], source: str) -> None:
        if not isinstance(raw, dict):
            raise ConfigError(source, "expected a mapping")
        a = raw.get("arrange") or {}
        s = raw.get("services") or {}
        self.settings = ArrangeSettings(
            max_replans=int(require_number(a, "max_replans", "arrange", minimum=0, maximum=100, integer=True)),
            max_rescans=int(require_number(a, "max_rescans", "arrange", minimum=0, maximum=10, integer=True)),
            verify_every_move=bool(a.get("verify_every_move", False)),
            plan_ahead=_flag(a, "plan_ahead", source),
        )
        self.tube_log = Path(str(a.get("tube_log", "runs/tube_log.jsonl")))
        self.captured_goals = Path(str(a.get("captured_goals", "runs/captured_goals.yaml")))
        self.srv_recognise = str(s.get("recognise", "/tube_vision/recognise"))
        self.srv_plan = str(s.get("plan", "/tube_planner/plan"))
        self.srv_report = str(s.get("report_failure", "/tube_planner/report_failure"))
        self.wait_s = require_number(s, "wait_s", "services", minimum=0.0, maximum=600.0)


def _flag(section: Mapping[str, Any], key: str, source: str) -> bool:
    value = section.get(key)
    if not isinstance(value, bool):
        raise ConfigError(source, f"arrange.{key} must be true or false, got {value!r}")
    return value


def load_arrange_config(path: Path | None = None) -> ArrangeConfig:
    path = Path(path) if path is not None else config_dir() / "arrange.yaml"
    return ArrangeConfig(load_yaml(path), str(path))


class RosPerception:
    """Perception through ``/tube_vision/recognise``."""

    def __init__(self, rospy: Any, name: str) -> None:
        from tube_arrange.srv import Recognise

        self._rospy = rospy
        self._name = name
        self._proxy = rospy.ServiceProxy(name, Recognise)

    def recognise(self) -> Observation:
        try:
            resp = self._proxy()
        except (self._rospy.ServiceException, self._rospy.ROSException) as exc:
            return Observation(ok=False, message=f"vision service {self._name} failed: {exc}")
        return observation_from_state_yaml(resp.ok, resp.message, resp.state_yaml)


class RosPlanner:
    """The planner daemon through ``/tube_planner/plan`` and ``/tube_planner/report_failure``.

    A daemon that died or restarts shows as a failed call: the planner waits up to ``wait_s`` for
    the service to come back and tries once more before it reports the failure.
    """

    def __init__(self, rospy: Any, plan_name: str, report_name: str, wait_s: float, joint_state_fn) -> None:
        from tube_arrange.msg import PlannedMove
        from tube_arrange.srv import PlanArrangement, ReportFailure

        self._rospy = rospy
        self._plan_name = plan_name
        self._report_name = report_name
        self._wait_s = wait_s
        self._plan = rospy.ServiceProxy(plan_name, PlanArrangement)
        self._report = rospy.ServiceProxy(report_name, ReportFailure)
        self._planned_move = PlannedMove
        self._joint_state_fn = joint_state_fn

    def plan(self, obs: Observation, goals, arm_policy: str) -> PlanReply:
        return self._call(self._plan, obs, goals, arm_policy, self._joint_state_fn(), incremental=False)

    def plan_first(self, obs: Observation, goals, arm_policy: str) -> PlanReply:
        return self._call(self._plan, obs, goals, arm_policy, self._joint_state_fn(), incremental=True)

    def plan_after(self, obs: Observation, goals, arm_policy: str, done) -> PlanReply:
        """The plan from where ``done`` leaves racks and arms (called from the planning-ahead
        thread: it has a service proxy of its own)."""
        from tube_arrange.srv import PlanArrangement

        try:
            after = observation_after(obs, tuple(done))
            js = self._joint_state_fn()
            js.position = joints_after(list(js.name), list(js.position), tuple(done))
        except TubeError as exc:
            return PlanReply("failed", f"cannot plan ahead: {exc}")
        proxy = self._rospy.ServiceProxy(self._plan_name, PlanArrangement)
        return self._call(proxy, after, goals, arm_policy, js, incremental=False)

    def _call(self, proxy, obs: Observation, goals, arm_policy: str, joint_state, incremental: bool) -> PlanReply:
        rospy = self._rospy
        for attempt in (0, 1):
            try:
                resp = proxy(
                    state_yaml=obs.state_yaml,
                    goal_yaml=goals_to_yaml(goals),
                    joint_state=joint_state,
                    arm_policy=arm_policy,
                    incremental=incremental,
                )
                more = 0
                if incremental and resp.status == "solved":
                    try:
                        more = len(json.loads(resp.plan_json).get("remaining") or ())
                    except (ValueError, AttributeError):
                        more = 0
                return PlanReply(resp.status, resp.reason, moves_from_msgs(resp.moves), more)
            except (rospy.ServiceException, rospy.ROSException) as exc:
                if attempt == 1:
                    return PlanReply("failed", f"planner daemon {self._plan_name} not reachable: {exc}")
                try:
                    rospy.wait_for_service(self._plan_name, timeout=self._wait_s)
                except rospy.ROSException:
                    return PlanReply(
                        "failed", f"planner daemon {self._plan_name} did not come back within {self._wait_s:.0f} s"
                    )
            except TubeError as exc:
                return PlanReply("failed", f"planner daemon returned a malformed plan: {exc}")
        return PlanReply("failed", "unreachable")

    def report_failure(self, obs: Observation, move, failure: str, cause: str) -> None:
        try:
            self._report(state_yaml=obs.state_yaml, move=move_to_msg(move, self._planned_move),
                         failure=failure, cause=cause)
        except (self._rospy.ServiceException, self._rospy.ROSException) as exc:
            self._rospy.logwarn("could not report the failure to the planner daemon: %s", exc)


class ExecNode:
    """Wires the arrange job to ROS."""

    def __init__(self, rospy: Any, cfg: ArrangeConfig, executor: Any) -> None:
        import actionlib
        from tube_arrange.msg import ArrangeAction, ArrangeFeedback, ArrangeProgress, ArrangeResult, Fault
        from tube_arrange.srv import Arrange, ArrangeResponse, CaptureGoal, CaptureGoalResponse

        self._rospy = rospy
        self._cfg = cfg
        self._executor = executor
        self._busy = threading.Lock()
        self._msg = dict(Progress=ArrangeProgress, Fault=Fault, Feedback=ArrangeFeedback,
                         Result=ArrangeResult, Response=ArrangeResponse, Capture=CaptureGoalResponse)
        self._captured = CapturedGoals(cfg.captured_goals)
        self._job_id = ""
        self._feedback_fn = None
        self._progress_pub = rospy.Publisher("/tube_exec/progress", ArrangeProgress, queue_size=20, latch=True)
        self._fault_pub = rospy.Publisher("/tube_exec/faults", Fault, queue_size=20)
        self._perception = RosPerception(rospy, cfg.srv_recognise)
        self._markers = ExecMarkers(rospy)  # the plan in rviz, the current move highlighted
        self._planner = self._markers.watch_planner(
            RosPlanner(rospy, cfg.srv_plan, cfg.srv_report, cfg.wait_s, executor.joint_state_msg))
        self._log = TubeLog(cfg.tube_log)
        self._srv = rospy.Service("/tube_exec/arrange", Arrange, self._on_service)
        self._capture_srv = rospy.Service("/tube_exec/capture_goal", CaptureGoal, self._on_capture)
        self._action = actionlib.SimpleActionServer(
            "/tube_exec/arrange_action", ArrangeAction, execute_cb=self._on_action, auto_start=False
        )
        self._action.start()
        self._publish_progress("idle", -1, 0, 0, "ready")

    # -- publishing -------------------------------------------------------------------------
    def _publish_progress(self, phase: str, k: int, n: int, n_replans: int, message: str) -> None:
        m = self._msg["Progress"](stamp=self._rospy.Time.now(), job_id=self._job_id, phase=phase,
                                  move_index=k, n_moves=n, n_replans=n_replans, message=message)
        self._progress_pub.publish(m)
        self._markers.on_progress(phase, k, n)
        if phase == "recover":
            name, _, cause = message.partition(": ")
            self._fault_pub.publish(self._msg["Fault"](stamp=m.stamp, name=name, arm="", move_index=k, cause=cause))
        if self._feedback_fn is not None:
            self._feedback_fn(phase, k, n, n_replans, message)
        self._rospy.loginfo("[%s] %s %d/%d: %s", phase, self._job_id, k + 1, n, message)

    # -- jobs ---------------------------------------------------------------------------------
    def _run(self, req: ArrangeRequest, cancel: threading.Event) -> ArrangeReport:
        named = load_named_goals()
        named.update(self._captured.load())  # patterns read from racks (from_rack, ...)
        job = ArrangeJob(self._perception, self._planner, self._executor, self._log,
                         self._cfg.settings, named_goals=named, progress=self._publish_progress)
        return job.run(req, cancel)

    def _on_service(self, req):
        resp_cls = self._msg["Response"]
        if not self._busy.acquire(blocking=False):
            return resp_cls(success=False, message="busy: another arrange job is running; call again when it ends")
        try:
            report = self._run(ArrangeRequest(req.goal_pattern, req.arm_policy or "both", req.dry_run),
                               threading.Event())
        finally:
            self._busy.release()
        return resp_cls(**_report_fields(report))

    def _on_capture(self, req):
        resp = self._msg["Capture"]
        name = req.name or "from_rack"
        if not self._busy.acquire(blocking=False):
            return resp(ok=False, message="busy: an arrange job is running; capture the goal when it ends")
        try:
            obs = self._perception.recognise()
            if not obs.ok:
                return resp(ok=False, message=f"recognition failed: {obs.message}")
            if len(obs.racks) != 1:
                return resp(ok=False, message=f"place exactly one goal rack under the sensor (seen: "
                                              f"{', '.join(sorted(obs.racks)) or 'none'})")
            (rows,) = obs.racks.values()
            try:
                goal = goal_from_rows(tuple(rows))
                self._captured.save(name, goal)
            except GoalError as exc:
                return resp(ok=False, message=str(exc))
            text = ";".join(goal)
            self._rospy.loginfo("captured goal %s: %s", name, text)
            return resp(ok=True, message=f"goal {name!r} captured; arrange with goal_pattern: {name}", goal=text)
        finally:
            self._busy.release()

    def _on_action(self, goal) -> None:
        if not self._busy.acquire(blocking=False):
            self._action.set_aborted(self._msg["Result"](success=False, message="busy: another arrange job is running"))
            return
        cancel = threading.Event()
        stop_watch = threading.Event()

        def watch() -> None:
            while not stop_watch.wait(0.05):
                if self._action.is_preempt_requested():
                    cancel.set()
                    return

        def feedback(phase, k, n, n_replans, message) -> None:
            self._action.publish_feedback(self._msg["Feedback"](phase=phase, move_index=k, n_moves=n,
                                                                n_replans=n_replans, message=message))

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        self._feedback_fn = feedback
        try:
            report = self._run(ArrangeRequest(goal.goal_pattern, goal.arm_policy or "both", goal.dry_run), cancel)
        finally:
            self._feedback_fn = None
            stop_watch.set()
            self._busy.release()
        result = self._msg["Result"](**_report_fields(report))
        if cancel.is_set():
            self._action.set_preempted(result, report.message)
        elif report.success:
            self._action.set_succeeded(result, report.message)
        else:
            self._action.set_aborted(result, report.message)


def _report_fields(r: ArrangeReport) -> dict[str, Any]:
    return dict(success=r.success, message=r.message, n_moves=r.n_moves, n_replans=r.n_replans,
                faults=list(r.faults), final_state_yaml=r.final_state_yaml, elapsed_s=r.elapsed_s)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tube-exec", description="The real-time executive and arrange flow.")
    parser.add_argument("--config", type=Path, default=None, help="arrange config (default config/arrange.yaml)")
    args, _ros_args = parser.parse_known_args(argv)
    try:
        cfg = load_arrange_config(args.config)
        from tube_exec.cell_executor import build_executor  # the EGM + CAN executor of this cell

        executor = build_executor()
    except TubeError as exc:
        print(f"tube-exec: {exc}", file=sys.stderr)
        return 2
    import rospy

    rospy.init_node("tube_exec", disable_signals=False)
    try:
        executor.start(rospy)
        ExecNode(rospy, cfg, executor)
        rospy.spin()
    finally:
        executor.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
