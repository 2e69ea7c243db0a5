"""Helpers for tests against a real ROS master: free ports, process start and clean stop."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = REPO / ".venv" / "bin"


from launch_py.cellconfig import free_port, make_cell_config  # noqa: E402,F401  (shared with the demo)


def wait_for_port(port: int, timeout_s: float = 10.0) -> None:
    """Block until something accepts TCP connections on 127.0.0.1:port, or raise TimeoutError."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


def start_process(args: Sequence[str], env: dict[str, str] | None = None, log: Path | None = None) -> subprocess.Popen:
    """Start a child in its own process group (so that stop_process can end all it started)."""
    out = open(log, "wb") if log is not None else subprocess.DEVNULL
    return subprocess.Popen(
        list(args), env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
    )


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """SIGINT the child's process group, then SIGTERM, then SIGKILL; return its exit code."""
    if proc.poll() is None:
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(wait)
                break
            except subprocess.TimeoutExpired:
                continue
    # Make sure no grandchild survives in the group.
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    return proc.wait()


def ros_env(master_port: int, home: Path) -> dict[str, str]:
    """Environment for ROS children: loopback master on master_port, logs under home."""
    env = dict(os.environ)
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{master_port}",
        ROS_IP="127.0.0.1",
        ROS_HOME=str(home),
        ROS_LOG_DIR=str(home / "log"),
        ROS_PACKAGE_PATH=f"{REPO}:/usr/share",
        PYTHONUNBUFFERED="1",
    )
    env.pop("ROS_HOSTNAME", None)
    return env


def python() -> str:
    """The venv's interpreter (sees rospy, the generated messages and the project)."""
    exe = VENV_BIN / "python"
    return str(exe if exe.exists() else sys.executable)

