"""The executive's marker builder (``tube_exec.markers``): stable ids, DELETEALL first, current move."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import TubeError
from tube_common.plan import Arm, GraspSpec, GripperStep, HoleRef, JointPathStep, MovePlan
from tube_exec.markers import (
    ARM_RGBA,
    CURRENT_RGBA,
    DONE_RGBA,
    FAULT_RGBA,
    PHASES,
    MoveEndpoints,
    PlanProgress,
    build_exec_markers,
    move_endpoints,
)

_GRASP = GraspSpec(grasp_id=0, yaw_rad=0.0, height_m=0.05, tilt_rad=0.0, width_m=0.02)


def _q(x: float, y: float, z: float) -> tuple[float, ...]:
    return (x, y, z, 0.0, 0.0, 0.0, 0.0)


def _move(i: int, arm: Arm = Arm.LEFT) -> MovePlan:
    """A pick-and-place whose first three joint values stand for the TCP position (see ``_fake_fk``)."""
    pick, place = _q(0.3 + 0.01 * i, 0.1, 0.05), _q(0.4, -0.1 + 0.01 * i, 0.06)
    above_pick, above_place = _q(pick[0], pick[1], 0.2), _q(place[0], place[1], 0.2)
    steps = (
        JointPathStep("approach", arm, (_q(0.2, 0.0, 0.3), above_pick)),
        GripperStep("open", arm, "open", 0.02),
        JointPathStep("descend_pick", arm, (above_pick, pick), linear=True),
        GripperStep("grip", arm, "grip", 0.013, 5.0, expect_object=True),
        JointPathStep("lift", arm, (pick, above_pick), linear=True),
        JointPathStep("transit", arm, (above_pick, above_place)),
        JointPathStep("descend_place", arm, (above_place, place), linear=True),
        GripperStep("release", arm, "open", 0.02),
        JointPathStep("retreat", arm, (place, above_place), linear=True),
    )
    return MovePlan("1", HoleRef("main", 1, i), HoleRef("main", 0, i), arm, _GRASP, steps)


def _fake_fk(arm: Arm, q) -> tuple[float, float, float]:
    return (q[0], q[1], q[2])


def _plan(n: int):
    moves = [_move(i, Arm.LEFT if i % 2 == 0 else Arm.RIGHT) for i in range(n)]
    return moves, [move_endpoints(m, _fake_fk) for m in moves]


def _arrows(markers):
    return {m.marker_id: m for m in markers if m.ns == "exec_moves"}


def test_endpoints_are_where_the_gripper_closes_and_opens():
    e = move_endpoints(_move(2), _fake_fk)
    assert e == MoveEndpoints(pick_m=(0.32, 0.1, 0.05), place_m=(0.4, -0.08, 0.06))


def test_a_move_without_grip_and_release_is_refused():
    m = _move(0)
    no_release = MovePlan(m.tube_type, m.from_hole, m.to_hole, m.arm, m.grasp,
                          tuple(s for s in m.steps if s.name != "release"))
    with pytest.raises(TubeError, match="no grip followed by a release"):
        move_endpoints(no_release, _fake_fk)


def test_the_other_arms_steps_do_not_count():
    m = _move(0, Arm.LEFT)
    other = tuple(
        GripperStep(s.name, Arm.RIGHT, s.command, s.width_m, s.force_n, s.expect_object)
        if isinstance(s, GripperStep) else s for s in m.steps
    )
    with pytest.raises(TubeError):
        move_endpoints(MovePlan(m.tube_type, m.from_hole, m.to_hole, m.arm, m.grasp, other), _fake_fk)


def _run(*reports):
    p = PlanProgress()
    for r in reports:
        p = p.advance(*r)
    return p


def test_current_move_highlighted_done_dimmed_pending_in_arm_colour():
    moves, ends = _plan(4)
    out = build_exec_markers(moves, ends, _run(("plan", -1, 0), ("execute", 0, 4), ("execute", 1, 4),
                                              ("execute", 2, 4)))
    assert out[0].kind == "delete_all"
    arrows = _arrows(out)
    assert sorted(arrows) == [0, 1, 2, 3]
    assert arrows[0].rgba == DONE_RGBA and arrows[1].rgba == DONE_RGBA
    assert arrows[2].rgba == CURRENT_RGBA
    assert arrows[2].scale_m > arrows[3].scale_m
    assert arrows[3].rgba == ARM_RGBA[Arm.RIGHT]
    # The arrow of the current move runs from above its pick to above its place.
    (tail, head) = arrows[2].points
    assert tail[:2] == ends[2].pick_m[:2] and head[:2] == ends[2].place_m[:2]
    assert tail[2] > ends[2].pick_m[2] and head[2] > ends[2].place_m[2]
    current = [m for m in out if m.ns == "exec_current"]
    assert [m.marker_id for m in current] == [0, 1, 2]
    assert current[2].text.startswith("3/4: 1 main[1,2] -> main[0,2]")
    status = [m for m in out if m.ns == "exec_status"]
    assert len(status) == 1 and status[0].text == "execute: move 3 of 4"


def test_a_faulted_move_is_red_and_not_done_until_the_next_plan():
    moves, ends = _plan(3)
    p = _run(("execute", 0, 3), ("execute", 1, 3), ("recover", 1, 3))
    arrows = _arrows(build_exec_markers(moves, ends, p))
    assert arrows[0].rgba == DONE_RGBA
    assert arrows[1].rgba == FAULT_RGBA
    assert arrows[2].rgba == ARM_RGBA[Arm.LEFT]
    assert "FAULT" in [m for m in build_exec_markers(moves, ends, p) if m.marker_id == 2
                       and m.ns == "exec_current"][0].text
    # Looking again after the fault: the move is still not done, and still red.
    p = p.advance("verify", -1, 3).advance("recognise", -1, 0)
    arrows = _arrows(build_exec_markers(moves, ends, p))
    assert p.n_done == 1 and arrows[1].rgba == FAULT_RGBA


def test_the_last_move_is_done_once_the_executive_looks_again():
    moves, ends = _plan(3)
    p = _run(("execute", 0, 3), ("execute", 1, 3), ("execute", 2, 3), ("verify", -1, 3),
             ("recognise", -1, 0), ("done", -1, 3))
    out = build_exec_markers(moves, ends, p)
    assert all(a.rgba == DONE_RGBA for a in _arrows(out).values())
    assert not [m for m in out if m.ns == "exec_current"]
    assert [m.text for m in out if m.ns == "exec_status"] == ["done: 3 of 3 moves done"]


def test_verify_after_a_move_marks_it_done():
    moves, ends = _plan(3)
    arrows = _arrows(build_exec_markers(moves, ends, _run(("execute", 0, 3), ("execute", 1, 3),
                                                          ("verify", 1, 3))))
    assert [arrows[i].rgba for i in range(3)] == [DONE_RGBA, DONE_RGBA, ARM_RGBA[Arm.LEFT]]


def test_no_plan_gives_delete_all_and_the_status_only():
    out = build_exec_markers([], [], _run(("recognise", -1, 0)))
    assert [(m.kind, m.ns) for m in out] == [("delete_all", ""), ("text", "exec_status")]
    assert out[1].text == "recognise"


def test_bad_arguments_are_refused():
    moves, ends = _plan(2)
    with pytest.raises(TubeError, match="2 moves"):
        build_exec_markers(moves, ends[:1], PlanProgress())
    with pytest.raises(TubeError, match="unknown progress phase"):
        PlanProgress().advance("dancing", 0, 2)


_report = st.tuples(st.sampled_from(PHASES), st.integers(-1, 9))


@settings(max_examples=80, deadline=None, derandomize=True)
@given(n=st.integers(0, 8), reports=st.lists(_report, max_size=12))
def test_ids_stable_and_unique_delete_all_first_at_most_one_current(n, reports):
    moves, ends = _plan(n)
    p = PlanProgress()
    n_done_before = 0
    for phase, k in reports:
        p = p.advance(phase, k, n)
        assert p.n_done >= n_done_before  # done moves never come back
        n_done_before = p.n_done
        out = build_exec_markers(moves, ends, p)
        assert out[0].kind == "delete_all" and all(m.kind != "delete_all" for m in out[1:])
        keys = [(m.ns, m.marker_id) for m in out[1:]]
        assert len(keys) == len(set(keys))
        arrows = _arrows(out)
        assert sorted(arrows) == list(range(n))  # id = move index, whatever the phase
        thick = [i for i, a in arrows.items() if a.scale_m > min(b.scale_m for b in arrows.values())]
        if phase in ("execute", "recover") and 0 <= k < n:
            assert thick == [k] and arrows[k].rgba == (CURRENT_RGBA if phase == "execute" else FAULT_RGBA)
        else:
            assert thick == []
            assert not [m for m in out if m.ns == "exec_current"]
        # The same inputs give the same markers (what "publish on change" compares).
        assert build_exec_markers(moves, ends, p) == out
