"""Tests of tube_planner_daemon.task.weights: recorded failures, local patterns, re-planning."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import StateError
from tube_common.plan import HoleRef
from tube_common.problem import Problem, RackProblem
from tube_planner_daemon.task import TaskMove, TaskState, TaskStatus, WeightMap, is_legal, plan_task


def state(s: str, g: str, name: str = "main") -> TaskState:
    return TaskState.from_problem(Problem(racks=(RackProblem(name, None, tuple(s.split("/")), tuple(g.split("/"))),)))


def mv(t: str, a: tuple[int, int], b: tuple[int, int], rack: str = "main") -> TaskMove:
    return TaskMove(t, HoleRef(rack, *a), HoleRef(rack, *b))


def replay(s: TaskState, moves) -> TaskState:
    for m in moves:
        assert is_legal(s, m)
        s = s.apply(m)
    return s


GOAL = "*****/*****/*****/11111"


def test_pick_failure_applies_to_states_with_the_same_local_pattern():
    a = state("1..../...../..2../.....", GOAL)
    b = state("1..../...../..2../....1", GOAL)  # differs only far from (0,0)
    c = state("12.../...../..2../.....", GOAL)  # differs next to (0,0)
    wm = WeightMap()
    wm.record_pick_failure(a, HoleRef("main", 0, 0))
    m = mv("1", (0, 0), (3, 0))
    assert not wm.allows(a, m) and not wm.allows(b, m)
    assert wm.allows(c, m)
    assert wm.allows(a, mv("2", (2, 2), (3, 1)))  # other holes are unaffected


def test_place_failure_is_keyed_by_the_pattern_with_the_tube_out():
    s = state("...../1..../...../.....", GOAL)
    wm = WeightMap()
    wm.record_place_failure(s, HoleRef("main", 3, 0), src=HoleRef("main", 1, 0))
    assert not wm.allows(s, mv("1", (1, 0), (3, 0)))
    # a 1 from elsewhere, same pattern around (3,0) once it is out: also refused
    s2 = state("....1/...../...../.....", GOAL)
    assert not wm.allows(s2, mv("1", (0, 4), (3, 0)))
    # another type into the same hole and pattern is allowed (the record names type 1)
    s3 = state("....2/...../...../.....", "*****/*****/*****/*****")
    assert wm.allows(s3, mv("2", (0, 4), (3, 0)))
    # a type-free record refuses every type
    wm.record_place_failure(s3, HoleRef("main", 3, 0))
    assert not wm.allows(s3, mv("2", (0, 4), (3, 0)))


def test_pair_failure_only_forbids_that_pair():
    s = state("1..../...../...../.....", GOAL)
    wm = WeightMap()
    wm.record_pair_failure(s, HoleRef("main", 0, 0), HoleRef("main", 3, 0))
    assert not wm.allows(s, mv("1", (0, 0), (3, 0)))
    assert wm.allows(s, mv("1", (0, 0), (3, 1)))


def test_recorded_failure_is_never_proposed_again():
    s = state("1..../...../...../.....", "...../...../...../11111")
    first = plan_task(s)
    assert first.solved and first.n_moves == 1
    wm = WeightMap()
    wm.record_move_failure(s, first.moves[0], "pair")
    second = plan_task(s, weight_map=wm)
    assert second.solved and second.moves[0] != first.moves[0]
    for stage in ("pick",):
        wm.record_move_failure(s, first.moves[0], stage)
    third = plan_task(s, weight_map=wm)
    assert third.status is TaskStatus.INFEASIBLE and "recorded failures" in third.reason
    # the plain-dict form works the same
    assert plan_task(s, weight_map=wm.to_dict()).status is TaskStatus.INFEASIBLE


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 3), st.sampled_from(["pick", "place", "pair"]))
def test_replanning_from_mid_plan_avoids_the_failure(k, stage):
    start = state("12.1./2..../..1../.2...", "11111/*****/*****/22222")
    plan = plan_task(start)
    assert plan.solved
    k = min(k, plan.n_moves - 1)
    mid = replay(start, plan.moves[:k])
    failed = plan.moves[k]
    wm = WeightMap()
    wm.record_move_failure(mid, failed, stage)
    again = plan_task(mid, weight_map=wm)
    assert again.solved
    s = mid
    for m in again.moves:
        assert wm.allows(s, m) and is_legal(s, m)
        s = s.apply(m)
    assert s.is_solved()
    assert not again.moves or again.moves[0] != failed


def test_dict_round_trip_through_json():
    s = state("12.../...../...../.....", GOAL)
    wm = WeightMap()
    wm.record_pick_failure(s, HoleRef("main", 0, 1))
    wm.record_pick_failure(s, HoleRef("main", 0, 1))
    wm.record_place_failure(s, HoleRef("main", 3, 3), src=HoleRef("main", 0, 0))
    wm.record_pair_failure(s, HoleRef("main", 0, 0), HoleRef("main", 3, 4))
    d = json.loads(json.dumps(wm.to_dict()))
    assert d["pick"] == [{"rack": "main", "row": 0, "col": 1, "pattern": "###/12./...", "count": 2}]
    back = WeightMap.from_dict(d)
    assert back == wm and len(back) == 3 and back.copy() == wm
    assert WeightMap.from_dict(None) == WeightMap() and not WeightMap()


@pytest.mark.parametrize(
    "d, message",
    [
        ([1], "weight map: expected a mapping with pick, place, pair; got list"),
        ({"picks": []}, "weight map: unknown keys ['picks']; expected pick, place, pair"),
        ({"pick": {}}, "weight map pick: expected a list, got dict"),
        ({"pick": [{"rack": "main"}]}, "weight map pick[0]: expected rack, row, col, pattern; got {'rack': 'main'}"),
        ({"pick": [{"rack": "m", "row": 0, "col": 0, "pattern": "..."}]},
         "weight map pick[0]: pattern '...' is not 3 rows of 3 of '.#1-9'"),
        ({"pick": [{"rack": "m", "row": 0, "col": 0, "pattern": ".../.1./...", "count": 0}]},
         "weight map pick[0]: count 0 is not a positive whole number"),
        ({"place": [{"rack": "m", "row": 0, "col": 0, "pattern": ".../.../...", "type": "x"}]},
         "weight map place[0]: type 'x' is not a type character 1-9 or null"),
        ({"pair": [3]}, "weight map pair[0]: expected a mapping with from and to"),
    ],
)
def test_bad_dicts_name_the_problem(d, message):
    with pytest.raises(StateError) as info:
        WeightMap.from_dict(d)
    assert str(info.value) == message


def test_misuse_raises():
    s = state("1..../...../...../.....", GOAL)
    wm = WeightMap()
    with pytest.raises(StateError, match="empty hole"):
        wm.record_pick_failure(s, HoleRef("main", 1, 1))
    with pytest.raises(StateError, match="occupied hole"):
        wm.record_place_failure(s, HoleRef("main", 0, 0))
    with pytest.raises(StateError, match="unknown failure stage 'grasp'"):
        wm.record_move_failure(s, mv("1", (0, 0), (3, 0)), "grasp")
    with pytest.raises(StateError, match="no rack 'x'"):
        wm.record_pick_failure(s, HoleRef("x", 0, 0))


def test_records_for_other_racks_are_ignored():
    s = state("1..../...../...../.....", "...../...../...../11111")
    other = state("1..../...../...../.....", GOAL, name="other")
    wm = WeightMap()
    wm.record_pick_failure(other, HoleRef("other", 0, 0))
    assert plan_task(s, weight_map=wm).solved


def test_pair_records_sharing_a_hole_all_apply():
    # two pair records into the same destination (and two from the same source): each is kept
    # out; the search's hole masks once summed the bits, so a shared hole carried into another
    s = state("1.1../...../...../.....", "...../...../...../11111")
    wm = WeightMap()
    for src in ((0, 0), (0, 2)):
        for dst in ((3, 0), (3, 1), (3, 2)):
            wm.record_pair_failure(s, HoleRef("main", *src), HoleRef("main", *dst))
    compiled = wm.compiled(s)
    lay = s.layout
    for src in ((0, 0), (0, 2)):
        for dst in ((3, 0), (3, 1), (3, 2)):
            i, j = lay.index(HoleRef("main", *src)), lay.index(HoleRef("main", *dst))
            assert compiled.pick_mask >> i & 1 and compiled.place_mask >> j & 1
    plan = plan_task(s, weight_map=wm)
    assert plan.solved
    cur = s
    for m in plan.moves:
        assert wm.allows(cur, m) and is_legal(cur, m)
        cur = cur.apply(m)
    assert cur.is_solved()


def _random_state(rng, rows: int, cols: int, n: int) -> TaskState:
    cells = ["."] * (rows * cols)
    for k, i in enumerate(rng.sample(range(rows * cols), n)):
        cells[i] = "12"[k % 2]
    grid = "/".join("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))
    goal = "/".join(("1" * (cols // 2) + "2" * (cols - cols // 2)) for _ in range(rows))
    return state(grid, goal)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(4, 12), st.integers(1, 25))
def test_no_returned_move_is_ever_forbidden_by_the_weight_map(seed, n_tubes, n_records):
    """Random records of every kind (from legal moves of states along random walks): every
    move of every plan is allowed by the map and legal, and the plan reaches the goal."""
    import random

    rng = random.Random(seed)
    start = _random_state(rng, 4, 6, n_tubes)
    wm = WeightMap()
    walk = start
    for _ in range(n_records):
        moves = walk.legal_moves()
        if not moves:
            break
        m = rng.choice(moves)
        wm.record_move_failure(walk, m, rng.choice(["pick", "place", "pair"]))
        legal = [x for x in walk.legal_moves() if wm.allows(walk, x)]
        if legal and rng.random() < 0.3:  # mostly several records in one state
            walk = walk.apply(rng.choice(legal))
    for origin in (start, walk):
        res = plan_task(origin, weight_map=wm, timeout_s=20)
        assert res.status in (TaskStatus.SOLVED, TaskStatus.INFEASIBLE, TaskStatus.TIMEOUT)
        if res.solved:
            cur = origin
            for m in res.moves:
                assert wm.allows(cur, m), f"recorded move {m} proposed in {cur}"
                assert is_legal(cur, m)
                cur = cur.apply(m)
            assert cur.is_solved()


def test_records_on_a_misplaced_tube_make_the_search_move_its_neighbours():
    # a combined-planner situation: the short '2' at (4,1) failed to be picked in five 3x3
    # patterns (tall '1's nearby) and the '2' at (0,2) in two. The guide counts a misplaced
    # tube whose present pattern is recorded as not pickable now, so moving a neighbour (a new
    # pattern) pays: solved within a few hundred expansions (9664 before, about 12 s)
    rows = "112.....33/1.1.....33/111..2..3./..1......./121..2...1"
    s = state(rows, "/".join(["111.222.33"] * 5))
    wm = WeightMap.from_dict({"pick": [
        {"rack": "main", "row": 0, "col": 2, "pattern": p} for p in ("###/121/...", "###/12./.1.")
    ] + [
        {"rack": "main", "row": 4, "col": 1, "pattern": p}
        for p in ("1../121/###", "1.1/121/###", "1.1/12./###", "1.1/.21/###", "..1/121/###")
    ]})
    res = plan_task(s, weight_map=wm, max_expanded=3000, timeout_s=120)
    assert res.status is TaskStatus.SOLVED
    cur = s
    for m in res.moves:
        assert wm.allows(cur, m) and is_legal(cur, m)
        cur = cur.apply(m)
    assert cur.is_solved()
