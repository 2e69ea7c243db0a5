"""The whole mission over ROS: bring-up, ``rosservice call /tube_exec/arrange``, fault injection.

Every process is real: roscore, the pybullet cell with EGM over UDP and the grippers over CAN
(socketcand), vision on rendered point clouds, the planner daemon, the executive. Each test
brings up its own cell (the small scene: 4 tubes, 2 types) and judges the outcome by the
simulator's ground truth: the racks match the goal, or the job failed safely with its reason;
and every tube is accounted for, in a hole or reported.
"""

from __future__ import annotations

import json
import pytest

from launch_py.session import CellSession, goal_met_rows, rows_of, tubes_accounted
from rosutil import REPO

SCENE = REPO / "config" / "scenes" / "small.yaml"
GOAL = "small"
N_TUBES = 4

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def cell(ros_master, tmp_path):
    """A freshly brought-up cell on the session's master; stopped (every process) afterwards."""
    session = CellSession(SCENE, home=tmp_path, env=ros_master, master_uri=ros_master["ROS_MASTER_URI"])
    try:
        yield session
    finally:
        session.close()


def goal_met(truth: dict, goal_rows: list[str]) -> bool:
    return goal_met_rows(rows_of(truth["racks"][0]["state"]), goal_rows)


GOAL_ROWS = ["11......22"] * 5


def test_arrange_by_rosservice_matches_the_goal_by_ground_truth(cell):
    res = cell.rosservice("/tube_exec/arrange", f"{{goal_pattern: {GOAL}}}")
    assert res["success"], res["message"]
    # No fault at all. (The first run after a fresh `make setup` used to see an egm_timeout here:
    # the simulator's servo loop stalled > 100 ms while its process copied the first scans'
    # clouds; the render process serves them itself since, see yumi_sim/sensor_process.py.)
    assert res["n_moves"] >= 2 and res["faults"] == [], res["faults"]
    truth = cell.ground_truth()
    assert goal_met(truth, GOAL_ROWS), truth
    assert tubes_accounted(truth) == N_TUBES and not truth["loose_tubes"]
    log = [json.loads(line) for line in cell.tube_log.read_text().splitlines()]
    moves = [r for r in log if r["record"] == "move"]
    assert len(moves) == res["n_moves"] and all(m["outcome"] == "placed" for m in moves), moves
    assert log[-1]["record"] == "job" and log[-1]["success"] is True
    # Bad operator input: a clear error naming the problem, and nothing moves.
    bad = cell.rosservice("/tube_exec/arrange", "{goal_pattern: '11..;..22'}")
    assert not bad["success"] and bad["message"] == (
        "bad goal: goal for rack 'main' has 2 rows, the rack has 5; nothing moved")
    assert cell.ground_truth()["racks"] == truth["racks"]
    # The goal read from a rack under the sensor (seed Text S1, item 2): this rack, as it is now.
    cap = cell.rosservice("/tube_exec/capture_goal", "{name: ''}")
    assert cap["ok"], cap["message"]
    again = cell.rosservice("/tube_exec/arrange", "{goal_pattern: from_rack}")
    assert again["success"] and again["n_moves"] == 0 and "already arranged" in again["message"]


BUFFER_SCENE = REPO / "tests" / "arrange" / "data" / "buffer_small.yaml"


def test_a_rack_is_arranged_through_an_empty_buffer_rack_that_ends_empty(ros_master, tmp_path):
    """Two racks in front of the robot, the one behind an empty buffer (goal '.' everywhere)."""
    with CellSession(BUFFER_SCENE, home=tmp_path, env=ros_master, master_uri=ros_master["ROS_MASTER_URI"]) as cell:
        res = cell.rosservice("/tube_exec/arrange", "{goal_pattern: default_with_buffer}")
        assert res["success"], res["message"]
        truth = cell.ground_truth()
        racks = {r["name"]: rows_of(r["state"]) for r in truth["racks"]}
        assert goal_met_rows(racks["source"], ["11..22..33"] * 5), racks
        assert racks["target"] == ["." * 10] * 5, racks
        assert tubes_accounted(truth) == 11 and not truth["loose_tubes"]
        out_of_holes = [e["message"] for e in truth["tube_events"] if e["kind"] == "out"]  # a lean is a touch
        assert out_of_holes == [], out_of_holes
        log = [json.loads(line) for line in cell.tube_log.read_text().splitlines()]
        placed = [m for m in log if m["record"] == "move" and m["outcome"] == "placed"]  # recovered faults aside
        into = [m for m in placed if m["to"]["rack"] == "target"]
        out = [m for m in placed if m["from"]["rack"] == "target"]
        assert len(placed) == res["n_moves"]
        assert into and len(into) == len(out), [(m["from"], m["to"]) for m in placed]


