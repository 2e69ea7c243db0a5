"""A* over rack states (seed Text S3), with the weight map (Text S4) and multi-rack moves (Text S7).

Each node is a state of all racks; a move picks one tube and places it into an empty hole
of any rack; children come only from moves that pass the six simple filters (each rack's
own neighbourhood) and that the weight map allows. ``g`` is the number of moves so far,
``h`` the number of misplaced tubes (the plan format's ``lower_bound``).

Two modes:

- ``optimal=True``: first the default mode below for a plan (half the budget), then
  bounded planning as satisfiability (:mod:`.sat`, CaDiCaL): "a plan of at most T moves?"
  for T from the admissible bound up; the first plan found is the shortest, and refuting
  every T below the first plan proves that one shortest. With weight-map records (which
  the SAT encoding does not hold), or when the default mode finds no plan: A* with
  ``f = g + h'``, ties to the smaller ``h`` (Text S3), then the newest node; heapq open
  list, closed set, children generated lazily. ``h'`` is ``h`` plus one when no misplaced
  tube can reach a hole admitting it in one legal move (the next move is then necessarily
  an extra one): admissible and consistent, so the first plan found is the shortest.
  A spent budget is reported as ``timeout``.
- default (fast): first (stage 0, :data:`_FOCUSED_SHARE` of the budget) the focused search of
  :mod:`.focused` with the simple filters as grasps (:class:`.grasp_filter.SimpleFilter`):
  greedy best-first over focused moves and dig-out sequences, which plans most racks in tens
  of milliseconds; its plan is the one to beat. Then enforced hill-climbing on ``h`` -- from the present state a beam-limited
  breadth-first search for the nearest states with fewer misplaced tubes, which finds the
  temporary placements that blockers need; among them the one with the best *guide*
  (``h`` plus the blocking of misplaced tubes and of their goal holes, see
  :class:`_Expander`) is committed. A few seeded randomised restarts keep the shortest
  plan; detours are then removed by replay (:func:`_shorten`). If hill-climbing gets
  stuck, plateaus are escaped by dig-out macro-moves (:mod:`.dig`) and bounded best-first
  searches; if those fail too, the focused search resumes where stage 0 stopped (stage 2b),
  and finally a complete weighted best-first search (``g + w * guide``) runs.
  A plan longer than the admissible bound can then be refined within a budget
  (:func:`_refine`: re-climbs from mid-plan states, shorter suffixes spliced in; off by default
  since round 17, :data:`_REFINE_FACTOR`), and a long one is polished by SAT over windows of the
  plan (:mod:`.polish`).
  ``optimal`` is reported only where proved: the plan is as short as the larger of ``h'``
  of the start and :func:`.bounds.plan_lower_bound`.

Both modes are complete: an exhausted search space proves ``infeasible``. Moves are
reversible (a legal move can always be undone), so the state graph is undirected.
"""

from __future__ import annotations

import heapq
import os
import random
import time
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from tube_common.errors import ProblemFormatError, TubeError
from tube_common.problem import Problem, RackProblem
from tube_planner_daemon.task.bounds import plan_lower_bound
from tube_planner_daemon.task.dig import dig_out
from tube_planner_daemon.task.fill import end_fill_problem, fill_shortfall
from tube_planner_daemon.task.focused import FocusedSearch
from tube_planner_daemon.task.frozen import frozen_mask, frozen_problem
from tube_planner_daemon.task.grasp_filter import SimpleFilter
from tube_planner_daemon.task.result import TaskPlanResult, TaskStatus, capacity_problem
from tube_planner_daemon.task.state import (RackLayout, TaskMove, TaskState, _bits, accessible_mask,
                                           occupancy_and_right, pattern_masks, replay_cells)
from tube_planner_daemon.task.weights import WeightMap

if TYPE_CHECKING:
    from tube_planner_daemon.task.batch import BoardBatch, HolePatterns
    from tube_planner_daemon.task.build import BuildPool

__all__ = [
    "FAST_WEIGHT",
    "TaskStatus",
    "TaskPlanResult",
    "capacity_problem",
    "plan_task",
]

FAST_WEIGHT = 2.0  #: default mode, best-first fallback: priority g + FAST_WEIGHT * guide
_EMPTY_B = ord(".")
_CHECK_EVERY = 64  # expansions between clock checks


def _result(status: TaskStatus, reason: str, lb: int, t0: float, expanded: int = 0) -> TaskPlanResult:
    return TaskPlanResult(status, reason, (), 0, lb, False, expanded, time.monotonic() - t0)


def plan_task(
    problem_or_state: Problem | TaskState,
    *,
    weight_map: WeightMap | Mapping[str, Any] | None = None,
    optimal: bool = False,
    timeout_s: float = 10.0,
    max_expanded: int | None = None,
    weight: float | None = None,
) -> TaskPlanResult:
    """Plan the moves that bring every tube into a hole whose goal admits it.

    Args:
        problem_or_state: a parsed problem, or a state (e.g. the present state, to re-plan).
        weight_map: recorded failures to avoid (a WeightMap or its plain dict).
        optimal: prove the shortest plan (SAT, or A* with an admissible heuristic) or report timeout.
        timeout_s: wall-clock budget [s].
        max_expanded: budget in expanded states, in the optimal mode also in SAT conflicts
            (None: unlimited).
        weight: default mode only: weight of the guide in the complete best-first fallback,
            priority ``g + weight * guide`` (default :data:`FAST_WEIGHT`, at least 1).

    Returns:
        The result; expected failures are values (``invalid`` for a malformed or
        over-capacity problem, ``infeasible``, ``timeout``), never exceptions.
    """
    t0 = time.monotonic()
    if isinstance(problem_or_state, TaskState):
        state = problem_or_state
    else:
        try:
            state = TaskState.from_problem(problem_or_state)
        except ProblemFormatError as exc:
            return _result(TaskStatus.INVALID, str(exc), 0, t0)
    lb = state.misplaced()
    why = capacity_problem(state)
    if why:
        return _result(TaskStatus.INVALID, why, lb, t0)
    if not (timeout_s > 0):
        return _result(TaskStatus.INVALID, f"timeout {timeout_s!r} s must be positive", lb, t0)
    if isinstance(weight_map, Mapping) or weight_map is None:
        weight_map = WeightMap.from_dict(weight_map)
    w = 1.0 if optimal else float(FAST_WEIGHT if weight is None else weight)
    if not w >= 1.0:
        return _result(TaskStatus.INVALID, f"weight {weight!r} must be at least 1", lb, t0)
    why = frozen_problem(state) or end_fill_problem(state, frozen_mask(state.layout, state.occupancy))
    if why:
        # a proof without search (frozen.py): some tube can never move, or the rest cannot fit
        return _result(TaskStatus.INFEASIBLE, why, lb, t0)
    if optimal:
        if not weight_map.compiled(state).empty:
            return _search(state, weight_map, w=1.0, optimal=True, t0=t0, timeout_s=timeout_s,
                           max_expanded=max_expanded)
        return _search_optimal(state, weight_map, t0=t0, timeout_s=timeout_s, max_expanded=max_expanded)
    return _search_fast(state, weight_map, w=w, t0=t0, timeout_s=timeout_s, max_expanded=max_expanded)


def _search_optimal(
    start: TaskState, wm: WeightMap, *, t0: float, timeout_s: float, max_expanded: int | None
) -> TaskPlanResult:
    """The ``optimal`` mode without weight-map records: the default mode's search for a first
    plan (within :data:`_OPTIMAL_FAST_SHARE` of the budget), then :func:`_sat_shortest` with
    no conflict limit proves the shortest plan; without a first plan, A* (:func:`_search`)
    for the whole budget (it is complete, so it can prove infeasibility)."""
    fast = _search_fast(start, wm, w=FAST_WEIGHT, t0=t0, timeout_s=_OPTIMAL_FAST_SHARE * timeout_s,
                        max_expanded=max_expanded)
    if fast.status is TaskStatus.INFEASIBLE or (fast.solved and fast.optimal):
        return fast
    if not fast.solved:
        return _search(start, wm, w=1.0, optimal=True, t0=t0, timeout_s=timeout_s, max_expanded=max_expanded)
    lay = start.layout
    pairs = [(lay.index(m.src), lay.index(m.dst)) for m in fast.moves]
    exp = _Expander(start, wm)
    bound = _admissible_bound(start, exp)
    best, proved, conflicts, lower = _sat_shortest(start, exp, pairs, bound, deadline=t0 + timeout_s,
                                                   max_conflicts=max_expanded)
    elapsed = time.monotonic() - t0
    if not proved:
        what = f"{max_expanded} expanded states and SAT conflicts" if max_expanded is not None else f"{timeout_s:g} s"
        return TaskPlanResult(
            TaskStatus.TIMEOUT,
            f"no plan within {what} proved shortest: the best plan found has {len(best)} moves and "
            f"every plan has at least {lower} ({fast.expanded} states expanded, {conflicts} SAT conflicts)",
            (), 0, fast.lower_bound, False, fast.expanded, elapsed,
        )
    return TaskPlanResult(TaskStatus.SOLVED, "", _plan_moves(start, best), len(best), fast.lower_bound, True,
                          fast.expanded, elapsed)


def _admissible_bound(start: TaskState, exp: _Expander) -> int:
    """Admissible bound on the moves of any plan from ``start``: the misplaced count, one more
    when no misplaced tube can go home in one move, at least :func:`.bounds.plan_lower_bound`."""
    lb = start.misplaced()
    _, kids = exp.children(start.cells)
    bound = lb if any(m1 < lb for _, _, _, m1, _ in kids) else lb + 1
    return max(bound, plan_lower_bound(start))


