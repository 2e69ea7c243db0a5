"""How an arm that stopped mid-move gets clear without losing its tube (``plan_retreat``).

A synthetic move in a joint space whose first two coordinates are the TCP's x and height [m]
(the TCP is at (x, 0, height)): the source hole at x = 0, the target at x = 0.3,
both seats at height 0, the tops of the straight pick-up / place-down lines 0.10 m higher.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.plan import Arm, GripperStep, HoleRef, JointPathStep, MovePlan
from tube_exec.cell_executor import OpenGripper, RetreatPath, plan_retreat

RELEASE_M = 0.02


def q(x: float, z: float) -> tuple[float, ...]:
    return (x, z, 0.0, 0.0, 0.0, 0.0, 0.0)


def line(x: float, z0: float, z1: float, n: int = 11) -> tuple[tuple[float, ...], ...]:
    return tuple(q(x, z) for z in np.linspace(z0, z1, n))


HOME = q(-0.2, 0.3)
SRC_TOP, SRC_SEAT = q(0.0, 0.10), q(0.0, 0.0)
DST_TOP, DST_SEAT = q(0.3, 0.10), q(0.3, 0.0)
ARM = Arm.LEFT
STEPS = (
    GripperStep("open", ARM, "open", 0.025),
    JointPathStep("approach", ARM, (HOME, q(-0.1, 0.2), SRC_TOP)),
    JointPathStep("descend_pick", ARM, line(0.0, 0.10, 0.0), linear=True),
    GripperStep("grip", ARM, "grip", 0.013, 8.0, expect_object=True),
    JointPathStep("lift", ARM, line(0.0, 0.0, 0.10), linear=True),
    JointPathStep("transit", ARM, (SRC_TOP, q(0.15, 0.2), DST_TOP)),
    JointPathStep("descend_place", ARM, line(0.3, 0.10, 0.0), linear=True),
    GripperStep("release", ARM, "open", 0.025),
    JointPathStep("retreat", ARM, line(0.3, 0.0, 0.10), linear=True),
)


MOVE = MovePlan("2", HoleRef("main", 1, 3), HoleRef("main", 0, 9), ARM, None, STEPS)  # grasp unused here


def dist(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a)[:2] - np.asarray(b)[:2]))


def tcp(q_):
    return np.array([q_[0], 0.0, q_[1]])


def plan(step: str, holding: bool, at, move=MOVE):
    return plan_retreat(move, step, holding, at, tcp, RELEASE_M)


def where_opened(actions, q_now):
    """The arm's position at each OpenGripper (the end of the path before it, or where it stopped)."""
    pos, out = q_now, []
    for a in actions:
        if isinstance(a, OpenGripper):
            out.append(pos)
        else:
            assert dist(a.waypoints_rad[0], pos) < 1e-9, "a path starts where the arm is"
            pos = a.waypoints_rad[-1]
    return out, pos


def test_holding_low_in_the_target_hole_lets_go_there_and_rises():
    at = q(0.3, 0.015)
    acts = plan("descend_place", True, at)
    assert isinstance(acts[0], OpenGripper) and acts[0].width_m == 0.025
    assert [type(a) for a in acts] == [OpenGripper, RetreatPath] and acts[1].name == "retreat"
    assert acts[1].waypoints_rad[0] == at and dist(acts[1].waypoints_rad[-1], DST_TOP) < 1e-9


def test_holding_high_above_the_target_hole_carries_the_tube_back_to_its_source():
    """The CI failure of 2026-12-13: a tube let go 5 cm up fell and leaned across two holes."""
    at = q(0.3, 0.05)
    acts = plan("descend_place", True, at)
    assert [type(a) for a in acts] == [RetreatPath, OpenGripper, RetreatPath]
    back = acts[0]
    assert back.name == "return_to_source"
    assert dist(back.waypoints_rad[-1], SRC_SEAT) < 1e-9
    # it rises out of the place-down line first, then retraces the transit and the lift
    top = next(k for k, w in enumerate(back.waypoints_rad) if dist(w, DST_TOP) < 1e-9)
    heights = [w[1] for w in back.waypoints_rad[:top + 1]]
    assert heights == sorted(heights) and all(w[0] == 0.3 for w in back.waypoints_rad[:top + 1])
    assert dist(acts[2].waypoints_rad[-1], SRC_TOP) < 1e-9


def test_holding_at_release_lets_go():
    acts = plan("release", True, DST_SEAT)
    assert isinstance(acts[0], OpenGripper) and dist(acts[-1].waypoints_rad[-1], DST_TOP) < 1e-9


def test_a_grip_of_unknown_outcome_opens_in_the_source_hole_before_rising():
    """The CI failure of 2026-12-22: the grip's acknowledgement came late, the arm rose without
    opening and carried the tube off (the executor now keeps ``holding`` for such a grip)."""
    acts = plan("grip", True, SRC_SEAT)
    assert [type(a) for a in acts] == [OpenGripper, RetreatPath]
    assert acts[1].waypoints_rad[0] == SRC_SEAT and dist(acts[1].waypoints_rad[-1], SRC_TOP) < 1e-9


