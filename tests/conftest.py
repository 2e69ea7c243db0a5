"""Shared fixtures: one real ROS master per test session on a free loopback port."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rosutil import (  # noqa: E402
    free_port, make_cell_config, python, ros_env, start_process, stop_process, wait_for_port,
)


@pytest.fixture(scope="session")
def ros_master(tmp_path_factory):
    """Start ``rosmaster --core`` on a free port; yields the environment for ROS children.

    The test process itself is pointed at the same master (``os.environ``), so that a test may
    call ``rospy.init_node`` once (see :func:`rospy_node`). In the returned environment (for
    children only) ``TUBE_CONFIG_DIR`` points at a copy of ``config/`` with free EGM and CAN ports
    (:func:`rosutil.make_cell_config`).
    """
    home = tmp_path_factory.mktemp("ros_home")
    port = free_port()
    env = ros_env(port, home)
    env["TUBE_CONFIG_DIR"] = str(make_cell_config(home / "config"))
    proc = start_process([python(), "/usr/bin/rosmaster", "--core", "-p", str(port)], env=env,
                         log=home / "rosmaster.log")
    try:
        wait_for_port(port, 20.0)
        # The test process talks to the same master; its own configuration stays the shipped one
        # (only ROS children get the private copy), so later tests see what they expect.
        ros_keys = [k for k in env if k.startswith("ROS_")]
        saved = {k: os.environ.get(k) for k in ros_keys}
        os.environ.update({k: env[k] for k in ros_keys})
        yield env
    finally:
        stop_process(proc)
        for k, v in saved.items() if "saved" in locals() else ():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="session")
def rospy_node(ros_master):
    """``rospy.init_node`` once per session in the test process (rospy allows only one)."""
    import rospy

    rospy.init_node("pytest_client", anonymous=True, disable_signals=True)
    yield rospy
    rospy.signal_shutdown("tests done")


# Property tests are seeded like every other randomness of the suite: the same examples on every
# run (CI on a clean clone must not flake on a new draw); explore more with
# ``HYPOTHESIS_PROFILE=explore``.
from hypothesis import settings as _hyp_settings  # noqa: E402

_hyp_settings.register_profile("ci", derandomize=True, print_blob=True)
_hyp_settings.register_profile("explore", derandomize=False)
_hyp_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
