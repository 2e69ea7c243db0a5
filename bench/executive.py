"""Benchmark of the real-time executive: continuous EGM streaming on both arms.

A controller process plays the robot (the pybullet SimWorld, or the kinematic test world,
with one EgmControllerEmulator per arm) paced at 250 Hz in real time; the executive (RtLoop
plus one MoveExecutor per arm moving to random goals back to back) answers over loopback UDP.
Prints one table row per case:

* reply latency p50 / p99 / max: from the kernel's receive timestamp of each EgmRobot to the
  EgmSensor sent (wake-up, GIL waits and the tick itself) [ms];
* stale: controller cycles without a fresh reference (count and share of all cycles);
* stale: controller cycles without a fresh reference although the previous EgmRobot left at
  least half a cycle before (count and share of all cycles); unanswered by the loop: EgmRobot
  messages the loop never answered because a newer one had arrived by the time it read its
  socket (seqno gaps: the loop was not running); late: cycles the controller ticked too soon
  after a late tick of its own (the executive had no time to answer);
* timing: time-parameterisation before each move starts, p50 / max [ms] (straight moves:
  ruckig along the segment); TOPP-RA: the same paths through TOPP-RA, run by the bench after
  each move for the reference optimum, p50 / max [ms]; ruckig: one stop update p50 / p99 [us];
* executed / optimum: wall time of each move (time-parameterisation, hand-over, streaming,
  settling within 0.005 rad) over TOPP-RA's time-optimal (jerk-unlimited) duration of the
  same path, mean / max; streamed / optimum: the jerk-limited reference alone (for a straight
  move ruckig's own time-optimal jerk-limited motion: the floor under the jerk limits);
* faults seen (each is recovered from and counted).

Cases: the chosen structure (the loop in its own process, ``tube_exec.loop_process``; the
executors and rospy-like load threads in the node's process) idle and with the other core
busy; with ``--compare`` also the loop as a thread of the node's process (0.5 ms and the
default 5 ms GIL switch interval). Both the loop and the controller run SCHED_FIFO when
allowed (root or CAP_SYS_NICE).

    .venv/bin/python bench/executive.py [--seconds 60] [--world pybullet|kinematic] [--compare]
    .venv/bin/python bench/executive.py --gil [--seconds 10]   # what the GIL does to a loop thread
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT / "tests" / "exec")]

from tube_common.plan import Arm  # noqa: E402

DT = 0.004
SPIN_S = 0.0005  # [s] the controller's busy wait before each tick (a real controller's cycle is punctual)
LONG_S = 0.8  # [s] moves at least this long (TOPP-RA optimum) are reported apart


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------- controller
def controller_main(conn, ports: dict, seconds: float, world_kind: str) -> None:
    """The robot: world + one controller emulator per arm, paced at 250 Hz."""
    from tube_exec.exec_config import load_egm_config
    from tube_exec.limits import load_arm_limits
    from yumi_sim.egm_controller import EgmControllerEmulator
    from yumi_sim.robot_config import load_robot_config

    home = {arm: np.array(load_robot_config().home_rad[arm]) for arm in Arm}
    if world_kind == "pybullet":
        from yumi_sim.scene import load_scene
        from yumi_sim.world import SimWorld

        world = SimWorld(load_scene(str(ROOT / "config/scenes/default.yaml")))
    else:
        from kinematic_world import KinematicWorld

        world = KinematicWorld(home, load_arm_limits(Arm.LEFT).velocity_rad_s)
    cfg = load_egm_config()
    ctrls = {arm: EgmControllerEmulator(world, arm, port=0, sensor_addr=("127.0.0.1", ports[arm]), config=cfg)
             for arm in Arm}
    try:  # a robot controller is a real-time system
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (PermissionError, OSError, AttributeError):
        pass
    conn.send("ready")
    conn.recv()  # go
    restarts = {arm: 0 for arm in Arm}
    causes: list[str] = []
    stale = {arm: 0 for arm in Arm}
    late_cycles = {arm: 0 for arm in Arm}
    cycles = 0
    late = 0
    t0 = time.monotonic()  # the schedule: tick k at t0 + k * DT
    k = 0
    try:
        while True:
            k += 1
            deadline = t0 + k * DT
            now = time.monotonic()
            if now - t0 > seconds or (k % 25 == 0 and conn.poll()):
                break  # the time is up, or the executive is done (the driver says stop)
            if deadline > now:
                # sleep, then wait the last SPIN_S without sleeping: a halted vCPU wakes late
                if deadline - now > SPIN_S:
                    time.sleep(deadline - now - SPIN_S)
                while time.monotonic() < deadline:
                    pass
            elif now - deadline > 0.001:
                late += 1  # a fixed-period controller: the next tick a full period after this one
                t0 += now - deadline
            world.step()
            t = world.sim_time_s
            for arm, c in ctrls.items():
                c.tick(t)
                if not c.sending:  # after a stop: the operator restarts the session
                    stale[arm] += c.stale_cycles
                    late_cycles[arm] += c.late_cycles
                    restarts[arm] += 1
                    causes.append(f"{arm.value}: {c.end_reason} {getattr(c, 'collision_cause', '')}".strip())
                    c.restart_session()
            cycles += 1
    finally:
        for arm, c in ctrls.items():
            stale[arm] += c.stale_cycles
            late_cycles[arm] += c.late_cycles
            c.close()
        if hasattr(world, "close"):
            world.close()
    conn.send({"cycles": cycles, "stale": stale, "late_cycles": late_cycles, "restarts": restarts, "late_ticks": late,
               "causes": causes})


# ------------------------------------------------------------------------------- load
def rospy_like_load(stop: threading.Event, out: dict) -> list[threading.Thread]:
    """Threads doing what a rospy node does in pure Python: genpy (de)serialisation of
    JointState at 100 Hz and of a 200-marker MarkerArray at 10 Hz."""
    from io import BytesIO

    from geometry_msgs.msg import Point
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import Marker, MarkerArray

    def joint_states():
        msg = JointState(name=[f"j{i}" for i in range(18)], position=[0.1] * 18, velocity=[0.0] * 18, effort=[0.0] * 18)
        n = 0
        while not stop.is_set():
            b = BytesIO()
            msg.serialize(b)
            JointState().deserialize(b.getvalue())
            n += 1
            stop.wait(0.01)
        out["joint_states"] = n

    def markers():
        arr = MarkerArray(markers=[Marker(id=i, points=[Point(x=0.1 * j, y=0.0, z=0.0) for j in range(20)]) for i in range(200)])
        n = 0
        while not stop.is_set():
            b = BytesIO()
            arr.serialize(b)
            MarkerArray().deserialize(b.getvalue())
            n += 1
            stop.wait(0.1)
        out["marker_arrays"] = n

    threads = [threading.Thread(target=f, daemon=True) for f in (joint_states, markers)]
    for t in threads:
        t.start()
    return threads


def spin(seconds: float) -> None:
    """Keep one core busy."""
    end = time.monotonic() + seconds
    x = 0
    while time.monotonic() < end:
        x += 1


# ------------------------------------------------------------------------------- executive
def ruckig_stop_times(n: int = 2000) -> np.ndarray:
    """Time of one ruckig stop update from random moving states [s]."""
    from tube_exec.limits import load_arm_limits
    from tube_exec.streamer import ArmStreamer
    from tube_exec.trajectory import time_parameterize

    lim = load_arm_limits(Arm.RIGHT)
    rng = np.random.default_rng(0)
    mid = (lim.lower_rad + lim.upper_rad) / 2
    traj = time_parameterize(np.array([mid - 0.8, mid + 0.8]), lim).trajectory
    s = ArmStreamer(lim)
    out = np.zeros(n)
    for i in range(n):
        s.reset(mid - 0.8)
        s.start(traj)
        for _ in range(int(rng.integers(5, traj.n_samples - 5))):
            s.step()
        s.stop()
        t = time.perf_counter()
        s.step()
        out[i] = time.perf_counter() - t
    return out


def executive_main(conn, ports: dict, seconds: float, switch_interval_s: float, load: bool, structure: str,
                   reach=(0.5, 0.4), spin_s: float | None = None) -> None:
    """The executive: the loop (a thread here, or its own process) + one MoveExecutor thread per
    arm, random moves back to back, with rospy-like threads in this process."""
    import dataclasses

    from tube_exec.egm_client import EgmChannel
    from tube_exec.exec_config import load_executive_config
    from tube_exec.executor import MoveExecutor
    from tube_exec.limits import load_arm_limits
    from tube_exec.rt_loop import RtLoop
    from tube_exec.trajectory import time_parameterize
    from yumi_sim.robot_config import load_robot_config

    cfg = load_executive_config()
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, switch_interval_s=switch_interval_s, latency_samples=1 << 17))
    limits = {arm: load_arm_limits(arm) for arm in Arm}
    home = {arm: np.array(load_robot_config().home_rad[arm]) for arm in Arm}
    ruckig_s = ruckig_stop_times()
    if structure == "process":
        from tube_exec.loop_process import RtLoopProcess

        loop = RtLoopProcess(ports, cfg) if spin_s is None else RtLoopProcess(ports, cfg, spin_s=spin_s)
        sys.setswitchinterval(switch_interval_s)
    else:
        channels = {arm: EgmChannel(arm, ("127.0.0.1", ports[arm])) for arm in Arm}
        loop = RtLoop(channels, limits, cfg)
        loop.start()
    stop = threading.Event()
    load_out: dict = {}
    if load:
        rospy_like_load(stop, load_out)
    results = {arm: {"ratios": [], "toppra": [], "moves": 0, "faults": []} for arm in Arm}
    conn.send("ready")
    conn.recv()  # go
    t_end = time.monotonic() + seconds

    def mover(arm: Arm, seed: int) -> None:
        rng = np.random.default_rng(seed)
        ex = MoveExecutor(loop, {}, limits, cfg)
        sign = 1.0 if arm is Arm.RIGHT else -1.0
        while time.monotonic() < t_end - 0.2:
            snap = loop.snapshot(arm)
            if not snap.have_feedback:
                time.sleep(0.01)
                continue
            goal = home[arm].copy()
            goal[0] += sign * rng.uniform(0.0, reach[0])  # outwards: the arms stay apart
            goal[[3, 4, 5, 6]] += rng.uniform(-reach[1], reach[1], 4)
            goal = np.clip(goal, limits[arm].lower_rad + 0.05, limits[arm].upper_rad - 0.05)
            start = np.array(snap.reference_q_rad)  # where the executor starts the path (at rest)
            out = ex.move_to(arm, goal, name="bench")
            r = results[arm]
            if out.success:
                rec = out.steps[0]
                # the reference: TOPP-RA on the same path, after the move (off the measured time)
                opt = time_parameterize(np.array([start, goal]), limits[arm], velocity_scale=cfg.timing.velocity_scale,
                                        acceleration_scale=cfg.timing.acceleration_scale, jerk_limited=False)
                optimal = opt.trajectory.duration_s
                r["ratios"].append(rec.duration_s / optimal)
                r.setdefault("streamed", []).append(rec.streamed_s / optimal)
                r.setdefault("optimal", []).append(optimal)
                r.setdefault("optimum_gap", []).append(abs(rec.optimal_s / optimal - 1.0))
                r.setdefault("timing", []).append(rec.timing_s)
                r["toppra"].append(opt.compute_time_s)
                r["moves"] += 1
            else:
                r["faults"].append(out.fault.name.value if out.fault else "failed")
                r.setdefault("causes", []).append(str(out.fault) if out.fault else out.reason)
                time.sleep(0.05)  # the controller process restarts its session
                ex.recover(arm)

    movers = [threading.Thread(target=mover, args=(arm, i)) for i, arm in enumerate(Arm)]
    for t in movers:
        t.start()
    for t in movers:
        t.join()
    conn.send("moved")  # the driver stops the robot first, then lets us close
    conn.recv()
    stop.set()
    loop.close()
    reply = loop.reply_latencies()
    proc = loop.latencies()
    missed = sum(loop.missed_messages().values())
    conn.send({"reply_s": reply, "proc_s": proc, "ruckig_s": ruckig_s, "results": results, "load": load_out,
               "missed": missed})


# ------------------------------------------------------------------------------- GIL probe
def gil_probe(conn, mode: str, seconds: float, switch_interval_s: float) -> None:
    """Wake-up delay of a SCHED_FIFO thread sleeping 1 ms while another thread of the same
    interpreter is idle, runs pure Python, or runs TOPP-RA."""
    from tube_exec.limits import load_arm_limits
    from tube_exec.trajectory import time_parameterize

    sys.setswitchinterval(switch_interval_s)
    lim = load_arm_limits(Arm.RIGHT)
    mid = (lim.lower_rad + lim.upper_rad) / 2
    time_parameterize(np.array([mid, mid + 0.3]), lim)
    stop = threading.Event()
    late: list[float] = []

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
        except (PermissionError, OSError, AttributeError):
            pass
        while not stop.is_set():
            t = time.perf_counter()
            time.sleep(0.001)
            late.append(time.perf_counter() - t - 0.001)

    th = threading.Thread(target=probe)
    th.start()
    rng = np.random.default_rng(0)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if mode == "TOPP-RA":
            time_parameterize(np.array([mid, mid + rng.uniform(-0.4, 0.4, 7)]), lim)
        elif mode == "pure Python":
            sum(i * i for i in range(10000))
        else:
            time.sleep(0.01)
    stop.set()
    th.join()
    conn.send(np.array(late))


def gil_table(seconds: float) -> None:
    ctx = mp.get_context("spawn")
    print("| other thread | switch interval | wake-up delay p50 / p99 / max [ms] |")
    print("|---|---|---|")
    for mode in ("idle", "pure Python", "TOPP-RA"):
        for sw in (0.005, 0.0005):
            a, b = ctx.Pipe()
            p = ctx.Process(target=gil_probe, args=(b, mode, seconds, sw), daemon=True)
            p.start()
            late = a.recv() * 1e3
            p.join(5)
            print(f"| {mode} | {sw * 1e3:.1f} ms | {np.percentile(late, 50):.3f} / {np.percentile(late, 99):.3f} / {late.max():.2f} |",
                  flush=True)


# ------------------------------------------------------------------------------- driver
def run_case(name: str, seconds: float, world: str, *, busy: bool, switch_interval_s: float, structure: str,
             reach=(0.5, 0.4), spin_s: float | None = None) -> dict:
    ctx = mp.get_context("spawn")
    ports = {arm: _free_port() for arm in Arm}
    c_parent, c_child = ctx.Pipe()
    # the robot stops first, then the executive (no stale cycles counted after the executive left)
    ctrl = ctx.Process(target=controller_main, args=(c_child, ports, seconds + 30.0, world), daemon=True)
    procs = [ctrl]
    ctrl.start()
    e_thread = None
    try:
        assert c_parent.recv() == "ready"
        e_parent, e_child = mp.Pipe()
        e_thread = threading.Thread(target=executive_main,
                                    args=(e_child, ports, seconds, switch_interval_s, True, structure, reach, spin_s),
                                    daemon=True)
        e_thread.start()
        assert e_parent.recv() == "ready"
        if busy:
            b = ctx.Process(target=spin, args=(seconds + 1.0,), daemon=True)
            procs.append(b)
            b.start()
        c_parent.send("go")
        e_parent.send("go")
        assert e_parent.recv() == "moved"
        c_parent.send("stop")
        ctrl_stats = c_parent.recv()
        e_parent.send("close")
        ex_stats = e_parent.recv()
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
        if e_thread is not None:
            e_thread.join(timeout=5)
        sys.setswitchinterval(0.005)
    return {"name": name, "ex": ex_stats, "ctrl": ctrl_stats}


def row(case: dict) -> str:
    ex, ctrl = case["ex"], case["ctrl"]
    reply = ex["reply_s"][np.isfinite(ex["reply_s"])] * 1e3
    ratios = np.concatenate([np.array(r["ratios"]) for r in ex["results"].values()] or [np.zeros(0)])
    toppra = np.concatenate([np.array(r["toppra"]) for r in ex["results"].values()]) * 1e3
    streamed = np.concatenate([np.array(r.get("streamed", [])) for r in ex["results"].values()])
    optimal = np.concatenate([np.array(r.get("optimal", [])) for r in ex["results"].values()])
    long_ = ratios[optimal >= LONG_S] if optimal.size == ratios.size else np.zeros(0)
    moves = sum(r["moves"] for r in ex["results"].values())
    faults = [f for r in ex["results"].values() for f in r["faults"]]
    timing = np.concatenate([np.array(r.get("timing", [])) for r in ex["results"].values()]) * 1e3
    stale = sum(ctrl["stale"].values())
    late_cycles = sum(ctrl.get("late_cycles", {}).values())
    total = 2 * ctrl["cycles"]
    rk = ex["ruckig_s"] * 1e6

    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else float("nan")

    return (f"| {case['name']} | {pct(reply, 50):.3f} / {pct(reply, 99):.3f} / {reply.max() if reply.size else float('nan'):.2f} "
            f"| {stale} ({100.0 * stale / max(total, 1):.3f} %) | {ex.get('missed', 0)} | {late_cycles} "
            f"| {pct(timing, 50):.1f} / {timing.max() if timing.size else float('nan'):.1f} "
            f"| {pct(toppra, 50):.1f} / {toppra.max() if toppra.size else float('nan'):.1f} "
            f"| {pct(rk, 50):.0f} / {pct(rk, 99):.0f} | {ratios.mean() if ratios.size else float('nan'):.3f} / "
            f"{ratios.max() if ratios.size else float('nan'):.3f} | {long_.mean() if long_.size else float('nan'):.3f} ({long_.size}) "
            f"| {streamed.mean() if streamed.size else float('nan'):.3f} | {moves} | {len(faults)}{(' ' + ','.join(sorted(set(faults)))) if faults else ''} "
            f"| {ctrl['late_ticks']} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="duration of each case [s] (default 60)")
    ap.add_argument("--world", choices=("pybullet", "kinematic"), default="pybullet")
    ap.add_argument("--compare", action="store_true", help="also the 5 ms switch interval and the own-process loop")
    ap.add_argument("--verbose", action="store_true", help="print the cause of every fault")
    ap.add_argument("--large", action="store_true",
                    help="larger random moves (joint 1 up to 0.7 rad, wrist joints +-0.5 rad) instead of 0.5 / 0.4")
    ap.add_argument("--gil", action="store_true", help="only the GIL probe table (a SCHED_FIFO thread's wake-up delay)")
    ap.add_argument("--spin", choices=("compare",), help="compare the loop process with and without its busy wait (idle only)")
    args = ap.parse_args(argv)
    if args.seconds <= 0:
        print("executive bench: --seconds must be positive", file=sys.stderr)
        return 2
    if args.gil:
        print(f"# GIL probe: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, "
              f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}, {args.seconds:.0f} s per row")
        gil_table(args.seconds)
        return 0
    cases = [
        ("own process, idle", dict(busy=False, switch_interval_s=0.0005, structure="process")),
        ("own process, other core busy", dict(busy=True, switch_interval_s=0.0005, structure="process")),
    ]
    if args.spin:
        cases = []
        for _ in range(2):
            cases += [("own process, idle, no busy wait", dict(busy=False, switch_interval_s=0.0005, structure="process",
                                                               spin_s=0.0)),
                      ("own process, idle, busy wait 0.5 ms", dict(busy=False, switch_interval_s=0.0005,
                                                                   structure="process", spin_s=0.0005))]
    if args.compare:
        cases += [
            ("thread, 0.5 ms switch, idle", dict(busy=False, switch_interval_s=0.0005, structure="thread")),
            ("thread, 0.5 ms switch, other core busy", dict(busy=True, switch_interval_s=0.0005, structure="thread")),
            ("thread, 5 ms switch (default), other core busy", dict(busy=True, switch_interval_s=0.005, structure="thread")),
        ]
    print(f"# executive bench: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, "
          f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.1f} at start, "
          f"world {args.world}, {args.seconds:.0f} s per case, both arms streaming, rospy-like load threads")
    print("| case | reply latency p50 / p99 / max [ms] | stale cycles | unanswered by the loop | late cycles "
          "| timing p50 / max [ms] "
          "| TOPP-RA p50 / max [ms] | ruckig stop p50 / p99 [us] "
          "| executed / optimum mean / max | same, moves with optimum >= 0.8 s (n) | streamed / optimum mean | moves | faults "
          "| late controller ticks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, kw in cases:
        case = run_case(name, args.seconds, args.world, reach=(0.7, 0.5) if args.large else (0.5, 0.4), **kw)
        print(row(case), flush=True)
        gaps = np.concatenate([np.array(r.get("optimum_gap", [])) for r in case["ex"]["results"].values()])
        if gaps.size:
            print(f"#   executor's closed-form optimum vs TOPP-RA's: max relative difference {gaps.max():.1e}", flush=True)
        if args.verbose:
            for arm, r in case["ex"]["results"].items():
                for c in r.get("causes", []):
                    print(f"#   {arm.value}: {c}")
            for c in case["ctrl"]["causes"]:
                print(f"#   controller session end: {c}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
