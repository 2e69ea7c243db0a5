"""Fault injection into the simulated cell (``/yumi_sim/inject_fault``), ROS-free.

A cell component: :meth:`FaultInjector.schedule` (any thread) arms a fault, the executive's
progress (:meth:`FaultInjector.on_move_started`, fed from ``/tube_exec/progress``) says when a
move starts, and :meth:`FaultInjector.tick` (the world's thread, every 4 ms) fires armed faults
when their condition holds. ``at_move`` counts the move attempts of the current arrange job from
0, re-plans included; ``-1`` fires now.

Kinds (DESIGN.md's fault table) and their parameters (all optional):

========== =================================================================================
overload    motor supervision trips on the arm that is moving, ``delay_s`` (default 1.0) after
            the move starts (as the seed's overload: the controller stops, backs off, ends EGM).
slip        the tube slips from the fingers ``delay_s`` (default 0.15) after it is gripped
            (while it is pulled out of its hole, so it falls back in).
rack_shift  the rack ``rack`` (default: the first) is pushed by ``dx_m``, ``dy_m`` (0.012, 0.008)
            and turned by ``dyaw_deg`` (2.0) when the move starts, tubes and all.
egm_loss    ``n`` (default 10) EGM datagrams are lost in both directions on the moving arm,
            ``delay_s`` (0.5) after the move starts: the executive holds and resumes.
egm_timeout the controller of the moving arm stops hearing the executive for ``duration_s``
            (1.5) ``delay_s`` (0.5) after the move starts: longer than the comm timeout.
can_silence the gripper bus falls silent for ``duration_s`` (1.0), ``delay_s`` (0.3) after start.
can_mute    from the next grip command of the move on (by ``arm``, default whichever grips first),
            that gripper's frames are lost for ``duration_s`` (1.0) while it still obeys: the
            fingers close on the tube, the acknowledgement never comes (the executive must not
            assume empty fingers).
misdetect   the next ``scans`` (1) point clouds show a phantom tube cap of type ``type`` ('1')
            in an empty hole (seeded choice, or ``hole: [row, col]``) of rack ``rack``.
========== =================================================================================
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
import yaml

from tube_common.errors import TubeError
from tube_common.plan import Arm

__all__ = ["FAULT_KINDS", "FaultInjector", "FaultEvent", "parse_params"]

FAULT_KINDS = ("overload", "slip", "rack_shift", "egm_loss", "egm_timeout", "can_silence", "can_mute", "misdetect")

_PARAMS: dict[str, dict[str, Any]] = {
    "overload": {"delay_s": 1.0, "arm": None},
    "slip": {"delay_s": 0.15, "arm": None},
    "rack_shift": {"rack": None, "dx_m": 0.012, "dy_m": 0.008, "dyaw_deg": 2.0},
    "egm_loss": {"n": 10, "delay_s": 0.5, "arm": None},
    "egm_timeout": {"duration_s": 1.5, "delay_s": 0.5, "arm": None},
    "can_silence": {"duration_s": 1.0, "delay_s": 0.3},
    "can_mute": {"duration_s": 1.0, "arm": None},
    "misdetect": {"scans": 1, "type": "1", "rack": None, "hole": None, "seed": 0},
}


def parse_params(kind: str, params_yaml: str) -> dict[str, Any]:
    """Validate a fault's kind and parameters; returns them with defaults filled in.

    Raises:
        TubeError: unknown kind, malformed YAML, unknown parameter or a bad value; the message
            names it and lists what is accepted.
    """
    if kind not in _PARAMS:
        raise TubeError(f"unknown fault kind {kind!r}; kinds: {', '.join(FAULT_KINDS)}")
    try:
        raw = yaml.safe_load(params_yaml) if params_yaml and params_yaml.strip() else {}
    except yaml.YAMLError:
        raise TubeError(f"params_yaml of {kind} does not parse as YAML") from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise TubeError(f"params_yaml of {kind} must be a mapping, e.g. '{{delay_s: 0.5}}'")
    out = dict(_PARAMS[kind])
    for key, value in raw.items():
        if key not in out:
            raise TubeError(f"{kind} has no parameter {key!r}; parameters: {', '.join(sorted(out))}")
        out[key] = value
    for key, value in out.items():
        if key in ("delay_s", "duration_s", "dx_m", "dy_m", "dyaw_deg"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise TubeError(f"{kind}.{key} must be a finite number, got {value!r}")
            if key in ("delay_s", "duration_s") and value < 0:
                raise TubeError(f"{kind}.{key} must be >= 0, got {value!r}")
        if key in ("n", "scans") and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise TubeError(f"{kind}.{key} must be a whole number >= 1, got {value!r}")
        if key == "arm" and value is not None and value not in ("left", "right"):
            raise TubeError(f"{kind}.arm must be left or right, got {value!r}")
        if key == "type" and (not isinstance(value, (str, int)) or str(value) not in "123456789" or len(str(value)) != 1):
            raise TubeError(f"{kind}.type must be a tube type character 1-9, got {value!r}")
        if key == "hole" and value is not None and not (
            isinstance(value, (list, tuple)) and len(value) == 2 and all(isinstance(v, int) for v in value)
        ):
            raise TubeError(f"{kind}.hole must be [row, col], got {value!r}")
    if "type" in out:
        out["type"] = str(out["type"])
    return out


@dataclass
class _Armed:
    kind: str
    at_move: int
    params: dict[str, Any]
    started_at_s: float | None = None  # sim time when its move started (or when armed for -1)
    held_since_s: float | None = None
    arm: Arm | None = None


@dataclass(frozen=True)
class FaultEvent:
    """A fault that fired: what, when [s of simulation time], and on what."""

    kind: str
    sim_time_s: float
    detail: str


class FaultInjector:
    """Schedules and fires faults in the simulated cell.

    Args:
        world: the :class:`yumi_sim.world.SimWorld`.
        egm: the EGM controller emulator of each arm (``inject_overload``, ``drop_packets``).
        gripper_bridge: the CAN gripper bridge (``silence``).
        cloud_phantom: optional function ``(rack, row, col, type_char) -> (N, 3) points in the
            world frame`` that makes the points of a phantom tube cap (for ``misdetect``).
    """

    def __init__(self, world: Any, egm: Mapping[Arm, Any], gripper_bridge: Any,
                 cloud_phantom: Callable[[str, int, int, str], np.ndarray] | None = None) -> None:
        self._world = world
        self._egm = dict(egm)
        self._bridge = gripper_bridge
        self._phantom = cloud_phantom
        self._lock = threading.Lock()
        self._armed: list[_Armed] = []
        self._job_id = ""
        self._moves_started = -1
        self._move_started_pending = False
        self._misdetect: list[tuple[int, np.ndarray]] = []  # (scans left, world points)
        self.events: list[FaultEvent] = []

    # -- any thread ---------------------------------------------------------------------------
    def schedule(self, kind: str, at_move: int, params_yaml: str = "") -> str:
        """Arm a fault; returns a one-line description. Raises :class:`TubeError` on bad input."""
        params = parse_params(kind, params_yaml)
        if isinstance(at_move, bool) or not isinstance(at_move, int) or at_move < -1:
            raise TubeError(f"at_move must be -1 (now) or a move index >= 0, got {at_move!r}")
        if params.get("rack") is not None and params["rack"] not in self._rack_names():
            raise TubeError(f"{kind}.rack {params['rack']!r} is not in the scene ({', '.join(self._rack_names())})")
        with self._lock:
            self._armed.append(_Armed(kind, at_move, params))
        when = "now" if at_move < 0 else f"when move {at_move} starts"
        return f"{kind} armed, fires {when}"

    def on_move_started(self, job_id: str) -> None:
        """The executive started a move of job ``job_id`` (from ``/tube_exec/progress``)."""
        with self._lock:
            if job_id != self._job_id:
                self._job_id = job_id
                self._moves_started = -1
            self._moves_started += 1
            self._move_started_pending = True

    def take_phantom_points(self) -> np.ndarray | None:
        """Points (world frame) to add to the next scan, or None (called by the cloud service)."""
        with self._lock:
            if not self._misdetect:
                return None
            left, pts = self._misdetect[0]
            if left <= 1:
                self._misdetect.pop(0)
            else:
                self._misdetect[0] = (left - 1, pts)
            return pts

    def close(self) -> None:
        """Disarm everything (the cell is shutting down)."""
        with self._lock:
            self._armed.clear()
            self._misdetect.clear()

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._armed)

    # -- the world's thread -------------------------------------------------------------------
    def _rack_names(self) -> list[str]:
        return [r.name for r in self._world.scene.racks]

    def _moving_arm(self) -> Arm | None:
        speeds = {arm: float(np.max(np.abs(self._world.arm_dq_rad_s(arm)))) for arm in Arm}
        arm = max(speeds, key=speeds.get)
        return arm if speeds[arm] > 0.02 else None

    def tick(self, sim_time_s: float) -> None:
        """Fire what is due. Cheap when nothing is armed."""
        if not self._armed:
            return
        with self._lock:
            started = self._move_started_pending
            self._move_started_pending = False
            current = self._moves_started
            fired: list[_Armed] = []
            for f in self._armed:
                if f.started_at_s is None:
                    if f.at_move < 0 or (started and current == f.at_move):
                        f.started_at_s = sim_time_s
                    else:
                        continue
                if self._fire(f, sim_time_s):
                    fired.append(f)
            for f in fired:
                self._armed.remove(f)

    def _event(self, kind: str, t: float, detail: str) -> None:
        self.events.append(FaultEvent(kind, t, detail))

    def _fire(self, f: _Armed, t: float) -> bool:
        p = f.params
        elapsed = t - (f.started_at_s or t)
        if f.kind in ("overload", "egm_loss", "egm_timeout"):
            if elapsed < p["delay_s"]:
                return False
            arm = Arm(p["arm"]) if p.get("arm") else self._moving_arm()
            if arm is None:
                return False  # wait until an arm moves
            ctl = self._egm[arm]
            if f.kind == "overload":
                ctl.inject_overload()
                self._event(f.kind, t, f"motor supervision tripped on the {arm.value} arm")
            elif f.kind == "egm_loss":
                ctl.drop_packets(int(p["n"]))
                self._event(f.kind, t, f"{p['n']} EGM datagrams lost each way on the {arm.value} arm")
            else:
                n = int(math.ceil(p["duration_s"] / 0.004))
                ctl.drop_packets(n, incoming=True, outgoing=False)
                self._event(f.kind, t, f"{arm.value} controller deaf for {p['duration_s']} s")
            return True
        if f.kind == "slip":
            arms = [Arm(p["arm"])] if p.get("arm") else list(Arm)
            for arm in arms:
                if self._world.held_tube(arm) is not None:
                    if f.held_since_s is None:
                        f.held_since_s = t
                        f.arm = arm
                    break
            if f.held_since_s is None or t - f.held_since_s < p["delay_s"]:
                return False
            tube = self._world.release_grasp(f.arm)
            self._event(f.kind, t, f"tube {tube} slipped from the {f.arm.value} fingers")
            return True
        if f.kind == "rack_shift":
            name = p["rack"] or self._rack_names()[0]
            xyz, rpy = self._world.rack_pose_world(name)
            new_xyz = (xyz[0] + p["dx_m"], xyz[1] + p["dy_m"], xyz[2])
            new_rpy = (rpy[0], rpy[1], rpy[2] + math.radians(p["dyaw_deg"]))
            self._world.set_rack_pose_world(name, new_xyz, new_rpy)
            self._event(f.kind, t, f"rack {name} pushed by ({p['dx_m']}, {p['dy_m']}) m, {p['dyaw_deg']} deg")
            return True
        if f.kind == "can_silence":
            if elapsed < p["delay_s"]:
                return False
            self._bridge.silence(float(p["duration_s"]))
            self._event(f.kind, t, f"gripper bus silent for {p['duration_s']} s")
            return True
        if f.kind == "can_mute":
            from tube_exec.gripper.codec import Opcode

            arm = Arm(p["arm"]) if p.get("arm") else None
            self._bridge.mute_from_next(Opcode.GRIP, float(p["duration_s"]), arm)
            who = "either gripper's" if arm is None else f"the {arm.value} gripper's"
            self._event(f.kind, t, f"{who} frames lost for {p['duration_s']} s from its next grip command on")
            return True
        if f.kind == "misdetect":
            if self._phantom is None:
                self._event(f.kind, t, "no phantom maker configured; nothing injected")
                return True
            name = p["rack"] or self._rack_names()[0]
            hole = p["hole"]
            if hole is None:
                gt = self._world.ground_truth()
                rack = next(r for r in gt["racks"] if r["name"] == name)
                state = rack["state"]  # a tuple of rows from the world, or problem-format text
                lines = state.splitlines() if isinstance(state, str) else list(state)
                rows = ["".join(line.split()) for line in lines if line.strip()]
                empty = [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch == "."]
                if not empty:
                    self._event(f.kind, t, f"rack {name} has no empty hole; nothing injected")
                    return True
                rng = np.random.default_rng(int(p["seed"]))
                hole = empty[int(rng.integers(len(empty)))]
            pts = self._phantom(name, int(hole[0]), int(hole[1]), p["type"])
            self._misdetect.append((int(p["scans"]), pts))
            self._event(f.kind, t, f"phantom type {p['type']} tube in {name}[{hole[0]},{hole[1]}] "
                                   f"for {p['scans']} scan(s)")
            return True
        raise TubeError(f"unknown fault kind {f.kind!r}")  # schedule() validated it
