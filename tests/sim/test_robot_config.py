"""config/robot.yaml and config/sim.yaml: loaded once, every bad value names its key."""

from __future__ import annotations

import copy

import pytest
import yaml

from tube_common.config import config_dir
from tube_common.errors import ConfigError
from tube_common.plan import Arm
from yumi_sim.robot_config import load_robot_config, parse_robot_config
from yumi_sim.sim_config import load_sim_config, parse_sim_config

RAW = yaml.safe_load((config_dir() / "robot.yaml").read_text())
SIM_RAW = yaml.safe_load((config_dir() / "sim.yaml").read_text())


def test_robot_config_loads():
    rc = load_robot_config()
    assert rc.urdf_path.is_file()
    assert all(len(rc.home_rad[arm]) == 7 for arm in Arm)
    assert len(rc.acceleration_limits_rad_s2) == 7 and min(rc.acceleration_limits_rad_s2) > 0
    assert ("yumi_link_5_l", "yumi_link_7_l") in rc.disabled_collision_pairs
    assert ("yumi_link_5_r", "yumi_link_7_r") in rc.disabled_collision_pairs
    assert rc.table.contains_xy(0.4, 0.0) and not rc.table.contains_xy(2.0, 0.0)


def test_sim_config_loads():
    cfg = load_sim_config()
    assert cfg.time_step_s == pytest.approx(0.004) and cfg.joint_states_rate_hz >= 200.0


def _set(raw, path, value):
    d = raw
    for k in path[:-1]:
        d = d[k]
    if value is KeyError:
        del d[path[-1]]
    else:
        d[path[-1]] = value
    return raw


# (path into the YAML, bad value (KeyError: delete it), key named in the error)
ROBOT_BAD = [
    (("urdf",), "urdf/none.urdf", "urdf"),
    (("table", "thickness_m"), -1.0, "table.thickness_m"),
    (("table", "size_xy_m"), [1.0], "table.size_xy_m"),
    (("home_rad", "left"), [0.0] * 6, "home_rad.left"),
    (("home_rad", "right"), [0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0], "home_rad.right[3]"),
    (("acceleration_limits_rad_s2",), [1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0], "acceleration_limits_rad_s2[3]"),
    (("jerk_limits_rad_s3",), KeyError, "jerk_limits_rad_s3"),
    (("workspace_world_m", "x"), [0.5, 0.3], "workspace_world_m.x"),
    (("disabled_collision_pairs",), [["a"]], "disabled_collision_pairs[0]"),
    (("gripper", "max_force_n"), "strong", "gripper.max_force_n"),
]


@pytest.mark.parametrize("path,value,key", ROBOT_BAD, ids=[".".join(b[0]) for b in ROBOT_BAD])
def test_bad_robot_values_name_their_key(path, value, key):
    with pytest.raises(ConfigError) as info:
        parse_robot_config(_set(copy.deepcopy(RAW), path, value))
    assert info.value.key == key


SIM_BAD = [
    (("physics", "time_step_s"), 0.5, "sim.physics.time_step_s"),
    (("physics", "substeps"), 2.5, "sim.physics.substeps"),
    (("physics", "contact_breaking_threshold_m"), 0.0, "sim.physics.contact_breaking_threshold_m"),
    (("physics", "contact_breaking_threshold_m"), KeyError, "sim.physics.contact_breaking_threshold_m"),
    (("node", "joint_states_rate_hz"), 100.0, "sim.node.joint_states_rate_hz"),
    (("grasp",), KeyError, "sim.grasp"),
]


@pytest.mark.parametrize("path,value,key", SIM_BAD, ids=[".".join(b[0]) for b in SIM_BAD])
def test_bad_sim_values_name_their_key(path, value, key):
    with pytest.raises(ConfigError) as info:
        parse_sim_config(_set(copy.deepcopy(SIM_RAW), path, value))
    assert info.value.key == key


def test_the_nearer_arm_reaches_every_workspace_corner_pointing_down():
    import itertools

    from sim_kin import solve_tcp_down
    from yumi_sim.scene import load_scene
    from yumi_sim.world import SimWorld

    rc = load_robot_config()
    seeds = {Arm.RIGHT: [[0.5, -1.0, -1.5, 0.3, 0.5, 1.0, 0.0], [-0.5, -1.2, -0.5, 0.5, 1.5, 1.0, 0.0]],
             Arm.LEFT: [[-0.5, -1.0, 1.5, 0.3, -0.5, 1.0, 0.0], [0.5, -1.2, 0.5, 0.5, -1.5, 1.0, 0.0]]}
    with SimWorld(load_scene(config_dir() / "scenes" / "default.yaml")) as world:
        for x, y, z in itertools.product(rc.workspace_x_world_m, rc.workspace_y_world_m, (0.08, 0.26)):
            arm = Arm.LEFT if y > 0 else Arm.RIGHT
            assert any(solve_tcp_down(world, arm, [x, y, z], seed_rad=s) is not None for s in seeds[arm]), (x, y, z)
