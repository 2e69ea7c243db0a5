"""The executive's rviz markers on ``/tube_exec/markers``: the plan being run, move by move.

The ROS-free core (:func:`move_endpoints`, :func:`build_exec_markers`) turns the current plan and
the latest progress into plain :class:`ExecMarker` values; :class:`ExecMarkers` is the thin ROS
adapter that converts them to a ``visualization_msgs/MarkerArray`` and publishes it (latched)
only when it changed.

What an operator sees (all in the world frame):
- ``exec_moves``: one arrow per planned move, id = move index, from above the pick to above the
  place. Moves already done are dimmed grey, the current move is thick and yellow (red once it
  faulted; a faulted move stays red until the next plan), the moves still to run are drawn in
  their arm's colour (left blue, right orange).
- ``exec_current``: for the current move, a sphere at the pick (id 0) and one at the place (id 1), and a text label above the place (id 2): ``move k/n <type> <from> -> <to>``.
- ``exec_status``: one text (id 0) on the table in front of the rack: job phase and progress.

Every array starts with a ``DELETEALL`` marker, so that markers of an earlier plan never linger;
namespaces and ids are stable, so rviz updates markers in place.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tube_common.errors import TubeError
from tube_common.plan import Arm, GripperStep, JointPathStep, MovePlan

__all__ = [
    "RGBA",
    "ExecMarker",
    "MoveEndpoints",
    "PlanProgress",
    "PHASES",
    "ARM_RGBA",
    "CURRENT_RGBA",
    "DONE_RGBA",
    "FAULT_RGBA",
    "move_endpoints",
    "build_exec_markers",
    "ExecMarkers",
]

RGBA = tuple[float, float, float, float]
XYZ = tuple[float, float, float]

#: Pending moves, per arm (the planner's arm colours).
ARM_RGBA: Mapping[Arm, RGBA] = {Arm.LEFT: (0.15, 0.4, 0.95, 0.9), Arm.RIGHT: (0.95, 0.45, 0.1, 0.9)}
#: The move being executed.
CURRENT_RGBA: RGBA = (1.0, 0.9, 0.0, 1.0)
#: A move that is done.
DONE_RGBA: RGBA = (0.6, 0.6, 0.6, 0.25)
#: The current move once it faulted (phase ``recover``).
FAULT_RGBA: RGBA = (1.0, 0.1, 0.1, 1.0)
_TEXT_RGBA: RGBA = (1.0, 1.0, 1.0, 1.0)

#: Phases of ``tube_arrange/ArrangeProgress`` (``tube_exec.arrange``).
PHASES = ("idle", "recognise", "plan", "execute", "verify", "recover", "done", "failed")

_ARROW_LIFT_M = 0.05  # [m] arrows run this far above the grasp points, clear of the tube tops
_SHAFT_M = 0.004  # [m] arrow shaft diameter, pending and done moves
_SHAFT_CURRENT_M = 0.009  # [m] arrow shaft diameter, the current move
_SPHERE_M = 0.02  # [m] diameter of the pick / place spheres
_LABEL_M = 0.016  # [m] text height of the current move's label
_LABEL_LIFT_M = 0.10  # [m] the label floats this far above the place point
_STATUS_M = 0.022  # [m] text height of the status line


@dataclass(frozen=True)
class ExecMarker:
    """One marker, ROS-free.

    Attributes:
        ns, marker_id: stable namespace and id (``delete_all`` uses ``""`` and 0).
        kind: ``delete_all``, ``arrow`` (two points: tail, head), ``sphere`` or ``text``.
        points: (x, y, z) points [m], world frame; a sphere and a text use the first as centre.
        rgba: colour, each channel 0..1.
        scale_m: arrow shaft diameter, sphere diameter or text height [m].
        text: the label of a ``text`` marker.
    """

    ns: str
    marker_id: int
    kind: str
    points: tuple[XYZ, ...] = ()
    rgba: RGBA = (1.0, 1.0, 1.0, 1.0)
    scale_m: float = 0.01
    text: str = ""


@dataclass(frozen=True)
class MoveEndpoints:
    """Where one move takes its tube, as the TCP sees it.

    Attributes:
        pick_m: TCP position when the gripper closes on the tube [m], world frame.
        place_m: TCP position when the gripper opens to release it [m], world frame.
    """

    pick_m: XYZ
    place_m: XYZ


def move_endpoints(move: MovePlan, tcp_position_m: Callable[[Arm, Sequence[float]], XYZ]) -> MoveEndpoints:
    """The pick and place TCP positions of a move, from its own joint steps.

    The pick is the last waypoint of the moving arm before its ``grip`` gripper step, the place the
    last waypoint before the next ``open`` step of that gripper (the release).

    Args:
        move: a solved move.
        tcp_position_m: forward kinematics: ``(arm, q [rad], 7 values) -> (x, y, z)`` [m], world.

    Raises:
        TubeError: the move has no grip followed by a release of its arm, or no joint waypoint
            before either (not a pick-and-place).
    """
    last_q: tuple[float, ...] | None = None
    pick_q: tuple[float, ...] | None = None
    place_q: tuple[float, ...] | None = None
    for step in move.steps:
        if step.arm is not move.arm:
            continue
        if isinstance(step, JointPathStep):
            last_q = step.waypoints_rad[-1]
        elif isinstance(step, GripperStep):
            if step.command == "grip" and pick_q is None and last_q is not None:
                pick_q = last_q
            elif step.command == "open" and pick_q is not None and place_q is None and last_q is not None:
                place_q = last_q
    if pick_q is None or place_q is None:
        raise TubeError(
            f"move {move.from_hole} -> {move.to_hole}: no grip followed by a release of the "
            f"{move.arm.value} gripper after a joint path; cannot place its marker"
        )
    return MoveEndpoints(_xyz(tcp_position_m(move.arm, pick_q)), _xyz(tcp_position_m(move.arm, place_q)))


def _xyz(p: Sequence[float]) -> XYZ:
    return (float(p[0]), float(p[1]), float(p[2]))


def _lift(p: XYZ, dz_m: float) -> XYZ:
    return (p[0], p[1], p[2] + dz_m)


@dataclass(frozen=True)
class PlanProgress:
    """Where the executive is in the current plan, folded from its progress reports.

    Attributes:
        phase: the latest phase, one of :data:`PHASES`.
        current: index of the move being executed (or that just faulted), or -1.
        faulted: the current move faulted (phase ``recover``).
        n_done: how many moves of this plan were placed (moves ``0 .. n_done - 1``).
        failed: index of the last move of this plan that faulted, or -1 (stays until a new plan).
        n_moves: the latest report's number of moves.
    """

    phase: str = "idle"
    current: int = -1
    faulted: bool = False
    n_done: int = 0
    failed: int = -1
    n_moves: int = 0

    def advance(self, phase: str, move_index: int, n_moves: int) -> "PlanProgress":
        """The state after one more progress report (``tube_exec.arrange``'s ``progress`` callback).

        A move counts as done when the executive goes on from executing it to anything but a fault
        of that same move: the next move, ``verify`` or looking again.

        Raises:
            TubeError: ``phase`` is not one of :data:`PHASES`.
        """
        if phase not in PHASES:
            raise TubeError(f"unknown progress phase {phase!r}; expected one of {', '.join(PHASES)}")
        k = int(move_index)
        n_done = self.n_done
        same_move = k == self.current and phase in ("execute", "recover")
        if self.current >= 0 and not self.faulted and not same_move:
            n_done = max(n_done, self.current + 1)
        if phase == "execute" and k >= 0:
            return PlanProgress(phase, k, False, max(n_done, k), self.failed, n_moves)
        if phase == "recover" and k >= 0:
            return PlanProgress(phase, k, True, n_done, k, n_moves)
        if phase == "verify" and k >= 0:
            n_done = max(n_done, k + 1)
        return PlanProgress(phase, -1, False, n_done, self.failed, n_moves)


def build_exec_markers(
    moves: Sequence[MovePlan],
    endpoints: Sequence[MoveEndpoints],
    progress: PlanProgress,
    status_anchor_m: XYZ = (0.58, 0.0, 0.02),
) -> list[ExecMarker]:
    """The markers for a plan and the executive's progress through it.

    Args:
        moves: the plan being run (empty: only the status text).
        endpoints: per move, its pick and place points (see :func:`move_endpoints`); same length.
        progress: where the executive is (see :class:`PlanProgress`).
        status_anchor_m: where the status text floats [m], world frame.

    Returns:
        ``DELETEALL`` first, then ``exec_moves`` arrows (id = move index), the ``exec_current``
        markers when a move is current, and the ``exec_status`` text.

    Raises:
        TubeError: ``endpoints`` does not match ``moves``.
    """
    if len(endpoints) != len(moves):
        raise TubeError(f"{len(endpoints)} move endpoints for {len(moves)} moves")
    n = len(moves)
    current = progress.current if 0 <= progress.current < n else -1
    out = [ExecMarker("", 0, "delete_all")]
    for i, (m, e) in enumerate(zip(moves, endpoints)):
        tail, head = _lift(e.pick_m, _ARROW_LIFT_M), _lift(e.place_m, _ARROW_LIFT_M)
        if i == current:
            rgba, w = (FAULT_RGBA if progress.faulted else CURRENT_RGBA), _SHAFT_CURRENT_M
        elif i == progress.failed:
            rgba, w = FAULT_RGBA, _SHAFT_M
        elif i < progress.n_done:
            rgba, w = DONE_RGBA, _SHAFT_M
        else:
            rgba, w = ARM_RGBA[m.arm], _SHAFT_M
        out.append(ExecMarker("exec_moves", i, "arrow", (tail, head), rgba, w))
    if current >= 0:
        m, e = moves[current], endpoints[current]
        rgba = FAULT_RGBA if progress.faulted else CURRENT_RGBA
        out.append(ExecMarker("exec_current", 0, "sphere", (e.pick_m,), rgba, _SPHERE_M))
        out.append(ExecMarker("exec_current", 1, "sphere", (e.place_m,), rgba, _SPHERE_M))
        label = f"{current + 1}/{n}: {m.tube_type} {m.from_hole} -> {m.to_hole} ({m.arm.value})"
        if progress.faulted:
            label += " FAULT"
        out.append(ExecMarker("exec_current", 2, "text", (_lift(e.place_m, _LABEL_LIFT_M),), _TEXT_RGBA,
                              _LABEL_M, label))
    total = progress.n_moves if progress.n_moves > 0 else n
    if current >= 0:
        status = f"{progress.phase}: move {current + 1} of {total}"
    elif n:
        status = f"{progress.phase}: {min(progress.n_done, n)} of {n} moves done"
    else:
        status = progress.phase
    out.append(ExecMarker("exec_status", 0, "text", (status_anchor_m,), _TEXT_RGBA, _STATUS_M, status))
    return out


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


class _PlannerWatch:
    """A planner whose successful replies also go to :meth:`ExecMarkers.on_plan`."""

    def __init__(self, planner: Any, markers: "ExecMarkers") -> None:
        self._planner = planner
        self._markers = markers

    def plan(self, *args: Any, **kwargs: Any) -> Any:
        reply = self._planner.plan(*args, **kwargs)
        if getattr(reply, "status", "") == "solved":
            self._markers.on_plan(tuple(reply.moves))
        return reply

    def plan_first(self, *args: Any, **kwargs: Any) -> Any:
        reply = self._planner.plan_first(*args, **kwargs)
        if getattr(reply, "status", "") == "solved":
            self._markers.on_plan(tuple(reply.moves))
        return reply

    def plan_after(self, obs: Any, goals: Any, arm_policy: str, done: Sequence[MovePlan]) -> Any:
        reply = self._planner.plan_after(obs, goals, arm_policy, done)
        if getattr(reply, "status", "") == "solved":
            self._markers.extend_plan(tuple(done), tuple(reply.moves))
        return reply

    def __getattr__(self, name: str) -> Any:
        return getattr(self._planner, name)


class ExecMarkers:
    """Publishes the executive's markers on ``/tube_exec/markers`` (latched), on change only.

    Thread-safe: the arrange job calls :meth:`on_progress` from its own thread.

    Args:
        rospy: the ``rospy`` module (initialised node).
        frame_id: the fixed frame of every marker.
        topic: where to publish.
        urdf_path: the robot description for the TCP positions (default: the ``urdf`` entry of
            ``config/robot.yaml``, relative to the repository).

    Raises:
        ConfigError: the robot description cannot be read.
    """

    def __init__(self, rospy: Any, frame_id: str = "world", topic: str = "/tube_exec/markers",
                 urdf_path: Path | None = None) -> None:
        from visualization_msgs.msg import Marker, MarkerArray

        from tube_planner_daemon.kinematics import load_arm_kinematics

        if urdf_path is None:
            from tube_common.config import config_dir, load_yaml
            from tube_common.errors import ConfigError

            raw = load_yaml(config_dir() / "robot.yaml")
            rel = raw.get("urdf") if isinstance(raw, dict) else None
            if not isinstance(rel, str):
                raise ConfigError("robot.urdf", "missing (path of the URDF relative to the repository)")
            urdf_path = _repo_root() / rel
        self._kin = {arm: load_arm_kinematics(Path(urdf_path), arm) for arm in Arm}
        self._rospy = rospy
        self._frame_id = frame_id
        self._Marker, self._MarkerArray = Marker, MarkerArray
        self._pub = rospy.Publisher(topic, MarkerArray, queue_size=2, latch=True)
        self._lock = threading.Lock()
        self._moves: tuple[MovePlan, ...] = ()
        self._endpoints: tuple[MoveEndpoints, ...] = ()
        self._progress = PlanProgress()
        self._last: list[ExecMarker] | None = None

    def _tcp(self, arm: Arm, q_rad: Sequence[float]) -> XYZ:
        T = self._kin[arm].fk(q_rad)
        return _xyz(np.asarray(T)[:3, 3])

    def watch_planner(self, planner: Any) -> Any:
        """Wrap a planner (``.plan(...) -> PlanReply``) so that each solved plan calls :meth:`on_plan`."""
        return _PlannerWatch(planner, self)

    def _drawable(self, moves: Sequence[MovePlan]) -> tuple[list[MovePlan], list[MoveEndpoints]]:
        """The moves whose endpoints can be found, with them; the others are logged and left out."""
        kept, ends = [], []
        for m in moves:
            try:
                ends.append(move_endpoints(m, self._tcp))
                kept.append(m)
            except TubeError as exc:
                self._rospy.logwarn("tube_exec markers: %s", exc)
        return kept, ends

    def on_plan(self, moves: Sequence[MovePlan]) -> None:
        """A new plan: all its moves pending until progress says otherwise.

        A move whose endpoints cannot be found is logged and left out of the drawing.
        """
        kept, ends = self._drawable(moves)
        with self._lock:
            self._moves, self._endpoints = tuple(kept), tuple(ends)
            self._progress = PlanProgress("plan", n_moves=len(kept))
            self._publish_locked()

    def extend_plan(self, drawn: Sequence[MovePlan], more: Sequence[MovePlan]) -> None:
        """Moves planned ahead: appended to the plan drawn if that is still ``drawn`` and none of
        its moves faulted (else they are stale and left out); the progress is kept."""
        kept, ends = self._drawable(more)
        with self._lock:
            if tuple(self._moves) != tuple(drawn) or self._progress.failed >= 0 or self._progress.faulted:
                return
            self._moves = tuple(self._moves) + tuple(kept)
            self._endpoints = tuple(self._endpoints) + tuple(ends)
            self._progress = replace(self._progress, n_moves=len(self._moves))
            self._publish_locked()

    def on_progress(self, phase: str, move_index: int, n_moves: int) -> None:
        """A progress report (as on ``/tube_exec/progress``); publishes when the picture changes."""
        with self._lock:
            try:
                self._progress = self._progress.advance(phase, move_index, n_moves)
            except TubeError as exc:
                self._rospy.logwarn("tube_exec markers: %s", exc)
                return
            self._publish_locked()

    def clear(self) -> None:
        """Forget the plan and remove every executive marker from rviz."""
        with self._lock:
            self._moves, self._endpoints = (), ()
            self._progress = PlanProgress()
            self._last = [ExecMarker("", 0, "delete_all")]
            self._pub.publish(self._to_msg(self._last))

    def _publish_locked(self) -> None:
        specs = build_exec_markers(self._moves, self._endpoints, self._progress)
        if specs == self._last:
            return
        self._last = specs
        self._pub.publish(self._to_msg(specs))

    def _to_msg(self, specs: Sequence[ExecMarker]) -> Any:
        from geometry_msgs.msg import Point

        M = self._Marker
        stamp = self._rospy.Time.now()
        arr = self._MarkerArray()
        for s in specs:
            m = M()
            m.header.frame_id = self._frame_id
            m.header.stamp = stamp
            m.ns, m.id = s.ns, s.marker_id
            m.pose.orientation.w = 1.0
            if s.kind == "delete_all":
                m.action = M.DELETEALL
                arr.markers.append(m)
                continue
            m.action = M.ADD
            m.color.r, m.color.g, m.color.b, m.color.a = s.rgba
            if s.kind == "arrow":
                m.type = M.ARROW
                m.points = [Point(*p) for p in s.points]
                m.scale.x, m.scale.y, m.scale.z = s.scale_m, 2.5 * s.scale_m, 4.0 * s.scale_m
            elif s.kind == "sphere":
                m.type = M.SPHERE
                m.pose.position = Point(*s.points[0])
                m.scale.x = m.scale.y = m.scale.z = s.scale_m
            elif s.kind == "text":
                m.type = M.TEXT_VIEW_FACING
                m.pose.position = Point(*s.points[0])
                m.scale.z = s.scale_m
                m.text = s.text
            else:
                raise TubeError(f"marker kind {s.kind!r} has no rviz form")
            arr.markers.append(m)
        return arr
