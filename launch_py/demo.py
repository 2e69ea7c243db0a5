"""``make demo`` (``python -m launch_py.demo [--scene FILE]``): bring the cell up headless, check it, report, stop.

Starts ``tube-bringup`` on a free loopback port with its own ROS master and log folder, waits
until the simulator answers, measures ``/joint_states`` for a few seconds, reads the
simulator's real-time factor and the ground truth of every rack, prints a short report and
shuts everything down. Exit 0 when the cell came up and answered, 1 otherwise.
(Later work extends this to a full arrangement.)
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

import yaml

from tube_common.errors import TubeError
from yumi_sim.scene import default_scene_path, load_scene

MEASURE_S = 3.0
STARTUP_TIMEOUT_S = 90.0

def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])

def _stop(proc: subprocess.Popen) -> int:
    for sig, wait in ((signal.SIGINT, 20.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    return proc.wait()

def _tail(path: Path, n: int = 5) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""

def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns the exit code."""
    parser = argparse.ArgumentParser(prog="demo", description="Bring the simulated cell up, check it, shut it down.")
    parser.add_argument("--scene", type=Path, default=None, help="scene file (default config/scenes/default.yaml)")
    args = parser.parse_args(argv)
    scene_path = (args.scene if args.scene is not None else default_scene_path()).resolve()
    try:
        scene = load_scene(scene_path)
    except TubeError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2

    home = Path(tempfile.mkdtemp(prefix="tube_demo_"))
    port = _free_port()
    env = dict(os.environ)
    env.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOME=str(home),
               ROS_LOG_DIR=str(home / "log"), PYTHONUNBUFFERED="1")
    env.pop("ROS_HOSTNAME", None)
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME", "ROS_LOG_DIR")})
    log = home / "bringup.log"
    print(f"demo: bringing the cell up on {env['ROS_MASTER_URI']} (logs in {home})")
    t_start = time.monotonic()
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "launch_py.bringup", "--scene", str(scene_path)], env=env,
                                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    try:

        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while "cell up" not in log.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > deadline:
                print(f"demo: the cell did not come up:\n{_tail(log)}", file=sys.stderr)
                return 1
            time.sleep(0.2)
        t_up = time.monotonic() - t_start

        import rospy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from tube_arrange.srv import GetGroundTruth

        rospy.init_node("tube_demo", anonymous=True, disable_signals=True)
        stamps: list[float] = []
        last: list[JointState] = []

        def on_joints(msg: JointState) -> None:
            stamps.append(time.monotonic())
            last[:] = [msg]

        sub = rospy.Subscriber("/joint_states", JointState, on_joints, queue_size=100, tcp_nodelay=True)
        time.sleep(0.5)
        stamps.clear()
        time.sleep(MEASURE_S)
        n = len(stamps)
        rate = (n - 1) / (stamps[-1] - stamps[0]) if n > 1 else 0.0
        sub.unregister()
        rtf = rospy.wait_for_message("/yumi_sim/real_time_factor", Float64, timeout=5.0).data
        rospy.wait_for_service("/yumi_sim/get_ground_truth", timeout=10.0)
        truth = yaml.safe_load(rospy.ServiceProxy("/yumi_sim/get_ground_truth", GetGroundTruth)().state_yaml)
        if not last or n < 2:
            print("demo: no /joint_states received", file=sys.stderr)
            return 1
        js = last[0]
        print(f"demo: cell up in {t_up:.1f} s; scene {scene_path.name}: {len(scene.racks)} rack(s), {scene.n_tubes} tubes")
        print(f"  /joint_states: {rate:.1f} Hz over {MEASURE_S:.0f} s, {len(js.name)} joints; simulator real-time factor {rtf:.3f}")
        for side in ("l", "r"):
            names = [nm for nm in js.name if nm.startswith("yumi_joint_") and nm.endswith("_" + side)]
            q = ", ".join(f"{js.position[js.name.index(nm)]:+.2f}" for nm in names)
            fingers = sum(js.position[js.name.index(nm)] for nm in js.name if nm.startswith(f"gripper_{side}_joint"))
            print(f"  {'left ' if side == 'l' else 'right'} arm [rad]: {q}   gripper opening {fingers * 1000:.1f} mm")
        for rack in truth["racks"]:
            xyz = ", ".join(f"{v:.3f}" for v in rack["pose"]["xyz"])
            print(f"  rack {rack['name']} ({rack['rack_type']}) at ({xyz}) m, ground truth:")
            for row in str(rack["state"]).strip().splitlines():
                print(f"    {row}")
        print(f"  loose tubes: {len(truth.get('loose_tubes') or [])}")
        types = ", ".join(f"{k}={v}" for k, v in sorted((truth.get("tube_types") or {}).items()))
        print(f"  tube types: {types}")
        rospy.signal_shutdown("demo done")
        return 0
    except Exception as exc:  # report any failure as one line, never a traceback
        print(f"demo: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        code = _stop(proc)
        print(f"demo: cell shut down (bring-up exit code {code})")

if __name__ == "__main__":
    sys.exit(main())
