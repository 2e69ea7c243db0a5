"""Shorter plans by SAT over windows of a plan: the fast mode's last step on long plans.

The fast mode's plans on crowded racks make detours that its own refinement (climbs from cut
points, detour removal by replay) does not find: 35 tubes in 50 holes, 1.9x the misplaced
count (``docs/task_planner.md``, round 11). A window of ``k`` consecutive moves goes from
state ``i`` of the plan to state ``j``; :class:`.sat.SatPlanner` answers "fewer moves from state
``i`` to a state from which the rest of the plan still works?" exactly, and a shorter answer is
spliced in. The rest of the plan still works from any state that agrees with state ``j`` on
the holes it depends on: its sources, destinations and the holes of their filter patterns
(each of its moves then sees what it saw before, and every other hole keeps its contents to
the end), provided every other hole holds nothing its goal does not admit
(:class:`.sat.HoldGoal` with ``keep``, ``empty`` and ``admitted``). For the last window that is
any state that reaches the goal. Windows slide along the plan; after a splice the next
window starts half a window earlier, since the shorter plan may open a shortcut across the
seam.

Every answer is legal by the encoding (the simple filters; records of the weight map are not
encoded, so the caller does not polish plans made with records) and the caller replays the
plan. A question undecided within its time is skipped: the plan is never longer than before.
"""

from __future__ import annotations

import time
from functools import reduce
from operator import or_

from tube_planner_daemon.task.state import TaskState, pattern_masks, replay_cells

__all__ = ["polish_plan"]

_EMPTY_B = ord(".")
WINDOWS = (8, 12)  #: window lengths [moves], one pass each in turn
QUERY_S = 0.3  #: time per SAT question; an undecided one is skipped

Pairs = list[tuple[int, int]]


def polish_plan(start: TaskState, pairs: Pairs, *, deadline: float, windows: tuple[int, ...] = WINDOWS,
                query_s: float = QUERY_S) -> tuple[Pairs, int]:
    """``(plan, SAT questions asked)``: ``pairs`` (a valid plan from ``start``, as padded (source,
    destination)) with windows replaced by shorter ones where SAT finds them, one pass per
    window length of ``windows``, until ``deadline`` (``time.monotonic``). Never longer."""
    asked = 0
    for k in windows:
        if time.monotonic() >= deadline:
            break
        pairs, n = _pass(start, pairs, k, deadline, query_s)
        asked += n
    return pairs, asked


def _pass(start: TaskState, pairs: Pairs, k: int, deadline: float, query_s: float) -> tuple[Pairs, int]:
    from tube_planner_daemon.task.sat import HoldGoal, SatPlanner  # pysat is loaded only when needed

    lay = start.layout
    admit = lay.admit
    holes = [h for h, hole in enumerate(lay.holes) if hole is not None]
    # what a move at h depends on: h and the holes of its patterns (OR-ed: the patterns overlap)
    near = {h: reduce(or_, pattern_masks(lay, h), 1 << h) for h in holes}
    states = replay_cells(start, pairs)
    suffix = _touched(pairs, near)
    i = asked = 0
    while i + 1 < len(pairs) and time.monotonic() < deadline:
        j = min(len(pairs), i + k)
        here, there, rest = states[i], states[j], suffix[j]
        keep = {h: there[h] for h in holes if rest >> h & 1 and there[h] != _EMPTY_B}
        empty = frozenset(h for h in holes if rest >> h & 1 and there[h] == _EMPTY_B)
        arrive = sum(1 for h, t in keep.items() if here[h] != t)
        leave = sum(1 for h in holes if here[h] != _EMPTY_B and (
            h in empty or (h in keep and here[h] != keep[h])
            or (not rest >> h & 1 and not admit[here[h]] >> h & 1)))
        low = max(arrive, leave)  # each move brings one tube in and takes one out
        if low >= j - i:
            i += 1
            continue
        asked += 1
        found = None
        goal = HoldGoal(keep, empty=empty, admitted=True)
        with SatPlanner(TaskState(lay, here), j - i - 1, goal=goal) as sat:
            bound = j - i - 1
            while bound >= low:
                answer = sat.plan_within(bound, deadline=min(deadline, time.monotonic() + query_s))
                if answer.pairs is None:
                    break
                found = list(answer.pairs)
                bound = len(found) - 1
        if found is None:
            i += max(1, k // 3)
            continue
        pairs = pairs[:i] + found + pairs[j:]
        states = replay_cells(start, pairs)
        suffix = _touched(pairs, near)
        i = max(0, i - k // 2)
    return pairs, asked


def _touched(pairs: Pairs, near: dict[int, int]) -> list[int]:
    """Per state ``j`` of the plan, the holes whose contents the moves after it depend on (their
    sources, destinations and the holes of their filter patterns), as a bitboard."""
    out = [0] * (len(pairs) + 1)
    for j in range(len(pairs) - 1, -1, -1):
        s, d = pairs[j]
        out[j] = out[j + 1] | near[s] | near[d]
    return out
