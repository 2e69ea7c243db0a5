"""The planner daemon core (ROS-free): requests as text, replies as values, reported failures."""

from __future__ import annotations

import json

import pytest
import yaml

from tube_common.plan import move_plan_to_dict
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
