"""Bring-up against a real ROS master: rates, robot description, ground truth, clean shutdown."""

from __future__ import annotations

import os
import signal
import subprocess
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from rosutil import REPO, free_port, python, ros_env, start_process, stop_process, wait_for_port
from tube_common.config import config_dir
from tube_common.robot import ALL_ARM_JOINT_NAMES
from yumi_sim.scene import load_scene, parse_scene

pytestmark = pytest.mark.ros

DEFAULT_SCENE = config_dir() / "scenes" / "default.yaml"


def _descendants(pid: int) -> set[int]:
    """All live descendants of ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _wait_log(log: Path, text: str, proc: subprocess.Popen, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log.exists() and text in log.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise AssertionError(f"bring-up exited {proc.returncode}: {log.read_text(errors='replace')[-2000:]}")
        time.sleep(0.2)
    raise AssertionError(f"{text!r} not in the bring-up log after {timeout_s} s")


@pytest.fixture(scope="module")
def cell(ros_master, tmp_path_factory):
    """The cell brought up by tube-bringup on the session's master."""
    log = tmp_path_factory.mktemp("bringup") / "bringup.log"
    proc = start_process([python(), "-m", "launch_py.bringup", "--cell-only", "--scene", str(DEFAULT_SCENE)], env=ros_master, log=log)
    try:
        _wait_log(log, "cell up", proc)
        yield proc, log
    finally:
        if proc.poll() is None:
            stop_process(proc)


def test_joint_states_at_200_hz_or_more_over_5_s(cell, rospy_node):
    from sensor_msgs.msg import JointState

    stamps, names = [], []

    def on_msg(msg):
        stamps.append(time.monotonic())
        names[:] = list(msg.name)

    sub = rospy_node.Subscriber("/joint_states", JointState, on_msg, queue_size=1000, tcp_nodelay=True)
    try:
        deadline = time.monotonic() + 20.0
        while not stamps and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        first = len(stamps)
        t0 = time.monotonic()
        time.sleep(5.0)
        n, dt = len(stamps) - first, time.monotonic() - t0
    finally:
        sub.unregister()
    rate = n / dt
    print(f"\n/joint_states: {rate:.1f} Hz over {dt:.1f} s")
    assert rate >= 200.0
    assert set(ALL_ARM_JOINT_NAMES) <= set(names) and len(names) == 18


def test_robot_description_has_the_14_arm_joints(cell, rospy_node):
    text = rospy_node.get_param("/robot_description")
    root = ET.fromstring(text)
    revolute = {j.get("name") for j in root.findall("joint") if j.get("type") == "revolute"}
    assert revolute == set(ALL_ARM_JOINT_NAMES)


def test_ground_truth_equals_the_scene(cell, rospy_node):
    from tube_arrange.srv import GetGroundTruth

    rospy_node.wait_for_service("/yumi_sim/get_ground_truth", timeout=10.0)
    text = rospy_node.ServiceProxy("/yumi_sim/get_ground_truth", GetGroundTruth)().state_yaml
    truth, scene = parse_scene(text, "ground truth"), load_scene(DEFAULT_SCENE)
    assert [(r.name, r.rack_type.name, r.state) for r in truth.racks] == \
        [(r.name, r.rack_type.name, r.state) for r in scene.racks]
    assert truth.racks[0].xyz_world_m == pytest.approx(scene.racks[0].xyz_world_m)
    assert yaml.safe_load(text)["loose_tubes"] == []


def test_robot_state_publisher_publishes_the_tf_tree(cell, rospy_node):
    from tf2_msgs.msg import TFMessage

    moving = rospy_node.wait_for_message("/tf", TFMessage, timeout=10.0)
    assert {"yumi_link_7_l", "yumi_link_7_r", "gripper_l_finger_r"} <= {t.child_frame_id for t in moving.transforms}
    fixed = rospy_node.wait_for_message("/tf_static", TFMessage, timeout=10.0)
    assert {"yumi_tcp_l", "yumi_tcp_r"} <= {t.child_frame_id for t in fixed.transforms}


def test_sigterm_stops_every_process_it_started(cell):
    proc, log = cell
    kids = _descendants(proc.pid)
    assert len(kids) >= 2  # the simulator and robot_state_publisher (and their helpers)
    os.kill(proc.pid, signal.SIGTERM)  # only the bring-up itself: it must stop the others
    assert proc.wait(30.0) == 0
    deadline = time.monotonic() + 5.0
    while any(_alive(p) for p in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in kids if _alive(p)], "orphans left behind"
    assert "stopped" in log.read_text()


def test_bad_scene_stops_with_one_line_and_starts_nothing(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(DEFAULT_SCENE.read_text().replace('"3": purple_cap_15x90', '"3": no_such_tube'))
    port = free_port()
    env = ros_env(port, tmp_path)
    for argv in ([python(), "-m", "launch_py.bringup", "--scene", str(bad)],
                 [python(), "-m", "yumi_sim.node", "--scene", str(bad)]):
        out = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=60, cwd=REPO)
        assert out.returncode == 2, out.stderr
        lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "unknown tube type 'no_such_tube'" in lines[0], out.stderr
        assert "Traceback" not in out.stderr
    with pytest.raises(TimeoutError):
        wait_for_port(port, 0.5)  # no master was started


def test_bringup_starts_a_master_when_none_runs_and_stops_it(tmp_path):
    port = free_port()
    env = ros_env(port, tmp_path)
    log = tmp_path / "bringup.log"
    proc = start_process([python(), "-m", "launch_py.bringup", "--cell-only", "--scene", str(DEFAULT_SCENE)], env=env, log=log)
    try:
        _wait_log(log, "cell up", proc)
        assert "started a ROS master" in log.read_text()
        wait_for_port(port, 1.0)
        kids = _descendants(proc.pid)
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(30.0) == 0
    finally:
        if proc.poll() is None:
            stop_process(proc)
    time.sleep(0.5)
    assert not [p for p in kids if _alive(p)]
    with pytest.raises(TimeoutError):
        wait_for_port(port, 0.5)  # the master it started is gone too


@pytest.mark.slow
def test_demo_arranges_a_rack_and_shuts_down(tmp_path):
    """``make demo``'s program, on the small scene: the whole cell up, one arrangement, all down."""
    env = ros_env(free_port(), tmp_path)  # the demo picks its own free port, master and config copy
    out = subprocess.run([python(), "-m", "launch_py.demo", "--scene", "config/scenes/small.yaml"], env=env,
                         capture_output=True, text=True, timeout=600, cwd=REPO)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    text = out.stdout
    assert "/joint_states" in text and "real-time factor" in text
    assert "demo: ARRANGED: arranged: " in text
    assert "loose tubes: 0" in text and "ground truth matches the goal" in text
    assert "cell shut down (bring-up exit code 0)" in text
