"""gripper.yaml: the shipped file loads; each bad value is named by its key."""

from __future__ import annotations

import copy

import pytest
import yaml

from tube_common.config import config_dir
from tube_common.errors import ConfigError
from tube_common.plan import Arm
from tube_exec.gripper.config import gripper_config_from_dict, load_gripper_config


def _shipped() -> dict:
    return yaml.safe_load((config_dir() / "gripper.yaml").read_text())


def test_shipped_config_loads():
    cfg = load_gripper_config()
    assert cfg.bus.interface == "socketcand" and cfg.bus.host == "127.0.0.1"
    assert cfg.node(Arm.LEFT) == 1 and cfg.node(Arm.RIGHT) == 2
    assert cfg.timing.heartbeat_timeout_s > cfg.timing.heartbeat_period_s


@pytest.mark.parametrize(
    "path, value, key",
    [
        (("bus", "interface"), "pcan", "gripper.bus.interface"),  # not a supported interface
        (("bus", "port"), 70000, "gripper.bus.port"),
        (("bus", "channel"), "", "gripper.bus.channel"),
        (("nodes", "left"), 0, "gripper.nodes.left"),
        (("nodes", "right"), 1, "gripper.nodes"),  # same node as left
        (("nodes", "middle"), 3, "gripper.nodes.middle"),
        (("timing", "heartbeat_timeout_s"), 0.01, "gripper.timing.heartbeat_timeout_s"),  # below the period
        (("timing", "ack_timeout_s"), "fast", "gripper.timing.ack_timeout_s"),
        (("timing", "command_timeout_s"), 1.0, "gripper.timing.command_timeout_s"),  # below motion timeout
        (("grip", "stall_margin_m"), 0.5, "gripper.grip.stall_margin_m"),
        (("grip", "squeeze_m"), float("nan"), "gripper.grip.squeeze_m"),
        (("grip", "stall_margin_m"), 0.005, "gripper.grip.stall_margin_m"),  # not below squeeze_m
        (("sim", "max_clients"), 2.5, "gripper.sim.max_clients"),
    ],
)
def test_bad_value_names_its_key(path, value, key):
    d = copy.deepcopy(_shipped())
    d[path[0]][path[1]] = value
    with pytest.raises(ConfigError) as err:
        gripper_config_from_dict(d)
    assert err.value.key == key


@pytest.mark.parametrize("section", ["bus", "nodes", "timing", "grip", "sim"])
def test_missing_section_is_named(section):
    d = _shipped()
    del d[section]
    with pytest.raises(ConfigError, match=f"gripper.{section}: missing"):
        gripper_config_from_dict(d)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_gripper_config(tmp_path / "gripper.yaml")
