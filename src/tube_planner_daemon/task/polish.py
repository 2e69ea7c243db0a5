"""Shorter plans by SAT over windows of a plan: the fast mode's last step on long plans.

The fast mode's plans on crowded racks make detours that its own refinement (climbs from cut
points, detour removal by replay) does not find: 35 tubes in 50 holes, 1.9x the misplaced
count (``docs/task_planner.md``, round 11). A window of ``k`` consecutive moves goes from one
state of the plan to another; :class:`.sat.SatPlanner` answers "the same end state in fewer
moves?" exactly (a :class:`.sat.HoldGoal` of every full hole with its type; tubes of one type
are alike, so any tube of the right type will do), and a shorter answer is spliced in. The
last window may end in *any* state that reaches the goal (the problem's own goal), which is
freer. Windows slide along the plan; after a splice the next window starts half a window
earlier, since the shorter plan may open a shortcut across the seam.

Every answer is legal by the encoding (the simple filters; records of the weight map are not
encoded, so the caller does not polish plans made with records) and the caller replays the
plan. A query undecided within its time is skipped: the plan is never longer than before.
"""

from __future__ import annotations

import time

from tube_planner_daemon.task.state import TaskState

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


def _states(start: TaskState, pairs: Pairs) -> list[bytes]:
    cells = bytearray(start.cells)
    out = [bytes(cells)]
    for s, d in pairs:
        cells[d], cells[s] = cells[s], _EMPTY_B
        out.append(bytes(cells))
    return out


def _pass(start: TaskState, pairs: Pairs, k: int, deadline: float, query_s: float) -> tuple[Pairs, int]:
    from tube_planner_daemon.task.sat import HoldGoal, SatPlanner  # pysat is loaded only when needed

    lay = start.layout
    holes = [h for h, hole in enumerate(lay.holes) if hole is not None]
    states = _states(start, pairs)
    i = asked = 0
    while i + 1 < len(pairs) and time.monotonic() < deadline:
        j = min(len(pairs), i + k)
        here, there = states[i], states[j]
        state = TaskState(lay, here)
        if j == len(pairs):  # the last window: any state that reaches the goal
            goal = None
            low = state.misplaced()
        else:
            keep = {h: there[h] for h in holes if there[h] != _EMPTY_B}
            goal = HoldGoal(keep)
            low = sum(1 for h, t in keep.items() if here[h] != t)  # each such hole needs a tube brought in
        if low >= j - i:
            i += 1
            continue
        asked += 1
        found = None
        with SatPlanner(state, j - i - 1, goal=goal) as sat:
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
        states = _states(start, pairs)
        i = max(0, i - k // 2)
    return pairs, asked
