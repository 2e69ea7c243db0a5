"""Plans shortened by SAT over windows (polish.py): legal, never longer, detours removed, and
what the fast mode makes of it on a crowded rack."""

from __future__ import annotations

import random
import time

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tests.task.bench_racks import single_racks
from tests.task.test_task_sat import far, moves_of
from tests.task.test_task_search import bfs_optimum, problem, replay, small_problems
from tube_planner_daemon.task import TaskState, plan_task
from tube_planner_daemon.task.polish import polish_plan


def pairs_of(state: TaskState, moves) -> list[tuple[int, int]]:
    lay = state.layout
    return [(lay.index(m.src), lay.index(m.dst)) for m in moves]


def with_detours(start: TaskState, pairs: list[tuple[int, int]], rng: random.Random, n: int) -> list[tuple[int, int]]:
    """``pairs`` with ``n`` detours inserted: at a random point a short random walk of legal
    moves and the same walk backwards (moves are reversible), so the end state is unchanged."""
    for _ in range(n):
        at = rng.randrange(len(pairs) + 1)
        state = replay(start, moves_of(start, pairs[:at]))
        walk = []
        for _ in range(rng.randint(1, 3)):
            moves = state.legal_moves()
            if not moves:
                break
            move = rng.choice(moves)
            walk += pairs_of(state, [move])
            state = state.apply(move)
        back = [(d, s) for s, d in reversed(walk)]
        pairs = pairs[:at] + walk + back + pairs[at:]
    return pairs


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_problems(max_rows=3, max_cols=4), st.integers(0, 2**32 - 1))
def test_polished_plans_are_legal_never_longer_and_lose_their_detours(p, seed):
    start = TaskState.from_problem(p)
    res = plan_task(p, timeout_s=30)
    assume(res.solved and res.n_moves > 0)
    rng = random.Random(seed)
    plan = pairs_of(start, res.moves)
    detoured = with_detours(start, plan, rng, rng.randint(1, 3))
    assert replay(start, moves_of(start, detoured)).is_solved()  # the detours keep the plan valid
    polished, asked = polish_plan(start, detoured, deadline=far(), windows=(8, 12), query_s=30)
    assert replay(start, moves_of(start, polished)).is_solved()
    assert len(polished) <= len(detoured)
    best = bfs_optimum(start)
    assert len(polished) >= best
    if len(detoured) <= 8:  # one window (the last) covers the whole plan: SAT returns the optimum
        assert len(polished) == best
        assert asked >= 1 or len(detoured) == start.misplaced()


def test_a_detour_in_the_middle_of_a_plan_is_cut():
    start = TaskState.from_problem(problem(("main", "12.../...../...21", "21.../...../...12")))
    plan = pairs_of(start, plan_task(start, timeout_s=30).moves)
    # halfway through the plan, a tube that can be picked there steps aside and back
    mid = len(plan) // 2
    here = replay(start, moves_of(start, plan[:mid]))
    (a, b), = pairs_of(here, here.legal_moves()[:1])
    detoured = plan[:mid] + [(a, b), (b, a)] + plan[mid:]
    assert replay(start, moves_of(start, detoured)).is_solved()
    polished, _ = polish_plan(start, detoured, deadline=far(), windows=(8,))
    assert len(polished) <= len(plan) and replay(start, moves_of(start, polished)).is_solved()


def test_an_undecided_question_leaves_the_plan_as_it_was():
    start = TaskState.from_problem(problem(("main", "12.../...../...21", "21.../...../...12")))
    plan = pairs_of(start, plan_task(start, timeout_s=30).moves)
    detoured = with_detours(start, plan, random.Random(1), 2)
    assert polish_plan(start, detoured, deadline=time.monotonic() - 1)[0] == detoured  # no time at all
    polished, asked = polish_plan(start, detoured, deadline=far(), query_s=-1.0)  # every question undecided
    assert polished == detoured and asked >= 1


def test_the_fast_mode_polishes_long_plans_on_a_crowded_rack():
    # benchmark instance 8 of 35 tubes (seed 3): the climbs' plan is over 1.4x the bound; polishing
    # shortens it (before round 11 the fast mode returned 72 moves for it, 2.4x the strong bound)
    p = single_racks(35, count=9)[8]
    res = plan_task(p, timeout_s=10)
    assert res.solved
    assert replay(TaskState.from_problem(p), res.moves).is_solved()
    assert res.n_moves < 72
