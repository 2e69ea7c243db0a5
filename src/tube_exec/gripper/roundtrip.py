"""Measure gripper command round trips over the configured CAN bus; prints a markdown table.

Each sample is one STOP command (nothing moves, so the number is the protocol's, not the
fingers'): ``ack`` is send -> the status that echoes the command's seq, ``done`` is the call
-> the result (includes the gripper's 20 ms settle window). Both arms are measured one after
the other, then at the same time from two threads.

Usage:
    .venv/bin/python -m tube_exec.gripper.roundtrip                # a running cell (config/gripper.yaml)
    .venv/bin/python -m tube_exec.gripper.roundtrip --port 29536 --n 500
    .venv/bin/python -m tube_exec.gripper.roundtrip --with-sim     # start the simulated grippers here
    .venv/bin/python -m tube_exec.gripper.roundtrip --with-sim --busy   # ... with another core kept busy

``--with-sim`` runs ``yumi_sim.can_gripper.CanGripperBridge`` on ``yumi_sim.world.SimWorld``
in this process (a 4 ms real-time loop in a thread) and also measures how long the heartbeat
watchdog and a fault frame take to be detected.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import random
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from tube_common.errors import TubeError
from tube_common.plan import Arm
from tube_exec.gripper.client import CanGripper, GripperFault
from tube_exec.gripper.config import GripperConfig, load_gripper_config

__all__ = ["LatencyStats", "latency_stats", "measure_round_trips", "main"]


@dataclass(frozen=True)
class LatencyStats:
    """Latency summary [ms]."""

    n: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    failures: int


def latency_stats(samples_s: Sequence[float], failures: int = 0) -> LatencyStats:
    """Summarise latencies given in seconds (nearest-rank percentiles)."""
    xs = sorted(samples_s)
    if not xs:
        return LatencyStats(0, math.nan, math.nan, math.nan, failures)

    def pct(p: float) -> float:
        return xs[min(len(xs) - 1, max(0, math.ceil(p * len(xs)) - 1))] * 1e3

    return LatencyStats(len(xs), pct(0.5), pct(0.99), xs[-1] * 1e3, failures)


def measure_round_trips(gripper: CanGripper, n: int, seed: int = 0) -> tuple[LatencyStats, LatencyStats]:
    """Send ``n`` STOP commands at random phases (a 0..8 ms pause before each, seeded, so that
    they are not locked to the simulator's 4 ms tick); return (ack, done) latency statistics."""
    rng = random.Random(seed)
    acks, dones, failures = [], [], 0
    for _ in range(n):
        time.sleep(rng.uniform(0.0, 0.008))
        r = gripper.stop()
        if r.ok:
            acks.append(r.ack_s)
            dones.append(r.elapsed_s)
        else:
            failures += 1
    return latency_stats(acks, failures), latency_stats(dones, failures)


class _SimCell:
    """The simulated grippers on the pybullet world, stepped in real time by a thread."""

    def __init__(self, config: GripperConfig) -> None:
        from yumi_sim.can_gripper import CanGripperBridge  # the simulator only for --with-sim
        from yumi_sim.scene import default_scene_path, load_scene
        from yumi_sim.world import SimWorld

        self.world = SimWorld(load_scene(default_scene_path()))
        self.bridge = CanGripperBridge(self.world, config, port=0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        dt, t, next_s = 0.004, 0.0, time.monotonic()
        while not self._stop.is_set():
            self.world.step()
            t += dt
            self.bridge.tick(t)
            next_s += dt
            delay = next_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                next_s = time.monotonic()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bridge.close()
        close = getattr(self.world, "close", None)
        if close is not None:
            close()


def _detection_s(trigger: Callable[[], None], events: list[GripperFault], name: str, timeout_s: float = 5.0) -> float:
    events.clear()
    t0 = time.monotonic()
    trigger()
    while time.monotonic() - t0 < timeout_s:
        for ev in list(events):
            if ev.name == name:
                return ev.stamp_s - t0
        time.sleep(0.001)
    return math.nan


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry; returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=300, help="commands per arm and scenario")
    ap.add_argument("--host", help="socketcand host (default from config/gripper.yaml)")
    ap.add_argument("--port", type=int, help="socketcand port (default from config/gripper.yaml)")
    ap.add_argument("--with-sim", action="store_true", help="start the simulated grippers in this process")
    ap.add_argument("--busy", action="store_true", help="keep one other core busy (a spinning child process)")
    args = ap.parse_args(argv)
    if args.n < 1:
        print("roundtrip: --n must be at least 1", file=sys.stderr)
        return 2
    cell = None
    burner = None
    try:
        if args.busy:
            burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        config = load_gripper_config()
        bus = config.bus
        if args.with_sim:
            cell = _SimCell(config)
            bus = dataclasses.replace(bus, host=cell.bridge.host, port=cell.bridge.port)
        if args.host:
            bus = dataclasses.replace(bus, host=args.host)
        if args.port is not None:
            bus = dataclasses.replace(bus, port=args.port)
        config = dataclasses.replace(config, bus=bus)
        events: dict[Arm, list[GripperFault]] = {arm: [] for arm in Arm}
        grippers = {arm: CanGripper(config, arm, on_fault=events[arm].append) for arm in Arm}
        try:
            for g in grippers.values():
                if not g.wait_ready(3.0):
                    print(f"roundtrip: {g.arm.value} gripper sends no heartbeat/status on {bus.host}:{bus.port}",
                          file=sys.stderr)
                    return 1
            rows = []
            for arm, g in grippers.items():
                rows.append((f"{arm.value}, alone", *measure_round_trips(g, args.n)))
            both: dict[Arm, tuple[LatencyStats, LatencyStats]] = {}
            threads = [
                threading.Thread(target=lambda a=a: both.__setitem__(a, measure_round_trips(grippers[a], args.n, 1)))
                for a in Arm
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            for arm in Arm:
                rows.append((f"{arm.value}, both arms at once", *both[arm]))
            load = ", one other core busy" if args.busy else ""
            print(f"Gripper command round trip over {bus.interface} {bus.host}:{bus.port} "
                  f"(STOP commands at random phases, n = {args.n} per row{load})\n")
            print("| scenario | ack p50 [ms] | ack p99 [ms] | ack max [ms] | done p50 [ms] | done p99 [ms] | failures |")
            print("|---|---|---|---|---|---|---|")
            for name, ack, done in rows:
                print(f"| {name} | {ack.p50_ms:.2f} | {ack.p99_ms:.2f} | {ack.max_ms:.2f} | "
                      f"{done.p50_ms:.2f} | {done.p99_ms:.2f} | {ack.failures} |")
            if cell is not None:
                hb, flt = [], []
                for _ in range(5):
                    g = grippers[Arm.LEFT]
                    hb.append(_detection_s(lambda: cell.bridge.silence(None, Arm.LEFT), events[Arm.LEFT],
                                           "gripper_heartbeat"))
                    cell.bridge.silence(0.0, Arm.LEFT)
                    g.wait_ready(3.0)
                    time.sleep(0.2)
                    g.clear_fault()
                    flt.append(_detection_s(lambda: cell.bridge.inject_fault(1, Arm.LEFT), events[Arm.LEFT],
                                            "gripper_fault"))
                    g.clear_fault()
                hbs, fls = latency_stats([x for x in hb if not math.isnan(x)]), latency_stats(
                    [x for x in flt if not math.isnan(x)])
                print(f"\nDetection (5 trials, from the injection call): heartbeat loss p50 {hbs.p50_ms:.0f} ms, "
                      f"max {hbs.max_ms:.0f} ms (timeout {config.timing.heartbeat_timeout_s * 1e3:.0f} ms); "
                      f"fault frame p50 {fls.p50_ms:.1f} ms, max {fls.max_ms:.1f} ms")
        finally:
            for g in grippers.values():
                g.shutdown()
    except TubeError as exc:
        print(f"roundtrip: {exc}", file=sys.stderr)
        return 1
    finally:
        if cell is not None:
            cell.close()
        if burner is not None:
            burner.kill()
            burner.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