def _sat_shortest(
    start: TaskState, exp: _Expander, pairs: list[tuple[int, int]], bound: int, *,
    deadline: float, max_conflicts: int | None,
) -> tuple[list[tuple[int, int]], bool, int, int]:
    """Shorten a valid plan to the shortest one by SAT (:mod:`.sat`), or prove it shortest.

    Asks "a plan of at most T moves?" for T = ``bound``, ``bound + 1``, ... up to one less
    than the plan, on one solver; the first plan found is the shortest (every smaller T was
    proved to have none), and if every T is refuted the given plan is. Stops at ``deadline``
    or after ``max_conflicts`` solver conflicts (None: no limit). Without weight-map records
    only (the encoding has the simple filters alone).

    Returns:
        (plan, proved shortest, conflicts spent, smallest plan length not refuted).
    """
    from tube_planner_daemon.task.sat import SatPlanner  # pysat is loaded only when needed

    if len(pairs) <= bound:
        return pairs, True, 0, len(pairs)
    lower, spent = bound, 0
    with SatPlanner(start, len(pairs) - 1) as sat:
        for moves in range(bound, len(pairs)):
            left = None if max_conflicts is None else max_conflicts - spent
            if left is not None and left <= 0:
                break
            ans = sat.plan_within(moves, deadline=deadline, max_conflicts=left)
            spent += ans.conflicts
            if ans.pairs is not None:
                found = list(ans.pairs)
                if not _valid_plan(start, exp, found):  # replayed against the filters, as every plan
                    # the encoding disagrees with the filters: its refutations cannot be trusted either
                    raise TubeError(f"SAT planner: internal error: its {moves}-move plan fails the filters")
                return found, True, spent, moves
            if not ans.exhausted:
                break
            lower = moves + 1
        else:
            return pairs, True, spent, len(pairs)
    return pairs, False, spent, lower


def _search(
    start: TaskState,
    wm: WeightMap,
    *,
    w: float,
    optimal: bool,
    t0: float,
    timeout_s: float,
    max_expanded: int | None,
) -> TaskPlanResult:
    """The ``optimal`` mode: lazy A* with the bumped admissible heuristic (module docstring)."""
    lay: RackLayout = start.layout
    admit = lay.admit
    compiled = wm.compiled(start)
    use_wm = not compiled.empty
    deadline = t0 + timeout_s
    budget = max_expanded if max_expanded is not None else -1
    lb = start.misplaced()
    heappush, heappop = heapq.heappush, heapq.heappop

    cells_of: list[bytes] = [start.cells]
    parent_of: list[int] = [-1]
    move_of: list[tuple[int, int]] = [(-1, -1)]
    visited: dict[bytes, int] = {}
    # entry: (priority, h, tie, -counter, parent node, src, dst, g, bumped)
    heap: list[tuple[Any, ...]] = [(w * lb, lb, 0, 0, -1, -1, -1, 0, False)]
    counter = 0
    expanded = 0
    best_h = lb
    root_bound = lb
    goal_node = -1
    goal_last: tuple[int, int] = (-1, -1)

    if lb == 0:
        return TaskPlanResult(TaskStatus.SOLVED, "", (), 0, 0, True, 0, time.monotonic() - t0)

    while heap:
        entry = heappop(heap)
        _, h, _, _, parent, src, dst, g, bumped = entry
        if parent < 0:
            cells = start.cells
        else:
            pc = bytearray(cells_of[parent])
            pc[dst] = pc[src]
            pc[src] = _EMPTY_B
            cells = bytes(pc)
        if cells in visited:
            continue

        expanded += 1
        if budget >= 0 and expanded > budget:
            return TaskPlanResult(
                TaskStatus.TIMEOUT,
                f"no plan within {max_expanded} expanded states; the best state reached leaves "
                f"{best_h} of {lb} tubes misplaced",
                (), 0, lb, False, expanded - 1, time.monotonic() - t0,
            )
        if expanded % _CHECK_EVERY == 0 and time.monotonic() > deadline:
            return TaskPlanResult(
                TaskStatus.TIMEOUT,
                f"no plan within {timeout_s:g} s ({expanded} states expanded); the best state reached "
                f"leaves {best_h} of {lb} tubes misplaced",
                (), 0, lb, False, expanded, time.monotonic() - t0,
            )

        occ, ok = occupancy_and_right(lay, cells)
        acc = accessible_mask(lay, occ)
        pickable = acc & occ
        misplaced = occ & ~ok
        # children as (src, dst, dh)
        children: list[tuple[int, int, int]] = []
        direct = False
        p = pickable
        while p:
            low = p & -p
            s = low.bit_length() - 1
            p ^= low
            if use_wm and compiled.pick_mask >> s & 1 and compiled.pick_blocked(cells, s):
                continue
            occ_s = occ ^ low
            dsts = accessible_mask(lay, occ_s) & ~occ & ~low
            k = cells[s]
            goal_dsts = dsts & admit[k]
            mis_s = 1 if misplaced & low else 0
            for mask, dh in ((goal_dsts, -mis_s), (dsts & ~goal_dsts, 1 - mis_s)):
                while mask:
                    lowd = mask & -mask
                    d = lowd.bit_length() - 1
                    mask ^= lowd
                    if use_wm and compiled.place_mask >> d & 1 and compiled.place_blocked(cells, s, d):
                        continue
                    children.append((s, d, dh))
                    if dh < 0:
                        direct = True

        if optimal and not bumped and not direct:
            # admissible bump: the next move cannot reduce the misplaced count
            if parent < 0:
                root_bound = lb + 1
            heappush(heap, (entry[0] + 1, h, entry[2], entry[3], parent, src, dst, g, True))
            expanded -= 1
            continue
        if parent < 0 and not direct:
            root_bound = lb + 1

        node = len(cells_of)
        visited[cells] = node
        cells_of.append(cells)
        parent_of.append(parent)
        move_of.append((src, dst))
        if h < best_h:
            best_h = h

        g1 = g + 1
        for s, d, dh in children:
            h1 = h + dh
            if h1 == 0:
                goal_node, goal_last = node, (s, d)
                break
            counter += 1
            heappush(heap, (g1 + w * h1, h1, 0, -counter, node, s, d, g1, False))
        if goal_node >= 0:
            break

    elapsed = time.monotonic() - t0
    if goal_node < 0:
        why = "no sequence of legal moves reaches the goal"
        if use_wm:
            why += f" while avoiding the {len(wm)} recorded failures"
        return TaskPlanResult(
            TaskStatus.INFEASIBLE, f"{why} ({expanded} states explored){_buffer_hint(start, may=True)}", (), 0, lb,
            False, expanded, elapsed
        )
    # rebuild the plan
    pairs = [goal_last]
    n = goal_node
    while parent_of[n] >= 0:
        pairs.append(move_of[n])
        n = parent_of[n]
    pairs.reverse()
    moves = []
    cells = bytearray(start.cells)
    for s, d in pairs:
        moves.append(TaskMove(chr(cells[s]), lay.holes[s], lay.holes[d]))  # type: ignore[arg-type]
        cells[d], cells[s] = cells[s], _EMPTY_B
    proved = optimal or len(moves) <= root_bound
    return TaskPlanResult(TaskStatus.SOLVED, "", tuple(moves), len(moves), lb, proved, expanded, elapsed)


_DIG_MAX = 4  #: fallback from a stuck state with at most this many misplaced tubes digs them out
#: guide of the deep climb (and, with weight-map records, of the escapes and the fallback):
#: cost per goal hole the misplaced tubes lack (fill.py). Without records the escapes do
#: without it: at 35 tubes they were 2-4 times slower with it, solving the same instances.
_UNFILLABLE = 2
_BATCH_MIN = 24  #: children of one state from which their guides are computed together (batch.py)
_BURIED = 1  #: guide: extra cost of a misplaced tube that single moves of pickable tubes cannot free


