"""``tube-bringup [--scene FILE] [--rviz] [--gui]``: bring the whole cell up, and down again.

1. Validates the scene (a bad one: one line on stderr, exit 2, nothing started).
2. Starts a ROS master if none answers at ``ROS_MASTER_URI`` (default http://127.0.0.1:11311;
   only for a loopback URI).
3. Starts the nodes of :func:`cell_nodes` one after the other, each once the previous one is
   ready (its readiness check passes): the simulator, robot_state_publisher, and with
   ``--rviz`` rviz with ``launch_py/rviz/cell.rviz``. More nodes (vision, planner daemon,
   executive) are added to that list.
4. Waits. Ctrl-C or SIGTERM, or a required node dying, stops every process it started
   (SIGINT, then SIGTERM, then SIGKILL, newest first), the master last if it started it.

Exit codes: 0 stopped on request, 1 a node failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence
from urllib.parse import urlparse

from tube_common.errors import TubeError
from yumi_sim.scene import default_scene_path, load_scene

__all__ = ["NodeSpec", "cell_nodes", "find_robot_state_publisher", "stop_group", "Launcher", "main"]

REPO = Path(__file__).resolve().parents[1]
RVIZ_CONFIG = REPO / "launch_py" / "rviz" / "cell.rviz"
DEFAULT_MASTER_URI = "http://127.0.0.1:11311"
#: robot_state_publisher's TF rate [Hz]: it publishes on every /joint_states message up to this.
RSP_PUBLISH_FREQUENCY_HZ = 250.0


def _say(text: str) -> None:
    print(f"tube-bringup: {text}", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class NodeSpec:
    """One process of the cell.

    Attributes:
        name: short name for messages and the log file.
        argv: the command.
        ready: returns True once the node is up (polled after start); None: ready at once.
        ready_timeout_s: how long to wait for ``ready`` [s].
        required: the cell stops when this node dies.
    """

    name: str
    argv: tuple[str, ...]
    ready: Callable[[], bool] | None = field(default=None, compare=False)
    ready_timeout_s: float = 60.0
    required: bool = True


def stop_group(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """Stop a child started in its own session: SIGINT, then SIGTERM, then SIGKILL to its whole
    process group (nothing it started survives); returns its exit code."""
    for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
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
    try:  # anything the child left behind in its group
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    return proc.wait()


def find_robot_state_publisher() -> str:
    """Path of the robot_state_publisher executable (Debian or /opt/ros layouts).

    Raises:
        TubeError: not installed.
    """
    candidates = [Path("/usr/lib/robot_state_publisher/robot_state_publisher"),
                  Path("/usr/bin/robot_state_publisher")]
    candidates += sorted(Path("/opt/ros").glob("*/lib/robot_state_publisher/robot_state_publisher"))
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
    found = shutil.which("robot_state_publisher")
    if found:
        return found
    raise TubeError("robot_state_publisher is not installed (run make setup)")


def _param_set(name: str) -> Callable[[], bool]:
    def check() -> bool:
        import rosgraph

        try:
            return bool(rosgraph.Master("/tube_bringup").hasParam(name))
        except Exception:
            return False
    return check


def _service_up(name: str) -> Callable[[], bool]:
    def check() -> bool:
        import rosgraph

        try:
            rosgraph.Master("/tube_bringup").lookupService(name)
            return True
        except Exception:
            return False
    return check


def _topic_published(name: str) -> Callable[[], bool]:
    def check() -> bool:
        import rosgraph

        try:
            return any(t == name for t, _ in rosgraph.Master("/tube_bringup").getPublishedTopics(""))
        except Exception:
            return False
    return check


#: niceness of the planner daemon: it plans while the robot moves, below the simulator and executive
PLANNER_NICE = 10


def cell_nodes(scene: Path, *, gui: bool = False, rviz: bool = False, cell_only: bool = False) -> list[NodeSpec]:
    """The processes of the cell, in start order. Add new nodes here.

    ``cell_only``: just the simulated hardware (simulator and robot_state_publisher), without
    vision, the planner daemon and the executive.
    """
    import yaml

    py = sys.executable
    sim_argv = [py, "-m", "yumi_sim.node", "--scene", str(scene)] + (["--gui"] if gui else [])
    nodes = [
        NodeSpec("yumi_sim", tuple(sim_argv), ready=_service_up("/yumi_sim/get_ground_truth")),
        NodeSpec("robot_state_publisher",
                 (find_robot_state_publisher(), f"_publish_frequency:={RSP_PUBLISH_FREQUENCY_HZ}"),
                 ready=_topic_published("/tf")),
    ]
    if not cell_only:
        types = {ch: t.name for ch, t in load_scene(scene).tube_types.items()}
        nodes += [
            NodeSpec("tube_vision", (py, "-m", "tube_vision.node"), ready=_service_up("/tube_vision/recognise")),
            NodeSpec("tube_planner_daemon",
                     (py, "-m", "tube_planner_daemon.node", f"_nice:={PLANNER_NICE}",
                      "_tube_types:=" + yaml.safe_dump(types, default_flow_style=True).strip()),
                     ready=_service_up("/tube_planner/plan")),
            NodeSpec("tube_exec", (py, "-m", "tube_exec.node"), ready=_service_up("/tube_exec/arrange"),
                     ready_timeout_s=90.0),
        ]
    if rviz:
        rviz_bin = shutil.which("rviz") or "/usr/bin/rviz"
        nodes.append(NodeSpec("rviz", (rviz_bin, "-d", str(RVIZ_CONFIG)), required=False))
    return nodes


def master_online(uri: str) -> bool:
    """True when a ROS master answers at ``uri``."""
    import rosgraph

    return bool(rosgraph.is_master_online(uri))


class Launcher:
    """Starts processes in their own process groups and stops every one of them.

    Args:
        env: environment of the children.
        log_dir: each child's output goes to ``<log_dir>/<name>.log``.
    """

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen, bool]] = []
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, argv: Sequence[str], required: bool = True) -> subprocess.Popen:
        """Start one child (own session, output to its log file)."""
        with open(self.log_dir / f"{name}.log", "ab") as log:
            proc = subprocess.Popen(list(argv), env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs.append((name, proc, required))
        return proc

    def dead_required(self) -> tuple[str, int] | None:
        """(name, exit code) of a required child that has exited, or None."""
        for name, proc, required in self.procs:
            code = proc.poll()
            if required and code is not None:
                return name, code
        return None

    def stop_all(self, timeout_s: float = 10.0) -> None:
        """Stop every child, newest first: SIGINT, then SIGTERM, then SIGKILL to its group."""
        for name, proc, _ in reversed(self.procs):
            stop_group(proc, timeout_s)
            proc.wait()
        self.procs.clear()


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="tube-bringup", description="Bring up the simulated tube-arranging cell.")
    parser.add_argument("--scene", type=Path, default=None, help="scene file (default config/scenes/default.yaml)")
    parser.add_argument("--rviz", action="store_true", help="also start rviz with launch_py/rviz/cell.rviz")
    parser.add_argument("--gui", action="store_true", help="open the pybullet GUI of the simulator")
    parser.add_argument("--cell-only", action="store_true",
                        help="only the simulated hardware: no vision, planner daemon or executive")
    return parser.parse_args(argv)


def _wait_ready(spec: NodeSpec, proc: subprocess.Popen, stop: threading.Event) -> str | None:
    """None when ready; otherwise why not."""
    if spec.ready is None:
        return None
    deadline = time.monotonic() + spec.ready_timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        if proc.poll() is not None:
            return f"{spec.name} exited with code {proc.returncode} while starting"
        if spec.ready():
            return None
        time.sleep(0.1)
    return "interrupted" if stop.is_set() else f"{spec.name} not ready after {spec.ready_timeout_s:.0f} s"


def main(argv: Sequence[str] | None = None) -> int:
    """Bring the cell up and wait; returns the exit code."""
    args = _parse_args(argv)
    scene_path = (args.scene if args.scene is not None else default_scene_path()).resolve()
    try:
        load_scene(scene_path)
        nodes = cell_nodes(scene_path, gui=args.gui, rviz=args.rviz, cell_only=args.cell_only)
    except TubeError as exc:
        _say(str(exc))
        return 2
    if args.rviz and not RVIZ_CONFIG.is_file():
        _say(f"rviz config {RVIZ_CONFIG} missing")
        return 2

    env = dict(os.environ)
    env.setdefault("ROS_MASTER_URI", DEFAULT_MASTER_URI)
    env.setdefault("ROS_IP", "127.0.0.1")
    env["PYTHONUNBUFFERED"] = "1"
    os.environ["ROS_MASTER_URI"] = env["ROS_MASTER_URI"]
    uri = env["ROS_MASTER_URI"]
    ros_home = Path(env.get("ROS_HOME", Path.home() / ".ros"))
    log_dir = Path(env.get("ROS_LOG_DIR", ros_home / "log")) / "tube_bringup"

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    launcher = Launcher(env, log_dir)
    master: Launcher | None = None
    code = 0
    try:
        if not master_online(uri):
            parsed = urlparse(uri)
            if parsed.hostname not in ("127.0.0.1", "localhost") or parsed.port is None:
                _say(f"no ROS master answers at {uri}, and it is not a loopback address I could start one on")
                return 1
            master = Launcher(env, log_dir)
            master.start("rosmaster", [sys.executable, "/usr/bin/rosmaster", "--core", "-p", str(parsed.port)])
            deadline = time.monotonic() + 20.0
            while not master_online(uri):
                if time.monotonic() > deadline or master.dead_required() or stop.is_set():
                    _say(f"could not start a ROS master at {uri} (see {log_dir / 'rosmaster.log'})")
                    return 1
                time.sleep(0.1)
            _say(f"started a ROS master at {uri}")
        for spec in nodes:
            proc = launcher.start(spec.name, spec.argv, spec.required)
            why = _wait_ready(spec, proc, stop)
            if why == "interrupted":
                break
            if why is not None:
                _say(f"{why} (see {log_dir / (spec.name + '.log')})")
                code = 1
                break
            _say(f"{spec.name} up")
        else:
            _say(f"cell up ({', '.join(s.name for s in nodes)}); Ctrl-C stops it")
        while code == 0 and not stop.is_set():
            dead = launcher.dead_required()
            if dead is not None:
                _say(f"{dead[0]} exited with code {dead[1]} (see {log_dir / (dead[0] + '.log')}); stopping the cell")
                code = 1
                break
            stop.wait(0.2)
    finally:
        launcher.stop_all()
        if master is not None:
            master.stop_all()
        _say("stopped")
    return code


if __name__ == "__main__":
    sys.exit(main())
