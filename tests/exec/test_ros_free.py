"""The executive's cores and the controller emulator import no rospy (thin ROS adapters only)."""

from __future__ import annotations

import subprocess
import sys

MODULES = [
    "tube_exec.egm",
    "tube_exec.limits",
    "tube_exec.trajectory",
    "tube_exec.streamer",
    "tube_exec.egm_client",
    "tube_exec.faults",
    "tube_exec.rt_loop",
    "tube_exec.loop_process",
    "tube_exec.executor",
    "tube_exec.exec_config",
    "yumi_sim.egm_controller",
]


def test_no_rospy_in_the_executive_cores():
    code = "import sys\n" + "".join(f"import {m}\n" for m in MODULES) + (
        "bad = [m for m in sys.modules if m == 'rospy' or m.startswith('rospy.')]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