class _Expander:
    """Generates the legal, allowed children of a state with their misplaced count and guide value.

    The guide (default mode only) estimates the moves still needed: the misplaced count
    ``m``, plus per misplaced tube 0 / 1 / 2 as it can be picked now / some filter pattern
    around it holds only tubes that can be picked now / neither, plus per type with
    misplaced tubes 0 / 1 / 2 for the best empty hole admitting it (same levels; 1 if no
    hole admitting it is empty).
    """

    def __init__(self, start: TaskState, wm: WeightMap) -> None:
        self.lay = start.layout
        self.admit = self.lay.admit
        self.compiled = wm.compiled(start)
        self.use_wm = not self.compiled.empty
        self.real = self.lay.real_mask
        self.evaluated = 0
        self.dig = False  # digging: only tubes near misplaced ones move, guide _dig_guide
        self.dig_dest = False  # digging guide also counts opening a destination hole per type
        self.fill_weight = 0  # guide: cost per must-fill goal hole that cannot be filled (0: off)
        self._fill_cache: dict[tuple[int, tuple[tuple[int, int], ...]], int] = {}
        self._board_batch: BoardBatch | None = None  # batch.py (and numpy) loaded when first needed
        self.pattern_masks: dict[int, tuple[int, ...]] = {
            i: pattern_masks(self.lay, i) for i, hole in enumerate(self.lay.holes) if hole is not None
        }
        self._hole_patterns: HolePatterns | None = None  # built when digging first needs it

    def children(
        self, cells: bytes, direct_only: bool = False
    ) -> tuple[int, list[tuple[int, int, bytes, int, int]]]:
        """``(m, [(src, dst, child cells, child m, child guide), ...])`` of ``cells``.

        ``direct_only``: only the moves of misplaced tubes into holes that admit them.
        """
        lay, admit, compiled, use_wm, real = self.lay, self.admit, self.compiled, self.use_wm, self.real
        occ = 0
        mis_t: dict[int, int] = {}
        for i, b in enumerate(cells):
            if b != _EMPTY_B:
                bit = 1 << i
                occ |= bit
                if not admit[b] & bit:
                    mis_t[b] = mis_t.get(b, 0) | bit
        misplaced = 0
        for v in mis_t.values():
            misplaced |= v
        m = misplaced.bit_count()
        out: list[tuple[int, int, bytes, int, int]] = []
        pending: list[tuple[int, int, int, bytes, int, int, int, int, int, int, int]] = []
        p = accessible_mask(lay, occ) & occ
        check_fill = bool(self.fill_weight) and m > 0
        if self.dig:
            # digging: only tubes within two holes of a misplaced tube move
            stride = lay.stride
            near = misplaced
            for _ in range(2):
                row = near | (near << 1) | (near >> 1)
                near = row | (row << stride) | (row >> stride)
            p &= near
        while p:
            low = p & -p
            s = low.bit_length() - 1
            p ^= low
            if use_wm and compiled.pick_mask >> s & 1 and compiled.pick_blocked(cells, s):
                continue
            occ_s = occ ^ low
            s_mis = 1 if misplaced & low else 0
            if direct_only and not s_mis:
                continue
            dsts = accessible_mask(lay, occ_s) & ~occ & ~low
            k = cells[s]
            adm_k = admit[k]
            if direct_only:
                dsts &= adm_k
            mis_wo = misplaced & ~low
            base = bytearray(cells)  # this state with the tube picked
            base[s] = _EMPTY_B
            while dsts:
                lowd = dsts & -dsts
                d = lowd.bit_length() - 1
                dsts ^= lowd
                if use_wm and compiled.place_mask >> d & 1 and compiled.place_blocked(cells, s, d):
                    continue
                d_ok = adm_k & lowd
                m1 = m - s_mis + (0 if d_ok else 1)
                child = bytearray(base)
                child[d] = k
                if m1 == 0:
                    out.append((s, d, bytes(child), 0, 0))
                    continue
                occ_c = occ_s | lowd
                # the guide: below, for all children at once where there are many
                out.append(None)  # type: ignore[arg-type]
                pending.append((len(out) - 1, s, d, bytes(child), m1, occ_c,
                                mis_wo if d_ok else mis_wo | lowd, k, low, lowd, d_ok))
        if pending and self.dig:
            if len(pending) < _BATCH_MIN:
                for idx, s, d, child_b, m1, occ_c, mis_c, k, low, lowd, d_ok in pending:
                    types_c = (
                        [t for t, mt in mis_t.items() if (mt & ~low if t == k else mt) or (t == k and not d_ok)]
                        if self.dig_dest else ()
                    )
                    out[idx] = (s, d, child_b, m1, self._dig_guide(occ_c, m1, mis_c, types_c))
            else:
                self._batched_dig_guides(out, pending, mis_t)
            if check_fill:
                for idx, s, d, child_b, m1, occ_c, mis_c, k, low, lowd, d_ok in pending:
                    fill = self.unfillable(occ_c, mis_c, _mis_by_type(mis_t, k, low, lowd, d_ok))
                    out[idx] = (s, d, child_b, m1, out[idx][4] + self.fill_weight * fill)
        elif pending:
            if len(pending) < _BATCH_MIN:
                for idx, s, d, child_b, m1, occ_c, mis_c, k, low, lowd, d_ok in pending:
                    out[idx] = (s, d, child_b, m1,
                                self._guide(mis_t, child_b, occ_c, mis_c, m1, k, low, lowd, d_ok, check_fill))
            else:
                a0s: list[int] | None = [] if use_wm else None
                self._batched_guides(out, pending, mis_t, a0s)
                if use_wm or check_fill:
                    # where a record could change a child's guide (the conditions of _guide),
                    # the guide one by one; else the batched guide plus the fill term
                    pick_holes, place_holes = compiled.pick_hole_mask, compiled.place_hole_mask
                    for j, (idx, s, d, child_b, m1, occ_c, mis_c, k, low, lowd, d_ok) in enumerate(pending):
                        mis_by_t = _mis_by_type(mis_t, k, low, lowd, d_ok)
                        if a0s is not None:
                            a0 = a0s[j]
                            open_c = real & ~occ_c & a0
                            if mis_c & a0 & pick_holes or any(
                                (ea := open_c & admit[t]) and not ea & ~place_holes for t in mis_by_t
                            ):
                                out[idx] = (s, d, child_b, m1, self._guide(mis_t, child_b, occ_c, mis_c, m1, k, low,
                                                                           lowd, d_ok, check_fill))
                                continue
                        if check_fill:
                            fill = self.unfillable(occ_c, mis_c, mis_by_t)
                            out[idx] = (s, d, child_b, m1, out[idx][4] + self.fill_weight * fill)
        self.evaluated += len(out)
        return m, out


    def _guide(self, mis_t: dict[int, int], child_b: bytes, occ_c: int, mis_c: int, m1: int, k: int,
               low: int, lowd: int, d_ok: int, check_fill: bool) -> int:
        """The default guide of one child (see the class): ``mis_t`` the parent's misplaced
        tubes per type, the child moved type ``k`` from bit ``low`` to bit ``lowd``."""
        lay, admit, compiled, use_wm, real = self.lay, self.admit, self.compiled, self.use_wm, self.real
        a0 = accessible_mask(lay, occ_c)
        # a1: holes whose blocking tubes could all be picked now (one move each)
        a1 = accessible_mask(lay, occ_c & ~a0)
        a0_pick = a0
        if use_wm and mis_c & a0 & compiled.pick_hole_mask:
            # a misplaced tube whose pick is recorded as failed in its present pattern
            # counts as not pickable now: moving a neighbour (a new pattern) then pays
            for i in _bits(mis_c & a0 & compiled.pick_hole_mask):
                if compiled.pick_blocked(child_b, i):
                    a0_pick &= ~(1 << i)
        guide = m1 + (mis_c & ~a0_pick).bit_count() + _BURIED * (mis_c & ~a1).bit_count()
        empty_c = real & ~occ_c
        mis_by_t = _mis_by_type(mis_t, k, low, lowd, d_ok)
        for t in mis_by_t:
            e = empty_c & admit[t]
            ea = e & a0
            if use_wm and ea and not ea & ~compiled.place_hole_mask:
                # every open hole admitting the type has place records: drop the
                # ones whose present pattern is recorded as failed for this type
                for i in _bits(ea):
                    if compiled.place_pattern_blocked(child_b, i, t):
                        ea &= ~(1 << i)
            if not ea:
                guide += 1 if (e & a1 or not e) else 2
        if check_fill:
            guide += self.fill_weight * self.unfillable(occ_c, mis_c, mis_by_t)
        return guide

    def _batched_guides(self, out: list, pending: list, mis_t: dict[int, int],  # type: ignore[type-arg]
                        open_holes: list[int] | None = None) -> None:
        """:meth:`_guide` (no weight-map records, no fill term) of all ``pending`` children at
        once (:class:`.batch.BoardBatch`), written into their places in ``out``; each child's
        ``a0`` appended to ``open_holes`` if given."""
        occs, miss, types = self._batch_inputs(pending, mis_t)
        guides = self._batch.guides(occs, miss, [e[4] for e in pending], types, _BURIED, open_holes)
        for e, g in zip(pending, guides):
            out[e[0]] = (e[1], e[2], e[3], e[4], g)

    def _batched_dig_guides(self, out: list, pending: list, mis_t: dict[int, int]) -> None:  # type: ignore[type-arg]
        """:meth:`_dig_guide` of all ``pending`` children at once (with the types of misplaced
        tubes when digging for destinations too), written into their places in ``out``."""
        if self._hole_patterns is None:
            self._hole_patterns = self._batch.hole_patterns(self.pattern_masks)
        # the destination terms only when digging for destinations too
        occs, miss, types = self._batch_inputs(pending, mis_t if self.dig_dest else {})
        guides = self._batch.dig_guides(occs, miss, [e[4] for e in pending], types, self._hole_patterns)
        for e, g in zip(pending, guides):
            out[e[0]] = (e[1], e[2], e[3], e[4], g)

    def _batch_inputs(self, pending: list, mis_t: dict[int, int]):  # type: ignore[no-untyped-def,type-arg]
        """Occupancy and misplaced bytes per child and ``(type, admitting holes, present per
        child)`` per type with misplaced tubes in the parent, for :class:`.batch.BoardBatch`."""
        nb = self._batch.nbytes
        occs = [e[5].to_bytes(nb, "little") for e in pending]
        miss = [e[6].to_bytes(nb, "little") for e in pending]
        if not mis_t:
            return occs, miss, []
        # per child, the type whose last misplaced tube it moved home (-1: none)
        gone = [e[7] if e[10] and not mis_t.get(e[7], 0) & ~e[8] else -1 for e in pending]
        types = self._batch.type_rows(gone, [(t, self.admit[t] & self.real) for t in mis_t])
        return occs, miss, types

    @property
    def _batch(self) -> BoardBatch:
        if self._board_batch is None:
            from tube_planner_daemon.task.batch import BoardBatch

            self._board_batch = BoardBatch(self.lay)
        return self._board_batch

    def shortfall(self, cells: bytes) -> int:
        """:func:`.fill.fill_shortfall` of the state ``cells``."""
        occ = misplaced = 0
        mis_by_t: dict[int, int] = {}
        for i, b in enumerate(cells):
            if b != _EMPTY_B:
                bit = 1 << i
                occ |= bit
                if not self.admit[b] & bit:
                    misplaced |= bit
                    mis_by_t[b] = mis_by_t.get(b, 0) | bit
        return self.unfillable(occ, misplaced, mis_by_t)

    def unfillable(self, occ: int, misplaced: int, mis_by_t: dict[int, int]) -> int:
        """:func:`.fill.fill_shortfall` of a state: goal holes its misplaced tubes lack while
        the tubes standing right stay put; cached on those tubes and the misplaced counts."""
        key = (occ & ~misplaced, tuple(sorted((t, mt.bit_count()) for t, mt in mis_by_t.items())))
        n = self._fill_cache.get(key)
        if n is None:
            if len(self._fill_cache) > 200_000:
                self._fill_cache.clear()
            n = fill_shortfall(self.lay, occ, mis_by_t)
            self._fill_cache[key] = n
        return n

    def _dig_guide(self, occ: int, m: int, misplaced: int, types: list[int] | tuple[int, ...] = ()) -> int:
        """Guide for digging out a few buried tubes: ``m`` plus, per misplaced tube, the cheapest
        of its filter patterns, where a tube standing in it costs 1 if it can be picked now
        and 3 if it is buried itself; plus, per type in ``types`` (those with misplaced
        tubes), the same cost for the cheapest empty hole admitting it (2 if none is empty)."""
        total = m
        masks = self.pattern_masks
        hard = occ & ~accessible_mask(self.lay, occ)
        while misplaced:
            low = misplaced & -misplaced
            misplaced ^= low
            total += min((occ & mk).bit_count() + 2 * (hard & mk).bit_count() for mk in masks[low.bit_length() - 1])
        empty = self.real & ~occ
        for t in types:
            e = empty & self.admit[t]
            best = 2
            while e and best:
                low = e & -e
                e ^= low
                c = min((occ & mk).bit_count() + 2 * (hard & mk).bit_count() for mk in masks[low.bit_length() - 1])
                if c < best:
                    best = c
            total += best
        return total



