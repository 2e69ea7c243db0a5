"""The planner daemon core (ROS-free): requests as text, replies as values, reported failures."""

from __future__ import annotations

import json

import pytest
import yaml

from tube_common.plan import Arm, move_plan_to_dict
from tube_common.robot import ARM_JOINT_NAMES
from tube_planner_daemon.daemon import PlannerDaemon

from planner_scenes import TYPES

STATE = {
    "racks": [{
        "name": "main", "rack_type": "rack_5x10",
        "pose": {"xyz": [0.40, 0.0, 0.0], "rpy": [0.0, 0.0, -1.5707963]},
        "state": "1 . . . . . . . . .\n" + ". . . . . . . . . .\n" * 3 + ". . . . . . . . . 2",
    }],
    "tube_types": TYPES,
}
GOAL = {"main": ". . . . 1 . . . . .\n" + ". . . . . . . . . .\n" * 3 + ". . . . 2 . . . . ."}


@pytest.fixture(scope="module")
def daemon():
    d = PlannerDaemon(TYPES)
    yield d
    d.close()


def test_plan_reply_carries_moves_json_and_markers(daemon):
    reply = daemon.plan(yaml.safe_dump(STATE), yaml.safe_dump(GOAL))
    assert reply.status == "solved", reply.reason
    assert len(reply.moves) == 2
    plan = json.loads(reply.plan_json)
    assert plan["n_moves"] == 2 and "exploration" in plan
    kinds = [m.kind for m in reply.markers]
    assert kinds[0] == "delete_all" and "arrow" in kinds and "line_strip" in kinds and "line_list" in kinds
    ids = [(m.ns, m.marker_id) for m in reply.markers]
    assert len(ids) == len(set(ids))


def test_incremental_returns_one_move(daemon):
    reply = daemon.plan(yaml.safe_dump(STATE), yaml.safe_dump(GOAL), incremental=True)
    assert reply.status == "solved" and len(reply.moves) == 1
    assert json.loads(reply.plan_json)["remaining"]


def test_reported_failure_is_remembered_and_changes_the_next_plan(daemon):
    first = daemon.plan(yaml.safe_dump(STATE), yaml.safe_dump(GOAL))
    m = first.moves[0]
    ok, message = daemon.report_failure(yaml.safe_dump(STATE), move_plan_to_dict(m), "pick", "object lost")
    assert ok, message
    assert "recorded pick failure" in message and daemon.weight_map_size() >= 1
    again = daemon.plan(yaml.safe_dump(STATE), yaml.safe_dump(GOAL))
    # The record forbids that pick in that neighbourhood: the new plan does not start with it
    # (it first changes the tube's neighbourhood, or avoids the tube).
    assert again.status == "solved", again.reason
    assert again.moves[0].from_hole != m.from_hole


@pytest.mark.parametrize("state, goal, policy, message", [
    ("racks: [", "{}", "both", "malformed YAML"),
    ("{}", "{}", "both", "'racks' list"),
    (yaml.safe_dump(STATE), yaml.safe_dump({"nope": "1"}), "both", "names rack 'nope'"),
    (yaml.safe_dump(STATE), yaml.safe_dump(GOAL), "middle", "arm_policy 'middle'"),
])
def test_bad_requests_are_invalid_with_one_line(daemon, state, goal, policy, message):
    reply = daemon.plan(state, goal, arm_policy=policy)
    assert reply.status == "invalid" and message in reply.reason and "\n" not in reply.reason


def test_joint_state_partial_arm_is_rejected(daemon):
    reply = daemon.plan(yaml.safe_dump(STATE), yaml.safe_dump(GOAL), ["yumi_joint_1_l"], [0.0])
    assert reply.status == "invalid" and "joint_state lacks" in reply.reason


def test_warm_up_builds_the_footprint_tables_of_every_rack_type():
    from tube_common.config import load_rack_types
    from tube_planner_daemon import footprint

    built = PlannerDaemon(TYPES).warm_up()
    assert built == tuple(sorted(load_rack_types()))
    cached = {key[2].name for key in footprint._CACHE}
    assert set(built) <= cached
    assert PlannerDaemon({"1": "no_such_tube"}).warm_up() == ()


def test_incremental_reply_that_completes_the_plan_ends_at_home(daemon):
    # (a tube of its own: the module's daemon keeps the failures other tests recorded)
    empty = ". . . . . . . . . .\n"
    one = dict(STATE, racks=[dict(STATE["racks"][0], state=empty * 2 + ". . . 2 . . . . . .\n" + empty * 2)])
    goal = {"main": empty * 2 + ". . . . . . 2 . . .\n" + empty * 2}
    reply = daemon.plan(yaml.safe_dump(one), yaml.safe_dump(goal), incremental=True)
    assert reply.status == "solved" and len(reply.moves) == 1, reply.reason
    assert not json.loads(reply.plan_json)["remaining"]
    assert reply.moves[0].steps[-1].name == "home"  # the last move of a plan takes the arm home
    two = daemon.plan(yaml.safe_dump(STATE), yaml.safe_dump(GOAL), incremental=True)
    assert two.moves[0].steps[-1].name != "home"  # more follow: the next starts where this one ends


def test_planning_after_an_incremental_reply_goes_on_with_its_task_plan():
    from tube_exec.arrange import observation_after
    from tube_exec.conversions import joints_after, observation_from_state_yaml

    empty = ". . . . . . . . . .\n"
    state = dict(STATE, racks=[dict(STATE["racks"][0], state="1 . . . . . . . . .\n" + empty * 2
                                    + ". . . 2 . . . . . .\n" + ". . . . . . . 1 . .\n")])
    goal = {"main": ". . . . . 1 . . . .\n" + empty + ". . . . . . 2 . . .\n" + empty + ". . . . . 1 . . . .\n"}
    daemon = PlannerDaemon(TYPES)  # no failures recorded by other tests
    whole = daemon.plan(yaml.safe_dump(state), yaml.safe_dump(goal))
    first = daemon.plan(yaml.safe_dump(state), yaml.safe_dump(goal), incremental=True)
    assert whole.status == first.status == "solved" and len(whole.moves) >= 3 and len(first.moves) == 1
    obs = observation_from_state_yaml(True, "", yaml.safe_dump(state))
    after = observation_after(obs, first.moves)
    names = list(ARM_JOINT_NAMES[Arm.LEFT] + ARM_JOINT_NAMES[Arm.RIGHT])
    home = daemon._planner.home
    q = joints_after(names, list(home[Arm.LEFT]) + list(home[Arm.RIGHT]), first.moves)
    rest = daemon.plan(after.state_yaml, yaml.safe_dump(goal), names, q)
    assert rest.status == "solved", rest.reason
    logical = lambda ms: [(m.tube_type, m.from_hole, m.to_hole) for m in ms]
    assert logical(first.moves + rest.moves) == logical(whole.moves)  # the same moves as the whole plan
    assert "the rest of the previous (incremental) plan" in rest.plan_json
    again = daemon.plan(after.state_yaml, yaml.safe_dump(goal), names, q)  # used once only
    assert "the rest of the previous (incremental) plan" not in again.plan_json
    daemon.close()
