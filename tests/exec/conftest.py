"""Fixtures of the executive tests (the rig itself is in ``exec_rig.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from exec_rig import *  # noqa: E402,F401,F403
from exec_rig import Rig  # noqa: E402,F401
from kinematic_world import KinematicWorld  # noqa: E402,F401


@pytest.fixture
def kin_world():
    return KinematicWorld(HOME, LIMITS[Arm.LEFT].velocity_rad_s)


@pytest.fixture
def rig(kin_world):
    r = Rig(kin_world)
    try:
        r.cycle(3)
        yield r
    finally:
        r.close()