def _mis_by_type(mis_t: dict[int, int], k: int, low: int, lowd: int, d_ok: int) -> dict[int, int]:
    """A child's misplaced tubes per type (of the types with misplaced tubes in its parent,
    ``mis_t``), the child having moved type ``k`` from bit ``low`` to bit ``lowd``."""
    out = {}
    for t, mt in mis_t.items():
        if t == k:
            mt = (mt & ~low) | (0 if d_ok else lowd)
        if mt:
            out[t] = mt
    return out


def _plan_moves(start: TaskState, pairs: list[tuple[int, int]]) -> tuple[TaskMove, ...]:
    lay = start.layout
    moves = []
    cells = bytearray(start.cells)
    for s, d in pairs:
        moves.append(TaskMove(chr(cells[s]), lay.holes[s], lay.holes[d]))  # type: ignore[arg-type]
        cells[d], cells[s] = cells[s], _EMPTY_B
    return tuple(moves)


_DEEP_DEPTH = 7  #: hill-climbing on a plateau: deepest digging step [moves]
_DEEP_BEAM = 32  #: ... and states kept per depth
_RESTARTS = 20  #: randomised hill-climbing restarts after the first, deterministic one
_RESTART_SHARE = 0.2  #: restarts stop after this share of the time budget
_RESTART_FACTOR = 1.0  #: ... or after this many times the expansions of the first hill-climb
_NOISE = 1.5  #: restarts: random value added to the guide, uniform in [0, _NOISE)
_RESTART_BEAM = 16  #: restarts: states kept per breadth-first depth
_RESTART_DEPTH = 5  #: restarts: deepest escape from a plateau [moves]


class _Budget(Exception):
    """The time or expansion budget is spent (internal control flow)."""


class _EscapeOver(Exception):
    """The share of the time budget for escaping plateaus is spent (internal control flow)."""


class _RefineOver(Exception):
    """The budget of the plan refinement is spent (internal control flow)."""


def _search_fast(
    start: TaskState,
    wm: WeightMap,
    *,
    w: float,
    t0: float,
    timeout_s: float,
    max_expanded: int | None,
) -> TaskPlanResult:
    """The default mode (:func:`_fast_stages`); the worker processes of any building attempts
    started early (stage 2a on crowded racks, round 15) are stopped before it returns."""
    pools: list[BuildPool] = []
    try:
        return _fast_stages(start, wm, w, t0, timeout_s, max_expanded, pools)
    finally:
        for pool in pools:
            pool.close()


