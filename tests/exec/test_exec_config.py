"""Configuration of EGM and the executive: loaded once, every bad value names its key."""

from __future__ import annotations

import pytest
import yaml

from tube_common.config import config_dir
from tube_common.errors import ConfigError
from tube_common.plan import Arm
from tube_exec.exec_config import load_egm_config, load_executive_config, parse_egm_config, parse_executive_config


def test_shipped_files_load():
    egm = load_egm_config()
    assert egm.sensor_ports == {Arm.LEFT: 6511, Arm.RIGHT: 6512} and egm.sample_time_s == 0.004
    assert egm.controller.comm_timeout_s == 1.0
    ex = load_executive_config()
    assert ex.faults.start_tolerance_rad == 0.01


@pytest.mark.parametrize(
    "path, value, key",
    [
        (("sensor_ports", "left"), 70000, "egm.sensor_ports.left"),  # not a port
        (("controller", "comm_timeout_s"), "1s", "egm.controller.comm_timeout_s"),  # not a number
        (("controller", "supervision", "torque_cycles"), 1.5, "egm.controller.supervision.torque_cycles"),
    ],
)
def test_bad_egm_values_name_their_key(path, value, key):
    raw = yaml.safe_load((config_dir() / "egm.yaml").read_text())
    t = raw
    for p in path[:-1]:
        t = t[p]
    t[path[-1]] = value
    with pytest.raises(ConfigError) as e:
        parse_egm_config(raw)
    assert e.value.key == key


@pytest.mark.parametrize(
    "path, value, key",
    [
        (("loop", "structure"), "fork", "executive.loop.structure"),
        (("timing", "acceleration_scale"), 1.5, "executive.timing.acceleration_scale"),
        (("faults", "stale_reads"), 0, "executive.faults.stale_reads"),
        (("execution", "release_above_seat_m"), 0.5, "executive.execution.release_above_seat_m"),
    ],
)
def test_bad_executive_values_name_their_key(path, value, key):
    raw = yaml.safe_load((config_dir() / "executive.yaml").read_text())
    raw[path[0]][path[1]] = value
    with pytest.raises(ConfigError) as e:
        parse_executive_config(raw)
    assert e.value.key == key


def test_missing_section_is_named():
    raw = yaml.safe_load((config_dir() / "executive.yaml").read_text())
    del raw["faults"]
    with pytest.raises(ConfigError, match="executive.faults"):
        parse_executive_config(raw)
