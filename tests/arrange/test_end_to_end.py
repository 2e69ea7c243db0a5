"""The whole mission over ROS: bring-up, ``rosservice call /tube_exec/arrange``, fault injection.

Every process is real: roscore, the pybullet cell with EGM over UDP and the grippers over CAN
(socketcand), vision on rendered point clouds, the planner daemon, the executive. Each test
brings up its own cell (the small scene: 4 tubes, 2 types) and judges the outcome by the
simulator's ground truth: the racks match the goal, or the job failed safely with its reason;
and every tube is accounted for, in a hole or reported.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from rosutil import REPO, python, start_process, stop_process

SCENE = REPO / "config" / "scenes" / "small.yaml"
GOAL = "small"
N_TUBES = 4

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _wait_log(log: Path, text: str, proc, timeout_s: float = 240.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log.exists() and text in log.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise AssertionError(f"bring-up exited {proc.returncode}: {log.read_text(errors='replace')[-3000:]}")
        time.sleep(0.5)
    raise AssertionError(f"no {text!r} within {timeout_s} s: {log.read_text(errors='replace')[-3000:]}")


@pytest.fixture
def cell(ros_master, tmp_path):
    """A freshly brought-up cell on the session's master; stopped (every process) afterwards."""
    log = tmp_path / "bringup.log"
    proc = start_process([python(), "-m", "launch_py.bringup", "--scene", str(SCENE)], env=ros_master, log=log)
    try:
        _wait_log(log, "cell up", proc)
        yield ros_master
    finally:
        stop_process(proc, timeout_s=20.0)


def rosservice(env, *args, timeout_s: float = 600.0) -> dict:
    """``rosservice call`` as an operator types it; the response as a dict."""
    out = subprocess.run([str(REPO / ".venv" / "bin" / "rosservice"), "call", *args], env=env,
                         capture_output=True, text=True, timeout=timeout_s)
    assert out.returncode == 0, out.stderr + out.stdout
    return yaml.safe_load(out.stdout)


def ground_truth(env) -> dict:
    return yaml.safe_load(rosservice(env, "/yumi_sim/get_ground_truth")["state_yaml"])


def goal_met(truth: dict, goal_rows: list[str]) -> bool:
    rack = truth["racks"][0]
    rows = ["".join(r.split()) for r in str(rack["state"]).splitlines() if r.strip()]
    return all(ch == "." or g in ("*", ch) for row, grow in zip(rows, goal_rows) for ch, g in zip(row, grow))


def tubes_accounted(truth: dict) -> int:
    in_holes = sum(ch not in ". " for rack in truth["racks"] for ch in str(rack["state"]) if ch != "\n")
    return in_holes + len(truth.get("loose_tubes") or [])


GOAL_ROWS = ["11......22"] * 5


def test_arrange_by_rosservice_matches_the_goal_by_ground_truth(cell):
    env = cell
    res = rosservice(env, "/tube_exec/arrange", f"{{goal_pattern: {GOAL}}}")
    assert res["success"], res["message"]
    assert res["n_moves"] >= 2 and res["faults"] == []
    truth = ground_truth(env)
    assert goal_met(truth, GOAL_ROWS), truth
    assert tubes_accounted(truth) == N_TUBES and not truth["loose_tubes"]
    log = [json.loads(line) for line in (Path(env["TUBE_CONFIG_DIR"]).parent / "tube_log.jsonl").read_text().splitlines()]
    moves = [r for r in log if r["record"] == "move"]
    assert len(moves) == res["n_moves"] and all(m["outcome"] == "placed" for m in moves)
    assert log[-1]["record"] == "job" and log[-1]["success"] is True
    # Bad operator input: a clear error naming the problem, and nothing moves.
    bad = rosservice(env, "/tube_exec/arrange", "{goal_pattern: '11..;..22'}")
    assert not bad["success"] and bad["message"] == (
        "bad goal: goal for rack 'main' has 2 rows, the rack has 5; nothing moved")
    assert ground_truth(env)["racks"] == truth["racks"]


@pytest.mark.parametrize(
    "kind, at_move, params, fault",
    [
        ("overload", 1, "{delay_s: 1.5}", "motor_supervision"),   # the seed's motor supervision error
        ("slip", 0, "", "object_lost"),                          # the tube slips while pulled out
        ("egm_timeout", 1, "", None),                            # the controller stops hearing us
        ("can_silence", 1, "", "gripper_heartbeat"),              # the gripper bus falls silent
        ("egm_loss", 0, "{n: 5}", None),                         # a few datagrams lost: hold, resume
        ("rack_shift", 1, "", None),                             # a person pushes the rack
        ("misdetect", -1, "{type: 2, hole: [2, 5]}", None),        # vision sees a tube that is not there
    ],
)
def test_fault_is_recovered_or_fails_safely(cell, kind, at_move, params, fault):
    env = cell
    inj = rosservice(env, "/yumi_sim/inject_fault", f"{{kind: {kind}, at_move: {at_move}, params_yaml: '{params}'}}")
    assert inj["ok"], inj["message"]
    res = rosservice(env, "/tube_exec/arrange", f"{{goal_pattern: {GOAL}}}")
    truth = ground_truth(env)
    assert tubes_accounted(truth) == N_TUBES, f"a tube is missing: {truth}"
    if res["success"]:
        assert goal_met(truth, GOAL_ROWS), f"reported success but the racks do not match: {truth}"
        assert not truth["loose_tubes"]
    else:
        assert res["message"] and "stopped safely" in res["message"] or "failed" in res["message"], res["message"]
    if fault is not None:
        assert fault in res["faults"], res
    assert res["success"], f"{kind}: not recovered: {res['message']}"