def _fast_stages(start: TaskState, wm: WeightMap, w: float, t0: float, timeout_s: float, max_expanded: int | None,
                 pools: list[BuildPool]) -> TaskPlanResult:
    """The default mode: the focused search, enforced hill-climbing with restarts, then a
    complete best-first search.

    Stage 0: the focused search (:class:`.focused.FocusedSearch` with the simple filters and the
    weight map's records) for :data:`_FOCUSED_SHARE` of the budget (:data:`_FOCUSED_SHARE_CROWDED`
    on racks at least :data:`_BUILD_DENSITY` full, where stage 2a needs the time); a plan at the admissible
    bound is returned at once, any other plan is the one the stages below must beat (the first
    climb is abandoned once it is as long). The stages below run as with the budget left.
    Stage -1, if the problem has an empty buffer rack (goal ``.`` everywhere), no weight-map
    records and no budget in expansions (:func:`_with_buffer_rack`): the other racks alone
    first, then a plan through the buffer (:mod:`.buffer`); the shorter is the result if the
    racks alone had a plan, else the plan through the buffer is the plan to beat after stage 0.
    Stage 1 (:func:`_hill_climb`, then up to :data:`_RESTARTS` seeded, randomised restarts
    within a budget): the shortest plan found, detours removed by :func:`_shorten`.
    Stage 2, only if every climb got stuck: one more deterministic climb whose guide counts
    the goal holes the misplaced tubes lack (:func:`.fill.fill_shortfall`) and which digs up
    to :data:`_DEEP_DEPTH` moves deep on plateaus. Stage 2a, if that gets stuck too on a
    crowded rack (at least :data:`_STUCK_BUILD_DENSITY` of the holes full), without weight-map records
    and without a budget in expansions: :mod:`.build` fills a chosen final state hole by hole
    (at most :data:`_BUILD_ATTEMPTS` attempts of :data:`_BUILD_ATTEMPT_S`, :data:`_BUILD_WORKERS` at a
    time in worker processes, until :data:`_BUILD_SHARE` of the time budget), from the start and
    from the beam's nearest states. On racks at least :data:`_BUILD_DENSITY` full (round 15) its
    attempts from the start begin in one worker process right after stage 0, while this process
    runs the beam (:data:`_BEAM_RUNS_CROWDED`, then :data:`_BEAM_DEEP_CROWDED` with the three-layer
    guide where those came no nearer than 2 misplaced, round 19); ``pools`` gets that pool (the
    caller stops it). There, if neither stage 0 nor
    the beam planned, stages 1 and 2 are skipped (:data:`_CROWDED_CLIMBS`, round 17: the climbs
    ended stuck and kept a core from building) and stage 2a begins at once with both workers.
    Then :func:`_climb_escaping` from the stuck state with the fewest misplaced tubes (then the
    smallest shortfall), within :data:`_ESCAPE_SHARE` of the time budget.
    The escapes try dig-out macro-moves first (:func:`_escape_by_digging`).
    Stage 2b, only if no plan yet: the focused search resumes (:data:`_FOCUSED_LATE_SHARE` of
    the time left).
    Stage 3, only if that fails too: a weighted best-first search (priority
    ``g + w * guide``) from the stuck state with the fewest misplaced tubes (digging first
    when at most :data:`_DIG_MAX` remain); it is complete, so exhausting it proves
    infeasibility.
    Last, a plan longer than the admissible bound is shortened (:func:`_shorten`) and
    refined (:func:`_refine`, if :data:`_REFINE_FACTOR` is above 0) within its own budget; a spent budget there keeps the plan. A plan
    still at least :data:`_POLISH_RATIO` times the bound or :data:`_POLISH_SLACK` moves above it,
    without weight-map records and without a budget in expansions, is polished by SAT over
    windows (:mod:`.polish`) within :data:`_POLISH_SHARE` of the time budget and
    :data:`_POLISH_S_PER_MOVE` per move.
    """
    exp = _Expander(start, wm)
    deadline = t0 + timeout_s
    budget = max_expanded if max_expanded is not None else -1
    lb = start.misplaced()
    if lb == 0:
        return TaskPlanResult(TaskStatus.SOLVED, "", (), 0, 0, True, 0, time.monotonic() - t0)
    counts = {"expanded": 0, "best": lb}
    buffered = None
    # no weight-map records and no budget in expansions: the stages that need neither may run
    free = not exp.use_wm and budget < 0
    if free:
        # an empty buffer rack (buffer.py): the other racks alone first, then a plan through it
        early = _with_buffer_rack(start, exp, w, t0, timeout_s)
        if isinstance(early, TaskPlanResult):
            return early
        buffered = early

    pool: BuildPool | None = None  # stage 2a's attempts, begun early on crowded racks (below)

    def tick() -> None:
        counts["expanded"] += 1
        if budget >= 0 and counts["expanded"] > budget:
            raise _Budget
        if counts["expanded"] % 16 == 0:
            if time.monotonic() > deadline:
                raise _Budget
            if pool is not None:
                pool.poll()  # hand the workers their next attempts

    def budget_result() -> TaskPlanResult:
        if budget >= 0 and counts["expanded"] > budget:
            what = f"{max_expanded} expanded states"
        else:
            what = f"{timeout_s:g} s ({counts['expanded']} states expanded)"
        return TaskPlanResult(
            TaskStatus.TIMEOUT,
            f"no plan within {what}; the best state reached leaves {counts['best']} of {lb} tubes misplaced"
            f"{_buffer_hint(start)}",
            (), 0, lb, False, min(counts["expanded"], budget) if budget >= 0 else counts["expanded"],
            time.monotonic() - t0,
        )

    bound = _admissible_bound(start, exp)
    # stage 0: the focused search (focused.py) with the simple filters, within a share of the budget
    # the weight map as the search consults it (records, and e.g. a gripper footprint: no records needed)
    focused = FocusedSearch(start, SimpleFilter(start.layout), weight_map=wm if exp.use_wm else None)
    share = _FOCUSED_SHARE_CROWDED if free and _crowded(start) else _FOCUSED_SHARE
    have, n = _focused_plan(focused, start, exp, timeout_s=share * timeout_s,  # 0: stage 0 off
                            max_expanded=None if budget < 0 else max(1, int(share * budget)))
    counts["expanded"] += n
    if buffered is not None and (have is None or len(buffered) < len(have)):
        have = buffered  # the plan through the buffer rack (buffer.py, above), for the stages below to beat
    beam = free and _beam_wanted(start)
    near: list[list[tuple[int, int]]] = []  # moves to the beam's nearest states, for stage 2a (round 15)
    workers = min(_BUILD_WORKERS, os.cpu_count() or 1)
    if free and _crowded(start) and workers > 1 and (have is None or len(have) > bound):
        # stage 2a's attempts from the start begin now, in one worker process (round 15)
        from tube_planner_daemon.task.build import BuildPool

        pool = BuildPool(start, deadline=t0 + _BUILD_SHARE * timeout_s, attempt_s=_BUILD_ATTEMPT_S,
                         max_attempts=_BUILD_ATTEMPTS, workers=1, **_BUILD_ATTEMPT_KW)
        pools.append(pool)
    if beam and (have is None or len(have) > bound):
        # a single rack 55–90 % full (beam.py): the compiled beam's plan, for the stages below to beat
        crowded = _crowded(start)
        runs = (_BEAM_RUNS_CROWDED if crowded else _BEAM_RUNS if _crowded(start, _BEAM_SPARSE_BELOW)
                else _BEAM_RUNS_SPARSE)
        deep_run = crowded and _BEAM_DEEP_CROWDED is not None
        if deep_run:
            runs = runs + (_BEAM_DEEP_CROWDED,)
        beamed = _beam_first(start, exp, bound, runs, deadline=t0 + (_BEAM_SHARE_DEEP if deep_run else _BEAM_SHARE) * timeout_s,
                             timeout_s=timeout_s, near=near if crowded else None,
                             stalls=_BEAM_STALL_CROWDED if crowded else (), again=float("inf") if crowded else _BEAM_AGAIN,
                             # the beam stops early only for a plan (not when the workers are gone)
                             poll=None if pool is None else (lambda p=pool: p.poll() and p.plan is not None))
        if beamed is not None and (have is None or len(beamed) < len(have)):
            have = beamed
        if pool is not None and have is None and near:
            # states 1-2 tubes from the goal are built from more often than those 3-5 away (round 15)
            m_near = TaskState(start.layout, replay_cells(start, near[0])[-1]).misplaced()
            counts["best"] = min(counts["best"], m_near)  # for the reason of a timeout
            pool.add_origins(near, share=_NEAR_SHARE_CLOSE if m_near <= _NEAR_CLOSE else _NEAR_SHARE)
    if pool is not None and have is not None:
        pool.close()  # stage 2a will not run: a plan to beat exists (its workers would only take a core)
        pool = None
    if have is not None and len(have) <= bound:
        return TaskPlanResult(TaskStatus.SOLVED, "", _plan_moves(start, have), len(have), lb, True,
                              counts["expanded"], time.monotonic() - t0)
    # the stages below run as with the budget that is left
    t1 = time.monotonic()
    left_s = max(0.0, timeout_s - (t1 - t0))
    best: list[tuple[int, int]] | None = None
    # where hill-climbing got stuck with the fewest misplaced tubes: (m, prefix of moves, cells)
    stuck: list[tuple[int, list[tuple[int, int]], bytes]] = []
    # a crowded rack that neither stage 0 nor the beam planned: stage 2a at once, with both workers
    # (the climbs below end stuck there and kept a core from building; round 17)
    straight = pool is not None and not _CROWDED_CLIMBS
    if not straight:
        try:
            first = counts["expanded"]
            best = _hill_climb(start, exp, tick, counts, stuck=stuck, deep=False,
                               max_moves=None if have is None else len(have) - 1)
            if have is not None and (best is None or len(have) < len(best)):
                best = have
            # randomised restarts: keep the shortest plan; stop early once the bound is met
            attempt = 0
            # restarts may spend _RESTART_FACTOR times the expansions of the first climb (so that
            # results do not depend on the machine's load), and at most _RESTART_SHARE of the time
            restart_until = t1 + _RESTART_SHARE * left_s
            restart_budget = counts["expanded"] + (counts["expanded"] - first) * _RESTART_FACTOR
            while (
                (best is None or len(best) > bound)
                and attempt < _RESTARTS
                and counts["expanded"] < restart_budget
                and time.monotonic() < restart_until
            ):
                attempt += 1
                plan = _hill_climb(
                    start, exp, tick, counts, rng=random.Random(attempt), noise=_NOISE,
                    beam=_RESTART_BEAM, max_depth=_RESTART_DEPTH,
                    max_moves=None if best is None else len(best) - 1, stuck=stuck, deep=False,
                )
                if plan is not None and (best is None or len(plan) < len(best)):
                    best = plan
        except _Budget:
            if have is not None and (best is None or len(have) < len(best)):
                best = have
            if best is None and not stuck:
                return budget_result()
        if best is None and stuck:
            # every climb got stuck on a plateau: climb once more, with the guide counting the
            # goal holes that can no longer be filled (fill.py) and digging deeper on plateaus
            exp.fill_weight = _UNFILLABLE
            try:
                best = _hill_climb(start, exp, tick, counts, stuck=stuck, deep=True)
            except _Budget:
                return budget_result()
            exp.fill_weight = _UNFILLABLE if exp.use_wm else 0
    if best is None and (stuck or straight) and free and _crowded(start, _STUCK_BUILD_DENSITY):
        # a crowded rack (build.py): fill a chosen final state hole by hole, within a share of the time
        best = _built_plan(start, exp, deadline=t1 + _BUILD_SHARE * left_s, origins=near, pool=pool, workers=workers)
        if best is None and beam:
            best = _beam_first(start, exp, bound, _BEAM_RUNS_LATE, deadline=t1 + _BEAM_LATE_SHARE * left_s,
                               timeout_s=timeout_s)
    if best is None and stuck:
        # still stuck: from the stuck state nearest to the goal, escape
        # with bounded searches and climb on, within a share of the time budget
        escape_until = t1 + _ESCAPE_SHARE * left_s

        def escape_tick() -> None:
            tick()
            if counts["expanded"] % 16 == 0 and time.monotonic() > escape_until:
                raise _EscapeOver

        try:
            # fewest misplaced, then fewest goal holes walled in (fill.py), then shortest
            entry = min(stuck, key=lambda e: (e[0], exp.shortfall(e[2]), len(e[1])))
            best = _climb_escaping(start, exp, w, escape_tick, counts, stuck, entry)
        except _EscapeOver:
            best = None
        except _Budget:
            return budget_result()
    if best is None:
        # stage 2b: the focused search resumes where stage 0 stopped
        left = deadline - time.monotonic()
        more = None if budget < 0 else budget - counts["expanded"]
        best, n = _focused_plan(focused, start, exp, timeout_s=_FOCUSED_LATE_SHARE * left,
                                max_expanded=None if more is None else int(_FOCUSED_LATE_SHARE * more))
        counts["expanded"] += n
    if pool is not None:
        pool.close()  # done with stage 2a (or a plan came before it)
    pairs = best
    try:
        if pairs is None:
            # complete search from the stuck state nearest to the goal: moves are reversible,
            # so it lies in the start's connected component and exhausting it proves infeasibility
            if stuck:
                m_stuck, prefix, cells = min(stuck, key=lambda e: (e[0], exp.shortfall(e[2]), len(e[1])))
                suffix = None
                if m_stuck <= _DIG_MAX:
                    exp.dig = True
                    suffix = _best_first(TaskState(start.layout, cells), exp, w, tick, counts)
                    exp.dig = False
                if suffix is None:
                    suffix = _best_first(TaskState(start.layout, cells), exp, w, tick, counts)
                pairs = None if suffix is None else prefix + suffix
                if pairs is None and exp.use_wm:
                    # recorded failures can make moves one-way: search from the start as well
                    pairs = _best_first(start, exp, w, tick, counts)
            else:
                pairs = _best_first(start, exp, w, tick, counts)
    except _Budget:
        return budget_result()
    elapsed = time.monotonic() - t0
    if pairs is None:
        why = "no sequence of legal moves reaches the goal"
        if exp.use_wm:
            why += f" while avoiding the {len(wm)} recorded failures"
        return TaskPlanResult(
            TaskStatus.INFEASIBLE, f"{why} ({counts['expanded']} states explored){_buffer_hint(start, may=True)}",
            (), 0, lb, False,
            counts["expanded"], elapsed,
        )
    if len(pairs) > bound:
        pairs = _shorten(start, exp, pairs)
    if len(pairs) > bound:
        pairs = _refine(start, exp, pairs, bound, counts, deadline=deadline, budget=budget, t0=t1, timeout_s=left_s)
    long_plan = len(pairs) >= _POLISH_RATIO * bound or len(pairs) - bound >= _POLISH_SLACK
    if long_plan and free:
        polish_s = min(_POLISH_SHARE * timeout_s, _POLISH_S_PER_MOVE * len(pairs))
        pairs = _polished(start, exp, pairs, deadline=min(deadline, time.monotonic() + polish_s))
    moves = _plan_moves(start, pairs)
    proved = len(moves) <= bound
    elapsed = time.monotonic() - t0
    return TaskPlanResult(TaskStatus.SOLVED, "", moves, len(moves), lb, proved, counts["expanded"], elapsed)


_CROWDED_CLIMBS = False  #: whether the climbs run before stage 2a on crowded racks the beam did not plan (round 17: not)
_BUILD_DENSITY = 0.75  #: crowded racks: at least this share of their holes full (the time is shared for stage 2a) ...
_STUCK_BUILD_DENSITY = 0.7  #: ... build.py runs once every climb got stuck on racks at least this full (round 13) ...
_BUILD_SHARE = 0.9  #: ... until this share of the time budget left after stage 0 (0.8 before round 13) ...
_BUILD_ATTEMPT_S = 2.5  #: ... each attempt within this many seconds ...
_BUILD_ATTEMPTS = 12  #: ... and at most this many attempts (three per sweep) ...
_BUILD_WORKERS = 2  #: ... this many at once, each in a worker process (round 14; at most one per core)
#: ... and these keyword arguments of :func:`.build.build_attempt` (tests: ``query_conflicts``, so
#: that SAT sub-goals end by solver conflicts, not seconds, and the machine's load does not decide)
_BUILD_ATTEMPT_KW: dict = {}  # type: ignore[type-arg]


_BUFFER_TRIES = 12  #: buffer.py: plans built (sweeps in turn, then the next seed); the shortest is kept
_ALONE_SHARE = 0.4  #: with a buffer rack: share of the budget for the other racks planned alone


