"""rviz starts headless under Xvfb with the committed config, subscribes to the cell's topics, survives 5 s."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from rosutil import REPO, start_process, stop_process

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RVIZ_CONFIG = REPO / "launch_py" / "rviz" / "cell.rviz"
#: Topics the committed config must show (each a display of the config).
TOPICS = ("/yumi_sim/markers", "/tube_vision/markers", "/tube_planner/markers", "/tube_exec/markers")


def _start_xvfb(log: Path):
    """Xvfb on a display number it picks itself (``-displayfd``); returns (process, ":N")."""
    r, w = os.pipe()
    proc = start_process_fds(["Xvfb", "-displayfd", str(w), "-screen", "0", "1600x1000x24", "-nolisten", "tcp"],
                             log, w)
    os.close(w)
    digits = b""
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not digits.endswith(b"\n"):
        chunk = os.read(r, 16)
        if not chunk:
            break
        digits += chunk
    os.close(r)
    if not digits.strip():
        stop_process(proc)
        pytest.fail(f"Xvfb did not report a display; see {log}")
    return proc, ":" + digits.decode().strip()


def start_process_fds(args, log: Path, fd: int):
    import subprocess

    return subprocess.Popen(list(args), stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True, pass_fds=(fd,))


def _subscribers(topic: str) -> list[str]:
    import rosgraph

    _pubs, subs, _srvs = rosgraph.Master("/pytest_rviz").getSystemState()
    return next((nodes for t, nodes in subs if t == topic), [])


@pytest.mark.skipif(shutil.which("rviz") is None or shutil.which("Xvfb") is None,
                    reason="rviz or Xvfb not installed (tools/apt-packages.txt lists both)")
def test_rviz_starts_headless_with_the_committed_config(ros_master, tmp_path):
    assert RVIZ_CONFIG.is_file()
    xvfb, display = _start_xvfb(tmp_path / "xvfb.log")
    rviz = None
    try:
        env = dict(ros_master, DISPLAY=display)
        rviz = start_process([shutil.which("rviz"), "-d", str(RVIZ_CONFIG)], env=env, log=tmp_path / "rviz.log")
        deadline = time.monotonic() + 60.0
        missing = list(TOPICS)
        while missing and time.monotonic() < deadline and rviz.poll() is None:
            missing = [t for t in TOPICS if not _subscribers(t)]
            time.sleep(0.2)
        log = (tmp_path / "rviz.log").read_text(errors="replace")
        assert rviz.poll() is None, f"rviz exited with {rviz.returncode}:\n{log[-2000:]}"
        assert not missing, f"rviz does not subscribe to {missing}:\n{log[-2000:]}"
        time.sleep(5.0)
        log = (tmp_path / "rviz.log").read_text(errors="replace")
        assert rviz.poll() is None, f"rviz died within 5 s of start:\n{log[-2000:]}"
    finally:
        if rviz is not None:
            stop_process(rviz)
        stop_process(xvfb)