def test_action_cancel_stops_safely_and_loses_no_tube(cell):
    """tube-arrange (the action client with its progress bar); Ctrl-C during the first move."""
    import signal
    import subprocess
    import time

    proc = subprocess.Popen([str(REPO / ".venv" / "bin" / "tube-arrange"), GOAL], env=cell.env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    deadline = time.monotonic() + 180
    alive = None  # was the client still running when Ctrl-C was sent (for the failure message)?
    for line in proc.stdout:
        lines.append(line)
        if "execute" in line and "move 1/" in line:
            time.sleep(1.0)  # somewhere inside the first move
            alive = proc.poll() is None
            proc.send_signal(signal.SIGINT)
            break
        assert time.monotonic() < deadline, "".join(lines)
    out, _ = proc.communicate(timeout=180)
    text = "".join(lines) + out
    assert proc.returncode == 1, f"client running when Ctrl-C was sent: {alive}\n{text}"
    assert "FAILED: cancelled by the operator; robot stopped safely" in text
    truth = cell.ground_truth()
    assert tubes_accounted(truth) == N_TUBES and not truth["loose_tubes"], truth


def test_a_grip_whose_acknowledgement_is_lost_lets_go_before_rising(cell):
    """can_mute: the fingers close on the tube but no gripper frame arrives for 1 s (CI,
    2026-12-22: acknowledgements late on a loaded machine; the arm rose as if empty-handed,
    carried the tube off and the job stopped with 3 of 4 tubes seen). Recovery must open the
    fingers in the source hole, then rise; the job then arranges the rack."""
    inj = cell.rosservice("/yumi_sim/inject_fault", "{kind: can_mute, at_move: 0, params_yaml: ''}")
    assert inj["ok"], inj["message"]
    res = cell.rosservice("/tube_exec/arrange", f"{{goal_pattern: {GOAL}}}")
    truth = cell.ground_truth()
    assert tubes_accounted(truth) == N_TUBES and not truth["loose_tubes"], truth
    log = [json.loads(line) for line in cell.tube_log.read_text().splitlines()]
    first = next(r for r in log if r["record"] == "move")
    assert first["outcome"] == "failed_before_pick" and first["cause"].startswith("step grip"), first
    assert res["success"], res["message"]
    assert goal_met(truth, GOAL_ROWS), truth


@pytest.mark.parametrize(
    "kind, at_move, params, fault",
    [
        ("overload", 1, "{delay_s: 1.5}", "motor_supervision"),   # the seed's motor supervision error
        ("slip", 0, "", "object_lost"),                          # the tube slips while pulled out
        ("egm_timeout", 1, "", None),                            # the controller stops hearing us
        # ... high in the first place-down (5.25-5.5 s into it here): the tube goes back to its
        # source; let go there it fell and leaned across two holes (CI, 2026-12-13)
        ("egm_timeout", 0, "{delay_s: 5.4}", None),
        ("can_silence", 1, "", "gripper_heartbeat"),              # the gripper bus falls silent
        ("egm_loss", 0, "{n: 5}", None),                         # a few datagrams lost: hold, resume
        ("rack_shift", 1, "", None),                             # a person pushes the rack
        ("misdetect", -1, "{type: 2, hole: [2, 5]}", None),        # vision sees a tube that is not there
    ],
)
def test_fault_is_recovered_or_fails_safely(cell, kind, at_move, params, fault):
    inj = cell.rosservice("/yumi_sim/inject_fault", f"{{kind: {kind}, at_move: {at_move}, params_yaml: '{params}'}}")
    assert inj["ok"], inj["message"]
    res = cell.rosservice("/tube_exec/arrange", f"{{goal_pattern: {GOAL}}}")
    truth = cell.ground_truth()
    assert tubes_accounted(truth) == N_TUBES, f"a tube is missing: {truth}"
    if res["success"]:
        assert goal_met(truth, GOAL_ROWS), f"reported success but the racks do not match: {truth}"
        assert not truth["loose_tubes"]
    else:
        assert res["message"], "a failed job must say why"
    if fault is not None:
        assert fault in res["faults"], res
    assert res["success"], f"{kind}: not recovered: {res['message']}"