def _with_buffer_rack(start: TaskState, exp: _Expander, w: float, t0: float,
                      timeout_s: float) -> TaskPlanResult | list[tuple[int, int]] | None:
    """Stage -1 of :func:`_search_fast`, for problems with an empty buffer rack (a rack whose
    goal is ``.`` everywhere, :func:`.buffer.buffer_slots`) and without weight-map records.

    The other racks are planned alone first, within :data:`_ALONE_SHARE` of the budget: the
    buffer is not needed where they suffice (filter patterns never cross racks, so their plan
    is legal with the buffer beside them), and the search is several times faster on half the
    holes. Then :func:`_buffered_plan`. The shorter of the two, if the racks alone had one, is
    the result; else the plan through the buffer (None if there is none) is returned for the
    stages of :func:`_search_fast` to beat. Without a buffer rack: None at once.
    """
    from tube_planner_daemon.task.buffer import buffer_slots

    slots = buffer_slots(start)
    if not slots:
        return None
    lay = start.layout
    buffers = {lay.rack_of[i] for i in slots}
    rows = start.to_rows()
    alone = Problem(racks=tuple(RackProblem(n, None, rows[n], lay.goals[k]) for k, n in enumerate(lay.names)
                                if k not in buffers))
    sub = TaskState.from_problem(alone)
    res = _search_fast(sub, WeightMap(), w=w, t0=time.monotonic(), timeout_s=_ALONE_SHARE * timeout_s,
                       max_expanded=None)
    buffered = _buffered_plan(start, exp)
    if not res.solved:
        return buffered
    pairs = [(lay.index(m.src), lay.index(m.dst)) for m in res.moves]
    if buffered is not None and len(buffered) < len(pairs):
        pairs = buffered
    lb = start.misplaced()
    # optimal only at the misplaced count: a proof for the racks alone may not hold with the buffer
    return TaskPlanResult(TaskStatus.SOLVED, "", _plan_moves(start, pairs), len(pairs), lb, len(pairs) == lb,
                          res.expanded, time.monotonic() - t0)


def _buffered_plan(start: TaskState, exp: _Expander) -> list[tuple[int, int]] | None:
    """For :func:`_with_buffer_rack` (:mod:`.buffer`): with an empty buffer rack, the shortest of
    :data:`_BUFFER_TRIES` plans through it, replayed against the filters, detours removed; or
    None."""
    from tube_planner_daemon.task.buffer import plan_with_buffer_best

    pairs = plan_with_buffer_best(start, tries=_BUFFER_TRIES)
    if pairs is None:
        return None
    if not _valid_plan(start, exp, pairs):
        raise TubeError("a plan through the buffer rack (buffer.py) was rejected by the simple filters")
    return _shorten(start, exp, pairs)


def _buffer_hint(start: TaskState, may: bool = False) -> str:
    """For the reason of a timeout (or, ``may``, of an exhausted search: the racks alone have no
    plan, with more room one may exist): on a crowded rack without a buffer rack, that one would
    help."""
    from tube_planner_daemon.task.buffer import buffer_slots

    if not _crowded(start) or buffer_slots(start):
        return ""
    full, holes = start.occupancy.bit_count(), start.layout.real_mask.bit_count()
    if may:
        return (f"; {full} of {holes} holes are full: with an empty buffer rack beside it (goal '.' in every "
                f"hole) a plan may exist")
    return (f"; {full} of {holes} holes are full: an empty buffer rack beside it (goal '.' in every hole) "
            f"gives room for temporary placements")


_BEAM_DENSITY = (0.55, 0.9)  #: beam.py runs on single racks with at least / less than these shares of their holes full ...
_BEAM_RUNS = ((500, 0.2), (2000, 0.25))  #: ... with these widths in turn, each for at most this share of the time budget ...
_BEAM_SPARSE_BELOW = 0.7  #: ... below this share full (30 tubes in 50 holes; round 16) only these: ...
_BEAM_RUNS_SPARSE = ((300, 0.05),)
_BEAM_RUNS_CROWDED = ((1000, 0.12), (2000, 0.25))  #: ... from _BUILD_DENSITY full on, these first (the second only without a plan; round 15) ...
_BEAM_DEEP_CROWDED = (2000, 0.3, 3, 2)  #: ... then this one, with a 3-layer guide, only if those came no nearer than 2 misplaced (round 19) ...
_BEAM_STALL_CROWDED = (None, 25, None)  #: ... each stopped once its fewest misplaced has not fallen for this many layers (None: never), ...
_BEAM_NEAR = 4  #: ... and its nearest states kept for stage 2a to build from (build.py origins, round 15) ...
_BEAM_NEAR_MISPLACED = 5  #: ... if they leave at most this many tubes misplaced; ...
_NEAR_CLOSE = 2  #: ... with at most this many, two of three attempts from then on are from them, ...
_NEAR_SHARE_CLOSE = (2, 3)
_NEAR_SHARE = (1, 3)  #: ... else one of three
_BEAM_RUNS_LATE = ((2000, 0.25),)  #: ... and this after the build stage, until _BEAM_LATE_SHARE of the time left after stage 0 ...
_BEAM_LATE_SHARE = 0.95
_BEAM_AGAIN = 1.2  #: ... the next only while the best plan is above this many times the admissible bound ...
_BEAM_SHARE = 0.5  #: ... and all until this share of the time budget (_BEAM_SHARE_DEEP with the deep run)
_BEAM_SHARE_DEEP = 0.8


def _beam_wanted(start: TaskState) -> bool:
    """One rack of at most 64 holes (``beam.beam_supported``, not imported here: numba loads in
    0.3 s), :data:`_BEAM_DENSITY` full."""
    holes = start.layout.real_mask.bit_count()
    full = start.occupancy.bit_count()
    return len(start.layout.names) == 1 and holes <= 64 and _BEAM_DENSITY[0] * holes <= full < _BEAM_DENSITY[1] * holes


def _beam_first(start: TaskState, exp: _Expander, bound: int, runs: tuple[tuple, ...], *,
                deadline: float, timeout_s: float, near: list[list[tuple[int, int]]] | None = None,
                stalls: tuple[int | None, ...] = (), again: float = _BEAM_AGAIN,
                poll: Callable[[], bool] | None = None) -> list[tuple[int, int]] | None:
    """The shortest plan of the compiled beam searches (beam.py), ``runs`` of (width, share of
    ``timeout_s``) or (width, share, levels of the guide, above) in turn until ``deadline`` or a
    plan of at most ``again`` times ``bound`` moves, run ``i`` stopped after ``stalls[i]`` layers
    without progress (None or no entry: never), every run once ``poll()`` is True; a run with
    ``above`` only without a plan, and only if the runs before reported their nearest states
    (``near`` given) and none came nearer than ``above`` misplaced tubes. Each plan replayed, its detours removed. Without a plan, the moves to the nearest
    states of the run that came nearest (the later on a tie; at most :data:`_BEAM_NEAR`, if they
    leave at most :data:`_BEAM_NEAR_MISPLACED` tubes misplaced) are put in ``near``."""
    from tube_planner_daemon.task.beam import beam_search

    best: list[tuple[int, int]] | None = None
    nearest = _BEAM_NEAR_MISPLACED  # the fewest misplaced of the nearest states kept in ``near``, at most
    closest: int | None = None  # the fewest misplaced any run reached
    for i, run in enumerate(runs):
        width, share = run[0], run[1]
        levels = run[2] if len(run) > 2 else 2
        if len(run) > 3 and (best is not None or closest is None or closest <= run[3]):
            continue
        left = min(deadline - time.monotonic(), share * timeout_s)
        if left <= 0 or (best is not None and len(best) <= again * bound) or (poll is not None and poll()):
            break
        found = beam_search(start, width=width, timeout_s=left, keep=_BEAM_NEAR if near is not None else 0,
                            stall=stalls[i] if i < len(stalls) else None, poll=poll, levels=levels)
        pairs = found.plan
        if found.near_misplaced is not None:
            closest = found.near_misplaced if closest is None else min(closest, found.near_misplaced)
        if near is not None and found.near_misplaced is not None and found.near_misplaced <= nearest:
            nearest = found.near_misplaced
            near[:] = [list(m) for m in found.near]
        if pairs is None or not _valid_plan(start, exp, pairs):
            continue
        pairs = _shorten(start, exp, pairs)
        if best is None or len(pairs) < len(best):
            best = pairs
    return best


def _crowded(start: TaskState, density: float | None = None) -> bool:
    """True if at least ``density`` (default :data:`_BUILD_DENSITY`) of the holes hold a tube."""
    lay = start.layout
    return start.occupancy.bit_count() >= (_BUILD_DENSITY if density is None else density) * lay.real_mask.bit_count()


def _built_plan(start: TaskState, exp: _Expander, *, deadline: float, origins: Sequence[list[tuple[int, int]]] = (),
                pool: BuildPool | None = None, workers: int = 1) -> list[tuple[int, int]] | None:
    """Stage 2a of :func:`_fast_stages` (:mod:`.build`): a plan that fills a chosen final state
    hole by hole, from the start or from the end of one of ``origins`` (moves from the start: the
    beam's nearest states; two of every three attempts, :func:`.build.plan_by_building`), or None;
    replayed against the filters.
    With ``pool`` (attempts begun early, their origins given), it goes on with ``workers``
    workers until its own deadline, and on in this process if every worker failed."""
    from tube_planner_daemon.task.build import plan_by_building

    if pool is not None:
        pool.grow(workers)
        pool.run()
        pool.close()
        pairs = pool.plan
        if pairs is None and pool.resume_at is not None:
            pairs = plan_by_building(start, deadline=pool.deadline, attempt_s=_BUILD_ATTEMPT_S,
                                     max_attempts=_BUILD_ATTEMPTS, origins=pool.jobs.prefixes, **_BUILD_ATTEMPT_KW)
    else:
        if deadline - time.monotonic() < 0.5:
            return None
        pairs = plan_by_building(start, deadline=deadline, attempt_s=_BUILD_ATTEMPT_S, max_attempts=_BUILD_ATTEMPTS,
                                 workers=workers, origins=origins, **_BUILD_ATTEMPT_KW)
    if pairs is not None and not _valid_plan(start, exp, pairs):
        raise TubeError("building a final state (build.py) gave a plan the simple filters reject")
    return pairs


