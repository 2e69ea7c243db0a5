"""The loop in its own process (the chosen structure) with the executor, against the controller
emulator paced at 250 Hz in a thread of the test, over loopback UDP."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from exec_rig import HOME, LIMITS
from kinematic_world import KinematicWorld
from test_executor import TestGripper, _plan
from tube_common.errors import StateError
from tube_common.plan import Arm
from tube_exec.exec_config import load_egm_config, load_executive_config
from tube_exec.executor import MoveExecutor
from tube_exec.faults import FaultName
from tube_exec.loop_process import RtLoopProcess
from yumi_sim.egm_controller import EgmControllerEmulator

ARM = Arm.RIGHT


def _free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PacedCell:
    """World + controllers ticking every 4 ms of wall time in a background thread."""

    def __init__(self, ports):
        self.world = KinematicWorld(HOME, LIMITS[Arm.LEFT].velocity_rad_s)
        cfg = load_egm_config()
        self.ctrl = {arm: EgmControllerEmulator(self.world, arm, sensor_addr=("127.0.0.1", ports[arm]), config=cfg,
                                                limits=LIMITS[arm]) for arm in Arm}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        t0 = time.monotonic()
        k = 0
        while not self.stop.is_set():
            k += 1
            delay = t0 + k * 0.004 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with self.lock:
                self.world.step()
                for c in self.ctrl.values():
                    c.tick(self.world.sim_time_s)

    def close(self):
        self.stop.set()
        self.thread.join(5)
        for c in self.ctrl.values():
            c.close()


def _config():
    # the paced controller here is a thread of the test process (not real-time, sharing the
    # GIL with the executor): tolerate its hiccups; this test is about the plumbing
    import dataclasses

    cfg = load_executive_config()
    return dataclasses.replace(cfg, faults=dataclasses.replace(cfg.faults, egm_timeout_s=1.0, tracking_tolerance_rad=0.2))


@pytest.fixture(scope="module")
def cell():
    ports = {arm: _free_udp_port() for arm in Arm}
    loop = RtLoopProcess(ports, _config())
    paced = None
    try:
        paced = PacedCell(ports)
        end = time.monotonic() + 10
        while not all(loop.snapshot(a).have_feedback for a in Arm) and time.monotonic() < end:
            time.sleep(0.01)
        yield loop, paced
    finally:
        if paced is not None:
            paced.close()
        loop.close()


def test_a_move_through_the_loop_process(cell):
    loop, paced = cell
    g = {arm: TestGripper() for arm in Arm}
    ex = MoveExecutor(loop, g, LIMITS, _config())
    out = ex.execute(_plan())
    assert out.success, out.reason
    np.testing.assert_allclose(out.final_q_rad[ARM], _plan().steps[3].waypoints_rad[-1], atol=0.005)
    back = ex.move_to(ARM, HOME[ARM])
    assert back.success, back.reason


def test_overload_through_the_loop_process_and_recovery(cell):
    loop, paced = cell
    ex = MoveExecutor(loop, {arm: TestGripper() for arm in Arm}, LIMITS, _config())
    goal = HOME[ARM].copy()
    goal[0] += 0.8
    timer = threading.Timer(0.3, paced.ctrl[ARM].inject_overload)
    timer.start()
    try:
        out = ex.move_to(ARM, goal)
    finally:
        timer.cancel()
    assert not out.success and out.fault is not None and out.fault.name is FaultName.MOTOR_SUPERVISION
    assert loop.snapshot(ARM).faults[0].name is FaultName.MOTOR_SUPERVISION
    with paced.lock:
        paced.ctrl[ARM].restart_session()
    assert ex.recover(ARM)
    back = ex.move_to(ARM, HOME[ARM])
    assert back.success, back.reason


def test_a_port_in_use_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        with pytest.raises(StateError, match="did not start: OSError"):
            RtLoopProcess({Arm.LEFT: s.getsockname()[1]}, load_executive_config())


def test_open_loop_follows_the_configured_structure():
    import dataclasses

    from tube_exec.loop_process import open_loop
    from tube_exec.rt_loop import RtLoop

    cfg = load_executive_config()
    assert cfg.loop.structure == "process"  # chosen by the numbers (docs/executive.md)
    thread_cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, structure="thread"))
    loop = open_loop({Arm.LEFT: _free_udp_port()}, thread_cfg)
    try:
        assert isinstance(loop, RtLoop) and loop.arms == (Arm.LEFT,)
        assert not loop.snapshot(Arm.LEFT).have_feedback
    finally:
        loop.close()