@pytest.mark.parametrize("step, at", [("lift", q(0.0, 0.04)), ("transit", q(0.15, 0.2))])
def test_holding_on_the_way_goes_back_to_the_source(step, at):
    acts = plan(step, True, at)
    opened, end = where_opened(acts, at)
    assert len(opened) == 1 and dist(opened[0], SRC_SEAT) < 1e-9 and dist(end, SRC_TOP) < 1e-9


def test_empty_handed_after_the_release_rises_before_going_home():
    """Without it the arm went home from inside the rack, the fingers around the tube's cap."""
    at = q(0.3, 0.03)
    acts = plan("retreat", False, at)
    assert [a.name for a in acts] == ["retreat"]
    heights = [w[1] for w in acts[0].waypoints_rad]
    assert heights[0] == 0.03 and heights == sorted(heights) and dist(acts[0].waypoints_rad[-1], DST_TOP) < 1e-9


@pytest.mark.parametrize("step, top", [("descend_pick", SRC_TOP), ("grip", SRC_TOP), ("lift", SRC_TOP),
                                       ("descend_place", DST_TOP), ("release", DST_TOP)])
def test_empty_handed_in_a_hole_rises_along_its_line(step, top):
    at = q(top[0], 0.02)
    acts = plan(step, False, at)
    assert [type(a) for a in acts] == [RetreatPath] and dist(acts[0].waypoints_rad[-1], top) < 1e-9


@pytest.mark.parametrize("step, at", [("open", HOME), ("approach", q(-0.1, 0.2)), ("transit", q(0.15, 0.2))])
def test_empty_handed_in_free_space_needs_nothing(step, at):
    assert plan(step, False, at) == ()


def test_already_at_the_top_there_is_no_path():
    assert plan("retreat", False, DST_TOP) == ()


_ON_PATH = [(i, s.name) for i, s in enumerate(STEPS) if isinstance(s, JointPathStep)]


@settings(max_examples=200, deadline=None)
@given(k=st.sampled_from(_ON_PATH), seg=st.integers(0, 20), t=st.floats(0.0, 1.0), holding=st.booleans())
def test_a_held_tube_is_let_go_only_deep_in_a_hole_and_the_arm_ends_clear(k, seg, t, holding):
    i, name = k
    W = np.asarray(STEPS[i].waypoints_rad)
    seg = min(seg, len(W) - 2)
    at = tuple(W[seg] + t * (W[seg + 1] - W[seg]))
    if holding and name in ("open", "approach", "descend_pick"):
        holding = False  # nothing is held before the grip
    acts = plan(name, holding, at)
    opened, end = where_opened(acts, at)
    if holding:
        assert len(opened) == 1
        deep_at_target = dist(opened[0], DST_SEAT) <= RELEASE_M + 1e-9
        assert deep_at_target or dist(opened[0], SRC_SEAT) < 1e-9, f"let go at {opened[0][:2]}"
    else:
        assert not opened
    # the arm ends above the racks (a line's top), or stays in free space where it stopped
    in_free_space = name in ("approach", "transit") and not holding
    assert (dist(end, SRC_TOP) < 1e-9 or dist(end, DST_TOP) < 1e-9 or end[1] >= 0.10 - 1e-9
            or (in_free_space and end == at)), (name, holding, at[:2], end[:2])


def test_a_second_attempt_goes_on_from_where_the_first_stopped():
    """The first retreat was cut short in the transit, on the way back: no return to the target."""
    at = q(0.075, 0.15)  # between the transit's first two waypoints
    acts = plan("descend_place", True, at)
    back = acts[0]
    assert back.name == "return_to_source" and back.waypoints_rad[0] == at
    assert all(w[0] < 0.3 for w in back.waypoints_rad) and dist(back.waypoints_rad[1], SRC_TOP) < 1e-9
    # ... and once the tube stands in its source hole again, the arm rises along the pick-up line
    acts = plan("descend_place", False, SRC_SEAT)
    assert [a.name for a in acts] == ["retreat"] and dist(acts[0].waypoints_rad[-1], SRC_TOP) < 1e-9


def _move_to(x_dst: float) -> MovePlan:
    steps = tuple(
        JointPathStep(s.name, s.arm, tuple(q(x_dst if abs(w[0] - 0.3) < 1e-9 else w[0], w[1]) for w in s.waypoints_rad),
                      s.linear)
        if isinstance(s, JointPathStep) else s
        for s in STEPS)
    return MovePlan("2", HoleRef("main", 1, 3), HoleRef("main", 1, 4), ARM, None, steps)


def test_neighbouring_holes_are_not_confused():
    """Source and target 19 mm apart: at the source the arm rises along the source's line."""
    adj = _move_to(0.019)
    acts = plan("lift", True, q(0.0, 0.01), adj)
    opened, end = where_opened(acts, q(0.0, 0.01))
    assert dist(opened[0], SRC_SEAT) < 1e-9 and dist(end, SRC_TOP) < 1e-9
    acts = plan("descend_place", False, SRC_SEAT, adj)
    assert all(w[0] == 0.0 for w in acts[0].waypoints_rad)
    acts = plan("retreat", False, q(0.019, 0.004), adj)
    assert all(w[0] == 0.019 for w in acts[0].waypoints_rad) and acts[0].waypoints_rad[-1][1] == 0.10