_POLISH_RATIO = 1.4  #: plans at least this many times the admissible bound are polished by SAT (polish.py), ...
_POLISH_SLACK = 10  #: ... or at least this many moves above it, ...
_POLISH_SHARE = 0.4  #: ... for at most this share of the time budget ...
_POLISH_S_PER_MOVE = 0.05  #: ... and this many seconds per move of the plan


def _polished(start: TaskState, exp: _Expander, pairs: list[tuple[int, int]], *,
              deadline: float) -> list[tuple[int, int]]:
    """The last step of :func:`_search_fast` on long plans (:mod:`.polish`): windows of the plan
    replaced by shorter ones that SAT finds, until ``deadline``; replayed against the filters."""
    from tube_planner_daemon.task.polish import polish_plan

    polished, _ = polish_plan(start, pairs, deadline=deadline)
    if not _valid_plan(start, exp, polished):
        raise TubeError("polishing a plan by SAT (polish.py) gave a plan the simple filters reject")
    return polished


_OPTIMAL_FAST_SHARE = 0.5  #: optimal mode: share of the budget for the default mode's search for a first plan
_FOCUSED_SHARE = 0.1  #: stage 0, the focused search, stops after this share of the time (and expansion) budget
_FOCUSED_SHARE_CROWDED = 0.05  #: ... and this on crowded racks (_BUILD_DENSITY full) without records or an expansion
#: budget, where stage 2a (build.py) needs the time (round 13)
_FOCUSED_LATE_SHARE = 0.75  #: stage 2b: when the escapes fail, it resumes for this share of the time left


def _focused_plan(focused: FocusedSearch, start: TaskState, exp: _Expander, *, timeout_s: float,
                  max_expanded: int | None) -> tuple[list[tuple[int, int]] | None, int]:
    """Stages 0 and 2b of :func:`_search_fast`: the focused search (:mod:`.focused`) with the
    simple filters and the weight map's records, resumed for ``timeout_s`` more; (the plan as
    (src, dst) pairs or None, states expanded). Its plan is replayed against the filters and the
    records."""
    if not timeout_s > 0 or (max_expanded is not None and max_expanded <= 0):
        return None, 0
    res = focused.run(timeout_s, max_expanded)
    if res.status is not TaskStatus.SOLVED:
        return None, res.expanded
    index = {h: i for i, h in enumerate(start.layout.holes) if h is not None}
    pairs = [(index[m.src], index[m.dst]) for m in res.moves]
    if not _valid_plan(start, exp, pairs):
        raise TubeError(f"the focused task search returned a plan the simple filters or the weight map reject: "
                           f"{[str(m) for m in res.moves]}")
    return pairs, res.expanded


_ESCAPE_BUDGETS = (1500, 6000)  #: expansions of each escape search, digging first, then plain
_DIG_DEPTH = 3  #: dig-out escapes: macros in a row before giving up on a plateau
_DIG_TARGETS = 4  #: dig-out escapes: target tubes tried per plateau state
_DIG_FIRST = True  #: escapes try the dig-out macro-moves before the bounded best-first searches
_ESCAPE_SHARE = 0.5  #: escapes stop at this share of the time budget left after stage 0 (stage 2b follows)


def _climb_escaping(  # type: ignore[no-untyped-def]
    start: TaskState,
    exp: _Expander,
    w: float,
    tick: Any,
    counts: dict[str, int],
    stuck: list[tuple[int, list[tuple[int, int]], bytes]],
    entry: tuple[int, list[tuple[int, int]], bytes],
) -> list[tuple[int, int]] | None:
    """Continue a stuck hill-climb: from the stuck state ``entry`` (misplaced count, moves
    from ``start``, cells), a
    bounded best-first search for any state with fewer misplaced tubes -- digging
    (:meth:`_Expander._dig_guide`, only tubes near the misplaced ones move), digging with
    the cost of opening a destination hole, then plain --
    for each budget of :data:`_ESCAPE_BUDGETS`; then hill-climbing again, and so on. Every
    round lowers the misplaced count, so this ends. Returns the whole plan from ``start``
    as (src, dst) pairs, or None when an escape fails within every budget (new stuck
    states are appended to ``stuck`` for the complete fallback)."""
    lay = start.layout
    m, prefix, cells = entry
    plan = list(prefix)
    while True:
        esc = None
        if _DIG_FIRST:
            done, esc = _escape_by_digging(start, exp, tick, counts, plan, cells, m)
            if done is not None:
                return done
        for k, budget in enumerate(() if esc is not None else _ESCAPE_BUDGETS):
            for dig, dest in ((True, False), (True, True), (False, False)):
                exp.dig, exp.dig_dest = dig, dest
                try:
                    esc = _best_first(TaskState(lay, cells), exp, w, tick, counts, until_m=m, max_expanded=budget)
                finally:
                    exp.dig = exp.dig_dest = False
                if esc is not None:
                    break
            if esc is not None:
                break
            if k == 0 and not _DIG_FIRST:
                # the bounded searches are too shallow: dig a walled-in tube out as one step
                done, esc = _escape_by_digging(start, exp, tick, counts, plan, cells, m)
                if done is not None:
                    return done
                if esc is not None:
                    break
        if esc is None:
            return None
        plan.extend(esc)
        c = bytearray(cells)
        for s, d in esc:
            c[d], c[s] = c[s], _EMPTY_B
        cells = bytes(c)
        here = TaskState(lay, cells)
        m = here.misplaced()
        if m < counts["best"]:
            counts["best"] = m
        if m == 0:
            return plan
        more: list[tuple[int, list[tuple[int, int]], bytes]] = []
        rest = _hill_climb(here, exp, tick, counts, stuck=more, deep=False)
        if rest is not None:
            return plan + rest
        m, prefix, cells = more[-1]
        plan.extend(prefix)
        stuck.append((m, list(plan), cells))


def _escape_by_digging(  # type: ignore[no-untyped-def]
    start: TaskState,
    exp: _Expander,
    tick: Any,
    counts: dict[str, int],
    plan: list[tuple[int, int]],
    cells: bytes,
    m: int,
    depth: int = _DIG_DEPTH,
):
    """Escape a plateau with dig-out macro-moves (:mod:`.dig`): per walled-in misplaced tube,
    its blockers out and the tube home, then hill-climbing on (which puts the blockers back,
    with the fill-shortfall guide so that the refill walls no hole in). A climb that gets
    stuck again without fewer than ``m`` misplaced tubes digs again, up to ``depth`` macros
    in a row.

    Returns ``(whole plan, None)`` when a climb solves it, ``(None, moves)`` for the moves
    from ``cells`` to a stuck state with fewer than ``m`` misplaced tubes, ``(None, None)``
    when no dig-out gets there."""
    lay = start.layout
    for seq in dig_out(lay, cells, exp.compiled, exp.use_wm, max_targets=_DIG_TARGETS):
        tick()
        c = bytearray(cells)
        for s, d in seq:
            c[d], c[s] = c[s], _EMPTY_B
        more: list[tuple[int, list[tuple[int, int]], bytes]] = []
        # refilling the dug-out region needs an order that walls no hole in (fill.py)
        fill_weight, exp.fill_weight = exp.fill_weight, _UNFILLABLE
        try:
            rest = _hill_climb(TaskState(lay, bytes(c)), exp, tick, counts, stuck=more, deep=False)
        finally:
            exp.fill_weight = fill_weight
        if rest is not None:
            return plan + seq + rest, None
        if not more:
            continue
        m2, prefix2, cells2 = more[-1]
        if m2 < m:
            return None, seq + prefix2
        if depth > 1 and cells2 != cells:
            done, esc = _escape_by_digging(start, exp, tick, counts, plan + seq + prefix2, cells2, m, depth - 1)
            if done is not None:
                return done, None
            if esc is not None:
                return None, seq + prefix2 + esc
    return None, None


def _valid_plan(start: TaskState, exp: _Expander, pairs: list[tuple[int, int]]) -> bool:
    """True if every move is legal and allowed in turn and the plan ends solved."""
    lay, admit, compiled, use_wm = exp.lay, exp.admit, exp.compiled, exp.use_wm
    cells = bytearray(start.cells)
    occ = start.occupancy
    for s, d in pairs:
        bs, bd = 1 << s, 1 << d
        if not occ & bs or occ & bd or not accessible_mask(lay, occ) & bs:
            return False
        if not accessible_mask(lay, occ ^ bs) & bd:
            return False
        if use_wm:
            frozen = bytes(cells)
            if compiled.pick_blocked(frozen, s) or compiled.place_blocked(frozen, s, d):
                return False
        cells[d], cells[s] = cells[s], _EMPTY_B
        occ ^= bs | bd
    return all(b == _EMPTY_B or admit[b] >> i & 1 for i, b in enumerate(cells))


def _shorten(
    start: TaskState, exp: _Expander, pairs: list[tuple[int, int]], tick: Any = None
) -> list[tuple[int, int]]:
    """Remove detours from a valid plan; every candidate is checked by replaying the whole plan.

    Candidates: a tube moved twice (``a -> b`` ... ``b -> c``) becomes one move ``a -> c``
    at either of the two places (or none, if ``c == a``); a single move is dropped.
    ``tick`` (optional) is called once per replayed candidate (a budget may stop it there).
    """
    if tick is not None:
        def valid(cand: list[tuple[int, int]]) -> bool:
            tick()
            return _valid_plan(start, exp, cand)
    else:
        def valid(cand: list[tuple[int, int]]) -> bool:
            return _valid_plan(start, exp, cand)

    improved = True
    while improved:
        improved = False
        n = len(pairs)
        for i in range(n):
            a, b = pairs[i]
            for j in range(i + 1, n):
                s_j, d_j = pairs[j]
                if b in (s_j, d_j) or a in (s_j, d_j):
                    if s_j != b:
                        break  # the hole is used by another move first
                    middle = pairs[i + 1 : j]
                    rest = pairs[j + 1 :]
                    if d_j == a:
                        options = [pairs[:i] + middle + rest]
                    else:
                        options = [pairs[:i] + [(a, d_j)] + middle + rest, pairs[:i] + middle + [(a, d_j)] + rest]
                    for cand in options:
                        if valid(cand):
                            pairs = cand
                            improved = True
                            break
                    break
            if improved:
                break
        if improved:
            continue
        for i in range(len(pairs)):
            cand = pairs[:i] + pairs[i + 1 :]
            if valid(cand):
                pairs = cand
                improved = True
                break
    return pairs


