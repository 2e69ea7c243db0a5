"""What planning ahead is given: the racks and the arms as the moves being executed will leave them."""

from __future__ import annotations

import pytest
import yaml

from tube_common.errors import TubeError
from tube_common.plan import Arm, GraspSpec, GripperStep, HoleRef, JointPathStep, MovePlan
from tube_common.robot import ARM_JOINT_NAMES
from tube_exec.arrange import Observation, observation_after
from tube_exec.conversions import joints_after, observation_from_state_yaml

STATE_YAML = yaml.safe_dump({
    "racks": [{"name": "main", "rack_type": "rack_5x10",
               "pose": {"xyz": [0.4, 0.0, 0.0], "rpy": [0.0, 0.0, -1.5707963]},
               "state": "1 . 2\n. . .\n"}],
    "tube_types": {"1": "blue_cap_16x100", "2": "red_cap_13x75"},
}, sort_keys=False)
G = GraspSpec(0, 0.0, 0.05, 0.0, 0.02)


def _move(t, src, dst, arm=Arm.RIGHT, end=None):
    start = tuple(0.0 for _ in range(7))
    steps = (JointPathStep("approach", arm, (start, tuple(0.1 for _ in range(7)))),
             GripperStep("grip", arm, "grip", 0.013, 5.0, expect_object=True),
             JointPathStep("retreat", arm, (tuple(0.1 for _ in range(7)), end or tuple(0.2 for _ in range(7)))))
    return MovePlan(t, HoleRef("main", *src), HoleRef("main", *dst), arm, G, steps)


def test_the_racks_after_the_moves_keep_poses_and_types():
    obs = observation_from_state_yaml(True, "", STATE_YAML)
    after = observation_after(obs, (_move("1", (0, 0), (1, 1)), _move("2", (0, 2), (0, 0))))
    assert after.racks == {"main": ("2..", ".1.")}
    doc = yaml.safe_load(after.state_yaml)
    assert doc["racks"][0]["pose"] == {"xyz": [0.4, 0.0, 0.0], "rpy": [0.0, 0.0, -1.5707963]}
    assert doc["racks"][0]["rack_type"] == "rack_5x10" and doc["tube_types"]["2"] == "red_cap_13x75"
    assert observation_from_state_yaml(True, "", after.state_yaml).racks == after.racks
    assert obs.racks == {"main": ("1.2", "...")}  # the observation itself is unchanged


@pytest.mark.parametrize("move, message", [
    (_move("2", (0, 0), (1, 1)), "move 2 main[0,0] -> main[1,1]: main[0,0] holds '1'"),
    (_move("1", (0, 0), (0, 2)), "move 1 main[0,0] -> main[0,2]: main[0,2] is not empty"),
    (_move("1", (0, 0), (4, 4)), "move 1 main[0,0] -> main[4,4]: no target hole main[4,4] in the racks seen"),
])
def test_moves_that_do_not_fit_the_racks_are_refused_by_name(move, message):
    obs = observation_from_state_yaml(True, "", STATE_YAML)
    with pytest.raises(TubeError) as err:
        observation_after(obs, (move,))
    assert str(err.value) == message


def test_a_failed_recognition_cannot_be_planned_from():
    with pytest.raises(TubeError, match="cannot plan ahead from a failed recognition: no rack seen"):
        observation_after(Observation(False, "no rack seen"), ())


def test_each_arm_ends_at_its_last_waypoint():
    names = list(ARM_JOINT_NAMES[Arm.LEFT] + ARM_JOINT_NAMES[Arm.RIGHT])
    pos = [float(i) for i in range(14)]
    end = tuple(0.5 + i for i in range(7))
    out = joints_after(names, pos, (_move("1", (0, 0), (1, 1), Arm.RIGHT, end),))
    assert out[:7] == pos[:7] and out[7:] == list(end)  # the left arm stays where it was


def test_joint_states_that_lack_a_moving_arm_are_refused():
    names = list(ARM_JOINT_NAMES[Arm.LEFT])
    with pytest.raises(TubeError, match="joint state lacks yumi_joint_1_r"):
        joints_after(names, [0.0] * 7, (_move("1", (0, 0), (1, 1), Arm.RIGHT),))
    with pytest.raises(TubeError, match="joint state has 7 names but 6 positions"):
        joints_after(names, [0.0] * 6, ())
