"""Test helpers: a small kinematic finger model (typed as ``yumi_sim.can_gripper.FingerWorld``)
and a real-time loop that steps a world and ticks the CAN bridge like the simulator's cell does.

The kinematic model is what the grippers see of the world while ``yumi_sim.world.SimWorld``
is not available; the integration tests use the real world when it is importable.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from tube_common.plan import Arm

DT_S = 0.004  # [s] the cell's control period


class KinematicFingers:
    """Fingers that move at a constant speed and stop on a tube placed between them.

    Args:
        speed_mps: opening rate [m/s].
        opening_m: initial opening per arm [m].
    """

    def __init__(self, speed_mps: float = 0.1, opening_m: float = 0.03) -> None:
        self.speed_mps = speed_mps
        self.opening = {arm: opening_m for arm in Arm}
        self.target = {arm: opening_m for arm in Arm}
        self.max_force = {arm: 20.0 for arm in Arm}
        self.tube: dict[Arm, tuple[str, float] | None] = {arm: None for arm in Arm}
        self.commands: list[tuple[Arm, float, float]] = []
        self.frozen = {arm: False for arm in Arm}  # a blocked finger drive

    def place_tube(self, arm: Arm, name: str, diameter_m: float) -> None:
        self.tube[arm] = (name, diameter_m)

    def remove_tube(self, arm: Arm) -> None:
        self.tube[arm] = None

    # FingerWorld
    def finger_opening_m(self, arm: Arm) -> float:
        return self.opening[arm]

    def command_fingers(self, arm: Arm, opening_m: float, max_force_n: float) -> None:
        self.commands.append((arm, opening_m, max_force_n))
        self.target[arm], self.max_force[arm] = opening_m, max_force_n

    def finger_contact_force_n(self, arm: Arm) -> float:
        tube = self.tube[arm]
        if tube is None or self.opening[arm] > tube[1] + 1e-9 or self.target[arm] >= tube[1]:
            return 0.0
        return self.max_force[arm]

    def held_tube(self, arm: Arm) -> str | None:
        tube = self.tube[arm]
        return tube[0] if tube is not None and self.finger_contact_force_n(arm) > 0.0 else None

    def step(self) -> None:
        for arm in Arm:
            if self.frozen[arm]:
                continue
            lo = 0.0
            tube = self.tube[arm]
            if tube is not None and self.opening[arm] >= tube[1]:
                lo = tube[1]
            goal = min(max(self.target[arm], lo), 0.05)
            delta = goal - self.opening[arm]
            step = self.speed_mps * DT_S
            self.opening[arm] += max(-step, min(step, delta))


class CellLoop:
    """Step ``world`` and tick ``bridge`` every 4 ms in a thread, on absolute deadlines.

    Anything the world thread must do (placing tubes, injecting faults) goes through
    :meth:`call`, which runs it between two ticks.
    """

    def __init__(self, world, bridge, before_step: Callable[[], None] | None = None) -> None:
        self.world = world
        self.bridge = bridge
        self.before_step = before_step  # run in the loop thread before every world step
        self.sim_time_s = 0.0
        self._calls: list[tuple[Callable[[], object], threading.Event, list]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="cell-loop", daemon=True)

    def __enter__(self) -> "CellLoop":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        if self.error is not None:
            raise self.error

    def call(self, fn: Callable[[], object], timeout_s: float = 5.0) -> object:
        done, box = threading.Event(), []
        with self._lock:
            self._calls.append((fn, done, box))
        if not done.wait(timeout_s):
            raise TimeoutError("cell loop did not run the call")
        return box[0] if box else None

    def run_for(self, sim_s: float, timeout_s: float = 30.0) -> None:
        """Wait until the simulation has advanced ``sim_s`` seconds."""
        end = self.sim_time_s + sim_s
        deadline = time.monotonic() + timeout_s
        while self.sim_time_s < end:
            if time.monotonic() > deadline:
                raise TimeoutError("cell loop too slow")
            time.sleep(0.005)

    def _run(self) -> None:
        next_s = time.monotonic()
        try:
            while not self._stop.is_set():
                with self._lock:
                    calls, self._calls = self._calls, []
                for fn, done, box in calls:
                    box.append(fn())
                    done.set()
                if self.before_step is not None:
                    self.before_step()
                self.world.step()
                self.sim_time_s += DT_S
                if self.bridge.closed:
                    break  # a test closed the bridge on purpose
                self.bridge.tick(self.sim_time_s)
                next_s += DT_S
                delay = next_s - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.1:
                    next_s = time.monotonic()  # fell far behind (busy machine): do not race
        except BaseException as exc:  # surfaced by __exit__
            self.error = exc


def relaxed_config(base, port: int):
    """``base`` pointed at ``port``, with the watchdog and acknowledgement timeouts at 1 s, so
    that a starved test machine (2 cores shared by many test runs) does not trip them by accident."""
    import dataclasses

    timing = dataclasses.replace(base.timing, heartbeat_timeout_s=1.0, ack_timeout_s=1.0)
    return dataclasses.replace(base, bus=dataclasses.replace(base.bus, port=port), timing=timing)