def _hill_climb(  # type: ignore[no-untyped-def]
    start: TaskState,
    exp: _Expander,
    tick: Any,
    counts: dict[str, int],
    *,
    rng: random.Random | None = None,
    noise: float = 0.0,
    beam: int = 24,
    max_depth: int = 4,
    max_moves: int | None = None,
    stuck: list[tuple[int, list[tuple[int, int]], bytes]] | None = None,
    deep: bool = True,
) -> list[tuple[int, int]] | None:
    """Stage 1 of :func:`_search_fast`: the plan as (src, dst) pairs, or None if stuck or too long.

    Repeatedly, from the present state: a breadth-first search, keeping the ``beam``
    states with the best guide per depth, up to ``max_depth`` moves deep, for the nearest
    states with fewer misplaced tubes; of those, the one with the best guide is committed
    (with the moves that lead there: the temporary placements). When stuck, ``(misplaced count, moves so far, cells)`` is appended to ``stuck``.

    With ``rng``, a uniform random value in ``[0, noise)`` is added to the guide of every
    state it ranks (randomised restarts); ``max_moves`` abandons plans growing longer.
    """
    cells = start.cells
    m = start.misplaced()
    committed = {cells}
    plan: list[tuple[int, int]] = []
    rand = rng.random if rng is not None else None
    while m > 0:
        chosen = _local_search(exp, tick, cells, m, committed, rand, noise, beam, max_depth)
        if chosen is None and deep:
            # a plateau deeper than max_depth: dig (only tubes near the misplaced ones move,
            # ranked by the cost of clearing their patterns), deeper and wider
            for dest in (False, True):
                exp.dig, exp.dig_dest = True, dest
                try:
                    chosen = _local_search(exp, tick, cells, m, committed, rand, noise, _DEEP_BEAM, _DEEP_DEPTH)
                finally:
                    exp.dig = exp.dig_dest = False
                if chosen is not None:
                    break
        if chosen is None:
            if stuck is not None:
                stuck.append((m, list(plan), cells))
            return None
        _, m, cells, seq, _ = chosen
        committed.add(cells)
        plan.extend(seq)
        if max_moves is not None and (len(plan) > max_moves or (len(plan) == max_moves and m > 0)):
            return None
        if m < counts["best"]:
            counts["best"] = m
    return plan


def _local_search(  # type: ignore[no-untyped-def]
    exp: _Expander,
    tick: Any,
    cells: bytes,
    m: int,
    committed: set[bytes],
    rand: Any,
    noise: float,
    beam: int,
    max_depth: int,
):
    """One step of :func:`_hill_climb`: a beam-limited breadth-first search from ``cells``
    (``m`` misplaced) for the nearest states with fewer misplaced tubes; the best as
    ``(key, m, cells, moves, guide)``, or None if there is none within ``max_depth``."""
    frontier: list[tuple[bytes, tuple[tuple[int, int], ...]]] = [(cells, ())]
    local = {cells}
    for _depth in range(max_depth):
        # a state with fewer misplaced tubes is one direct move from a frontier state:
        # look for those first, expand everything only when there is none
        # candidates as (key, m1, index, child, frontier index, src, dst, guide): the index
        # keeps ties in generation order; the moves are built for the chosen ones only
        better = []
        for fi, (fcells, _seq) in enumerate(frontier):
            tick()
            for s, d, child, m1, guide in exp.children(fcells, direct_only=True)[1]:
                if m1 < m and child not in committed:
                    key = guide + noise * rand() if rand is not None else guide
                    better.append((key, m1, len(better), child, fi, s, d, guide))
        if better:
            e = min(better)
            return e[0], e[1], e[3], frontier[e[4]][1] + ((e[5], e[6]),), e[7]
        rest = []
        for fi, (fcells, _seq) in enumerate(frontier):
            tick()
            _, kids = exp.children(fcells)
            for s, d, child, m1, guide in kids:
                if child in local or child in committed:
                    continue
                local.add(child)
                key = guide + noise * rand() if rand is not None else guide
                rest.append((key, m1, len(rest), child, fi, s, d, guide))
        rest.sort()
        frontier = [(e[3], frontier[e[4]][1] + ((e[5], e[6]),)) for e in rest[:beam]]
        if not frontier:
            break
    return None


def _best_first(  # type: ignore[no-untyped-def]
    start: TaskState,
    exp: _Expander,
    w: float,
    tick: Any,
    counts: dict[str, int],
    *,
    until_m: int = 1,
    max_expanded: int | None = None,
    avoid: set[bytes] | None = None,
):
    """Weighted best-first search (priority ``g + w * guide``) for a state with fewer than
    ``until_m`` misplaced tubes (1: the goal); the moves as (src, dst) pairs, or None if the
    space is exhausted (a proof when ``until_m`` is 1, no ``avoid`` and no digging) or
    ``max_expanded`` is spent. States in ``avoid`` are not entered."""
    heappush, heappop = heapq.heappush, heapq.heappop
    parent_of: list[int] = [-1]
    move_of: list[tuple[int, int]] = [(-1, -1)]
    g_of: list[int] = [0]
    cells_of: list[bytes] = [start.cells]
    seen: dict[bytes, int] = {start.cells: 0}
    heap: list[tuple[float, int, int, int]] = [(0.0, start.misplaced(), 0, 0)]
    counter = 0
    expanded = 0
    while heap:
        _, m, _, node = heappop(heap)
        tick()
        expanded += 1
        if max_expanded is not None and expanded > max_expanded:
            return None
        if m < counts["best"]:
            counts["best"] = m
        g1 = g_of[node] + 1
        _, kids = exp.children(cells_of[node])
        for s, d, child, m1, guide in kids:
            if child in seen or (avoid is not None and child in avoid):
                continue
            idx = len(cells_of)
            seen[child] = idx
            cells_of.append(child)
            parent_of.append(node)
            move_of.append((s, d))
            g_of.append(g1)
            if m1 < until_m:
                pairs = []
                n = idx
                while parent_of[n] >= 0:
                    pairs.append(move_of[n])
                    n = parent_of[n]
                pairs.reverse()
                return pairs
            counter += 1
            heappush(heap, (g1 + w * guide, m1, -counter, idx))
    return None


#: refinement may spend this many times the expansions that found the plan: off since round 17
#: (2.0 before; on the benchmark's one-rack racks of 20-35 tubes it shortened none of the 27 plans it
#: ran on, at up to 0.46 s each, since the compiled beam runs at 30 tubes (round 16); the median
#: ratios of every 25- to 35-tube row were the same without it, 3.29 against 3.27 at 40 tubes)
_REFINE_FACTOR = 0.0
_REFINE_MIN = 100  #: ... but at least this many expansions
#: ... with weight-map records: off (re-plans of the combined planner must stay fast; at 0.5
#: their median time per call was 2.5 times that without refinement)
_REFINE_FACTOR_WM = 0.0
_REFINE_SHARE = 0.2  #: ... and it stops at this share of the time budget
_REFINE_NOISE = 1.5  #: refinement climbs: random value added to the guide, uniform in [0, this)


def _refine(
    start: TaskState,
    exp: _Expander,
    pairs: list[tuple[int, int]],
    bound: int,
    counts: dict[str, int],
    *,
    deadline: float,
    budget: int,
    t0: float,
    timeout_s: float,
) -> list[tuple[int, int]]:
    """Anytime improvement of a valid plan (large-neighbourhood search in plan space).

    Repeatedly cut the plan after a state from which it still makes detours (its remaining
    length exceeds the misplaced count there), climb again from that state with seeded
    noise on the guide, and splice the new suffix in when it is shorter; every splice is
    shortened by :func:`_shorten` and checked by replay. Runs within
    :data:`_REFINE_FACTOR` (with weight-map records :data:`_REFINE_FACTOR_WM`: off) times the
    expansions spent so far, each replayed candidate plan counting as one (at least
    :data:`_REFINE_MIN`; budgets in expansions keep results independent of the machine's
    load) and at most until :data:`_REFINE_SHARE` of the time budget, the deadline or
    ``max_expanded``; stops early when the plan reaches the admissible ``bound``.

    Returns:
        The shortest valid plan found (``pairs`` itself when nothing shorter was found).
    """
    lay_admit = exp.admit
    factor = _REFINE_FACTOR_WM if exp.use_wm else _REFINE_FACTOR
    if factor <= 0:
        return pairs
    limit = counts["expanded"] + max(_REFINE_MIN, int(factor * counts["expanded"]))
    until = min(deadline, t0 + _REFINE_SHARE * timeout_s)
    rng = random.Random(len(pairs) * 7919 + bound)

    def tick() -> None:
        counts["expanded"] += 1
        if counts["expanded"] > limit or (budget >= 0 and counts["expanded"] > budget):
            raise _RefineOver
        if counts["expanded"] % 16 == 0 and time.monotonic() > until:
            raise _RefineOver

    def misplaced(cells: bytes) -> int:
        return sum(1 for i, b in enumerate(cells) if b != _EMPTY_B and not lay_admit[b] >> i & 1)

    best = pairs
    try:
        while len(best) > bound:
            states = replay_cells(start, best)
            n = len(best)
            # cut points: states whose remaining plan makes at least one detour
            cuts = [i for i in range(n) if n - i > misplaced(states[i])]
            if not cuts:
                break
            i = rng.choice(cuts)
            here = TaskState(start.layout, states[i])
            suffix = _hill_climb(
                here, exp, tick, counts, rng=rng, noise=_REFINE_NOISE,
                beam=_RESTART_BEAM, max_depth=_RESTART_DEPTH, max_moves=n - i, deep=False,
            )
            if suffix is None or i + len(suffix) >= n:
                continue
            cand = best[:i] + suffix
            if not _valid_plan(start, exp, cand):
                continue
            best = cand
            best = _shorten(start, exp, cand, tick)
    except _RefineOver:
        pass
    return best
