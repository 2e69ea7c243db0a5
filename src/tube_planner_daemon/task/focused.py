"""A focused task search against a grasp filter: the gripper's footprint, or the simple filters.

Designed first for the gripper's footprint (:mod:`tube_planner_daemon.footprint`), where the
hill-climbing task planner's guide no longer sees why a tube cannot be picked -- a taller tube
two holes away, a neighbour that is already in its goal -- and spends its budget on plateaus.
It plans against any :class:`.grasp_filter.GraspFilter`; with :class:`.grasp_filter.SimpleFilter`
it is the first stage of :func:`.search.plan_task`'s default mode.

- **Moves**: a pick needs an unblocked grasp at the source; a move needs a grasp *ring* free at
  both the pick and the place (the tube may turn about its axis). Recorded failures (the
  weight map) are honoured as in the task planner.
- **Focused children**: direct moves of misplaced tubes into holes their goal admits (the least
  harmful few); for a tube whose grasps are all blocked, moves of its blockers (to their own goal
  away from it, or to a buffer hole); for a goal region with too few placeable holes left, moves
  of the tubes that block them; buffer moves only for tubes that have no direct move. Buffer
  holes are ranked by the harm a tube there would do (grasps it takes from misplaced tubes and
  from needed goal holes, another blocker next to a blocked tube).
- **Dig sequences** as single steps: for a blocked misplaced tube, its blockers moved out of the
  way one by one (a blocked blocker dug out first, two levels deep), then the tube into its goal
  -- the temporary placements that crowded racks need, found without a plateau search.
- **Guide**: misplaced tubes; for each blocked misplaced tube, the moves needed before it can
  be picked (two per placed neighbour that must make way: out and back; one per blocked
  misplaced neighbour); twice the shortfall of each goal region: how many of the type's
  misplaced tubes cannot be put in, in any order, given the tubes already placed (a small
  search over fill orders, memoised on the region's surroundings -- a hole between two placed
  tubes may have no grasp left). A state with a misplaced tube in a frozen cluster
  (:func:`.grasp_filter.frozen_tubes`) is a dead end.
- **Search**: greedy best-first on ``g + W * guide`` with deferred evaluation (children are
  queued with their parent's guide and evaluated when taken), closed set on the state; two
  variants of the tie-breaks in turn (:data:`VARIANTS`). A spent budget is ``timeout``;
  ``infeasible`` is a proof only before the search (a frozen cluster with a misplaced tube):
  an exhausted focused search is not complete.

Pure: no ROS, no pybullet.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import replace
from typing import Mapping

from tube_planner_daemon.task.grasp_filter import GraspFilter, frozen_tubes
from tube_planner_daemon.task.result import TaskPlanResult, TaskStatus, capacity_problem
from tube_planner_daemon.task.state import TaskMove, TaskState, _bits
from tube_planner_daemon.task.weights import WeightMap

__all__ = ["FocusedSearch", "plan_focused", "frozen_misplaced", "VARIANTS"]

#: (weight W of the guide in the priority g + W * guide, harm of one more blocker next to a blocked
#: tube, guide cost of a placed tube that must make way): tried in turn, each with a share of the
#: budget. Greedy search is sensitive to its tie-breaks: a scene where one variant buries a tube
#: the other usually plans at once (on 137 random scenes, 5 s each: 136 and 134 solved alone,
#: with different failures).
VARIANTS = ((3.0, 0.6, 2), (3.0, 0.0, 2))
_SHARES = (1 / 2, 1.0)  #: each variant's share of the budget left when it starts
DEAD = 1 << 20  #: the guide of a state from which the goal cannot be reached
_EMPTY = ord(".")
_BUFFERS = 3  #: buffer holes tried per tube that needs one
_DIRECT = 6  #: goal holes tried per tube (the least harmful)
_BLOCKERS = 3  #: blockers moved per blocked tube or hole
_PACK_STATES = 3000  #: fill orders examined per region before the shortfall counts as zero
_MEMO_STATES = 4096  #: states whose grasp masks are memoised (cleared when full)
_DIG_DEPTH = 2  #: dig sequences: blockers of blockers ... this many levels down
_DIG_REMOVALS = 8  #: ... and at most this many blockers removed per tube
_DIG_TUBES = 4  #: dig sequences per state, for the blocked tubes cheapest to free


class _Planner:
    def __init__(self, start: TaskState, filt: GraspFilter, records: WeightMap | None,
                 weight: float = VARIANTS[0][0], stuck_harm: float = VARIANTS[0][1], placed_dig: int = VARIANTS[0][2],
                 pack_memo: dict[tuple, int] | None = None) -> None:
        self.filt = filt
        self.weight = weight
        self.stuck_harm = stuck_harm
        self.placed_dig = placed_dig
        lay = start.layout
        self.layout = lay
        self.real = [i for i, h in enumerate(lay.holes) if h is not None]
        self.admit = lay.admit
        comp = records.compiled(start) if records is not None else None  # not `if records`: an empty map may still forbid moves
        self.rec = comp if comp is not None and not comp.empty else None
        types = sorted({b for b in start.cells if b != _EMPTY})
        self.types = types
        self.goal = {k: lay.admit[k] & lay.real_mask for k in types}
        # per goal region: the cells whose tubes can block grasps in it (the memo key of its packing)
        self.window: dict[int, tuple[int, ...]] = {}
        for k in types:
            w = set(_bits(self.goal[k]))
            for i in list(w):
                w.update(filt.neighbours(i))
            self.window[k] = tuple(sorted(w))
        # reverse footprint: hole d -> [(j, type byte t at j, {type byte at d: grasps of t at j it blocks})]
        self.influence: dict[int, list[tuple[int, int, Mapping[int, int]]]] = {}
        for j in self.real:
            for t in types:
                for d, per in filt.blocking(j, t):
                    self.influence.setdefault(d, []).append((j, t, per))
        self.pack_memo: dict[tuple, int] = pack_memo if pack_memo is not None else {}
        self._near_cache: dict[int, frozenset[int]] = {}
        self._free_memo: dict[bytes, dict] = {}
        self.evals: dict[bytes, tuple] = {}
        # the search so far (open list, parents, best g, closed set, tie counter): search() resumes it
        self._run: tuple | None = None

    # ------------------------------------------------------------------ moves
    def pickable(self, cells: bytes, s: int) -> bool:
        if self.free(cells, s, cells[s]) == 0:
            return False
        r = self.rec
        return not (r is not None and r.pick_mask >> s & 1 and r.pick_blocked(cells, s))

    def movable(self, cells: bytes, s: int, d: int) -> bool:
        return bool(self.targets(cells, s) >> d & 1)

    def targets(self, cells: bytes, s: int) -> int:
        """Bitboard of the empty holes the tube at ``s`` may move to (the filter's move test and
        the recorded place failures; not the pick records: see :meth:`pickable`), memoised per state."""
        memo = self._free_memo.get(cells)
        if memo is None:
            if len(self._free_memo) > _MEMO_STATES:
                self._free_memo.clear()
            memo = self._free_memo[cells] = {}
        key = ("t", s)
        out = memo.get(key)
        if out is None:
            out = self.filt.place_mask(cells, s)
            r = self.rec
            if r is not None and out & r.place_mask:
                for d in _bits(out & r.place_mask):
                    if r.place_blocked(cells, s, d):
                        out &= ~(1 << d)
            memo[key] = out
        return out

    # ------------------------------------------------------------------ guide
    def evaluate(self, cells: bytes) -> tuple:
        """(guide, misplaced, per-type need, pickable misplaced, blocked misplaced)."""
        hit = self.evals.get(cells)
        if hit is not None:
            return hit
        filt = self.filt
        admit = self.admit
        mis, free_mis, stuck = [], [], []
        need: dict[int, int] = {}
        h = 0
        for i in self.real:
            b = cells[i]
            if b == _EMPTY or admit[b] >> i & 1:
                continue
            mis.append(i)
            need[b] = need.get(b, 0) + 1
            h += 1
            if self.pickable(cells, i):
                free_mis.append(i)
                continue
            stuck.append(i)
            h += self.dig_cost(cells, i)
        if stuck and any(not admit[cells[i]] >> i & 1 for i in frozen_tubes(filt, cells)):
            h = DEAD  # a misplaced tube that no sequence of moves can free
        else:
            for k, n in need.items():
                h += 2 * self.shortfall(cells, k, n)
        out = (h, mis, need, free_mis, stuck)
        self.evals[cells] = out
        return out

    def dig_cost(self, cells: bytes, i: int) -> int:
        """Extra moves before the blocked tube at ``i`` can be picked: the neighbours that must
        leave first, removed most-blocking first (pickable misplaced ones leave anyway and cost
        nothing; placed ones and blocked ones cost a move each); 1 for a record."""
        filt = self.filt
        b = cells[i]
        if self.free(cells, i, b) != 0:
            return 1  # a recorded failure, not the footprint
        admit = self.admit
        work = bytearray(cells)
        placed = []
        for j in filt.blockers(cells, i):
            if admit[cells[j]] >> j & 1 or self.free(cells, j, cells[j]) == 0:
                placed.append(j)
            else:
                work[j] = _EMPTY
        cost = 0
        for j in placed:
            if filt.free(bytes(work), i, b) != 0:
                break
            work[j] = _EMPTY
            # a placed tube leaves and (usually) comes back: two moves; a blocked misplaced one
            # moves anyway, but first
            cost += self.placed_dig if admit[cells[j]] >> j & 1 else 1
        return cost

    def shortfall(self, cells: bytes, k: int, n: int) -> int:
        """How many of ``n`` misplaced type-``k`` tubes cannot be put into their goal region in
        any order, the placed tubes staying (misplaced ones are taken as gone: optimistic)."""
        admit = self.admit
        holes = [i for i in _bits(self.goal[k]) if cells[i] == _EMPTY or not admit[cells[i]] >> i & 1]
        if len(holes) < n:
            return n - len(holes)
        ctx = bytearray(cells)
        for i in self.window[k]:
            b = ctx[i]
            if b != _EMPTY and not admit[b] >> i & 1:
                ctx[i] = _EMPTY
        key = (k, n, bytes(ctx[i] for i in self.window[k]))
        hit = self.pack_memo.get(key)
        if hit is not None:
            return hit
        best = self._pack(ctx, holes, k, n)
        self.pack_memo[key] = n - best
        return n - best

    def _pack(self, ctx: bytearray, holes: list[int], k: int, n: int) -> int:
        """Most tubes (up to ``n``) placeable into ``holes`` one by one, each with a free grasp."""
        filt = self.filt
        best = 0
        seen: set[int] = set()
        cells = bytearray(ctx)

        def dfs(mask: int, size: int) -> bool:
            nonlocal best
            if size > best:
                best = size
            if size >= n:
                return True
            if len(seen) > _PACK_STATES:
                best = n  # undecided: optimistic
                return True
            frozen = bytes(cells)
            opts = []
            for bit, i in enumerate(holes):
                if mask >> bit & 1:
                    continue
                f = filt.free(frozen, i, k)
                if f != 0:
                    opts.append((bin(f).count("1") if f > 0 else 999, bit, i))
            opts.sort()  # the most constrained hole first, while it still has a grasp
            for _, bit, i in opts:
                child = mask | 1 << bit
                if child in seen:
                    continue
                seen.add(child)
                cells[i] = k
                done = dfs(child, size + 1)
                cells[i] = _EMPTY
                if done:
                    return True
            return False

        dfs(0, 0)
        return min(best, n)

    # ------------------------------------------------------------------ children
    def free(self, cells: bytes, i: int, k: int) -> int:
        """``filt.free(cells, i, k)``, memoised per state."""
        memo = self._free_memo.get(cells)
        if memo is None:
            if len(self._free_memo) > _MEMO_STATES:
                self._free_memo.clear()
            memo = self._free_memo[cells] = {}
        v = memo.get((i, k))
        if v is None:
            v = memo[(i, k)] = self.filt.free(cells, i, k)
        return v

    def harm(self, cells: bytes, d: int, k: int, need: Mapping[int, int]) -> float:
        """What a type-``k`` tube at empty ``d`` would cost: grasps it takes from misplaced tubes
        and from needed goal holes (fully blocking one counts most), and a needed goal hole used."""
        memo = self._free_memo.get(cells)
        if memo is not None:
            v = memo.get(("harm", d, k))
            if v is not None:
                return v
        v = self._harm(cells, d, k, need)
        self._free_memo.setdefault(cells, {})[("harm", d, k)] = v
        return v

    def _harm(self, cells: bytes, d: int, k: int, need: Mapping[int, int]) -> float:
        admit = self.admit
        filt = self
        out = 0.0
        for t, n in need.items():
            if n and self.goal[t] >> d & 1 and t != k:
                out += 4.0
        for j, t, per in self.influence.get(d, ()):
            m = per.get(k, 0)
            if not m:
                continue
            b = cells[j]
            if b == t and not admit[b] >> j & 1:
                f = filt.free(cells, j, t)
                if f > 0 and f & ~m == 0:
                    out += 3.0
                elif f > 0:
                    out += (f & m).bit_count() / 108.0
                elif f == 0:
                    out += self.stuck_harm  # one more tube to clear before a blocked tube can leave
            elif b == _EMPTY and need.get(t) and self.goal[t] >> j & 1:
                f = filt.free(cells, j, t)
                if f > 0 and f & ~m == 0:
                    out += 2.0
                elif f > 0:
                    out += (f & m).bit_count() / 108.0
        return out

    def _apply(self, cells: bytes, s: int, d: int) -> bytes:
        c = bytearray(cells)
        c[s], c[d] = _EMPTY, c[s]
        return bytes(c)

    def _destination(self, cells: bytes, j: int, protect: frozenset[int], need: Mapping[int, int]) -> int | None:
        """Where to put tube ``j`` out of the way: a hole its goal admits if ``j`` is misplaced,
        else a buffer hole; never where it would newly block a grasp of a ``protect`` tube; the
        least harmful first."""
        k = cells[j]
        own = self.goal[k]
        placed = bool(self.admit[k] >> j & 1)
        goal_holes, buffer_holes = [], []
        free_after = self.filt.free_after
        for d in _bits(self.targets(cells, j)):
            in_goal = bool(own >> d & 1)
            if any(d in self._near_set(t) for t in protect):
                if any(free_after(cells, t, j, d) != self.free(cells, t, cells[t]) for t in protect
                       if d in self._near_set(t)):
                    continue
            (goal_holes if in_goal else buffer_holes).append(d)
        if placed:
            # a placed tube stays in its goal region only where it blocks nothing that matters
            goal_holes = [d for d in goal_holes if self.harm(cells, d, k, need) == 0.0]
        pool = goal_holes or buffer_holes
        if not pool:
            return None
        return min(pool, key=lambda d: (self.harm(cells, d, k, need), d))

    def _near_set(self, t: int) -> frozenset[int]:
        hit = self._near_cache.get(t)
        if hit is None:
            hit = self._near_cache[t] = frozenset(self.filt.neighbours(t))
        return hit

    def dig(self, cells: bytes, t: int, depth: int, avoid: frozenset[int], need: Mapping[int, int]
            ) -> tuple[list[tuple[int, int]], bytes] | None:
        """Moves that make the tube at ``t`` pickable: its blockers out of the way (each made
        pickable first, to ``depth`` levels), ``avoid`` left alone. None if not found."""
        moves: list[tuple[int, int]] = []
        protect = avoid | {t}
        for _ in range(_DIG_REMOVALS):
            if self.pickable(cells, t):
                return moves, cells
            order = [j for j in self.filt.blockers(cells, t) if j not in avoid]
            order.sort(key=lambda j: not self.pickable(cells, j))  # stable: the freeing ones first
            for j in order[:_BLOCKERS + 1]:
                sub: list[tuple[int, int]] = []
                c2 = cells
                if not self.pickable(cells, j):
                    if depth == 0:
                        continue
                    got = self.dig(cells, j, depth - 1, protect, need)
                    if got is None:
                        continue
                    sub, c2 = got
                d = self._destination(c2, j, protect, need)
                if d is None:
                    continue
                moves += sub + [(j, d)]
                cells = self._apply(c2, j, d)
                break
            else:
                return None
        return (moves, cells) if self.pickable(cells, t) else None

    def macros(self, cells: bytes, ev: tuple) -> list[tuple[list[tuple[int, int]], float]]:
        """Dig sequences for the blocked misplaced tubes, each ending with the freed tube's move
        into its goal where one is open."""
        h, mis, need, free_mis, stuck = ev
        out = []
        for s in sorted(stuck, key=lambda i: (self.dig_cost(cells, i), i))[:_DIG_TUBES]:
            got = self.dig(cells, s, _DIG_DEPTH, frozenset(), need)
            if got is None or not got[0]:
                continue
            moves, c = got
            k = c[s]
            best = None
            for d in self.real:
                if c[d] == _EMPTY and self.goal[k] >> d & 1 and self.movable(c, s, d):
                    key = (self.harm(c, d, k, need), d)
                    if best is None or key < best:
                        best = key
            if best is not None:
                moves = moves + [(s, best[1])]
            out.append((moves, 0.25))
        return out

    def children(self, cells: bytes, ev: tuple) -> list[tuple[int, int, float]]:
        """(source, destination, tie-break) of the focused moves of a state."""
        h, mis, need, free_mis, stuck = ev
        filt = self.filt
        empties = [d for d in self.real if cells[d] == _EMPTY]
        out: dict[tuple[int, int], float] = {}

        def buffers(s: int) -> None:
            """The least harmful holes outside the tube's goal region."""
            k = cells[s]
            scored = []
            for d in empties:
                if self.goal[k] >> d & 1 or not self.movable(cells, s, d):
                    continue
                scored.append((self.harm(cells, d, k, need), d))
            scored.sort()
            for hm, d in scored[:_BUFFERS]:
                out.setdefault((s, d), 1.0 + hm)

        def relocate(j: int, freeing: int) -> None:
            """Moves of tube ``j`` (a blocker of ``freeing``) to its goal or a buffer, away from
            ``freeing``."""
            near = self._near_set(freeing)
            k = cells[j]
            own = self.goal[k]
            direct = sorted((self.harm(cells, d, k, need), d) for d in empties
                            if own >> d & 1 and d not in near and self.movable(cells, j, d))
            for hm, d in direct[:_DIRECT]:
                out.setdefault((j, d), 0.5 + hm)
            buffers(j)

        for s in free_mis:
            k = cells[s]
            own = self.goal[k]
            direct = sorted((self.harm(cells, d, k, need), d) for d in empties
                            if own >> d & 1 and self.movable(cells, s, d))
            for hm, d in direct[:_DIRECT]:
                out[(s, d)] = hm
            if not direct:
                buffers(s)
        for s in stuck:
            movers = [j for j in filt.blockers(cells, s) if self.pickable(cells, j)]
            if not movers:
                # every blocker is blocked too: the blockers' own pickable blockers
                seen = set()
                for j in filt.blockers(cells, s):
                    for j2 in filt.blockers(cells, j):
                        if j2 != s and j2 not in seen and self.pickable(cells, j2):
                            seen.add(j2)
                            movers.append(j2)
            for j in movers[:_BLOCKERS]:
                relocate(j, s)
        for k, n in need.items():
            own = self.goal[k]
            open_ = [d for d in _bits(own) if cells[d] == _EMPTY]
            ok = [d for d in open_ if self.free(cells, d, k) != 0]
            if len(ok) >= n:
                continue
            for d in open_:
                if d in ok:
                    continue
                movers = [j for j in filt.place_blockers(cells, d, k) if self.pickable(cells, j)]
                for j in movers[:_BLOCKERS]:
                    relocate(j, d)
        return [(s, d, t) for (s, d), t in out.items()]

    # ------------------------------------------------------------------ search
    def search(self, start: TaskState, t0: float, timeout_s: float, max_expanded: int | None,
               name: str = "focused task search") -> TaskPlanResult:
        lay = self.layout
        lb = start.misplaced()
        W = self.weight
        if self._run is None:
            cells0 = start.cells
            h0 = self.evaluate(cells0)[0]
            self._run = ([(W * h0, h0, 0.0, 0, cells0, 0, True)], {cells0: None}, {cells0: 0}, set(), [0])
        open_: list
        parent: dict[bytes, tuple[bytes, tuple[tuple[int, int, int], ...]] | None]
        best_g: dict[bytes, int]
        closed: set[bytes]
        open_, parent, best_g, closed, ties = self._run
        tie = ties[0]
        expanded = 0
        admit = self.admit
        while open_:
            entry = heapq.heappop(open_)
            f, h, _, _, cells, g, evaluated = entry
            if cells in closed or best_g.get(cells, 1 << 30) < g:
                continue
            if not evaluated:
                hr = self.evaluate(cells)[0]
                if hr > h:
                    tie += 1
                    heapq.heappush(open_, (g + W * hr, hr, 0.0, tie, cells, g, True))
                    continue
            ev = self.evaluate(cells)
            if ev[0] >= DEAD:
                closed.add(cells)
                continue
            if not ev[1]:
                steps: list[tuple[int, int, int]] = []
                c = cells
                while parent[c] is not None:
                    p, edge = parent[c]  # type: ignore[misc]
                    steps[:0] = edge
                    c = p
                moves = tuple(TaskMove(chr(k), lay.holes[s], lay.holes[d]) for s, d, k in steps)  # type: ignore[arg-type]
                return TaskPlanResult(TaskStatus.SOLVED, "", moves, len(moves), lb, len(moves) == lb, expanded,
                                      time.monotonic() - t0)
            # the clock at every expansion: on crowded racks one expansion (its macros) takes up to
            # ~0.1 s, so checking every 32 overran a 0.5 s share by 0.5 s (round 14)
            over_time = expanded and time.monotonic() - t0 > timeout_s
            if over_time or (max_expanded is not None and expanded >= max_expanded):
                heapq.heappush(open_, entry)  # not expanded: a later call resumes with it
                ties[0] = tie
                what = f"exceeded {timeout_s:g} s" if over_time else f"expanded {expanded} states"
                return TaskPlanResult(TaskStatus.TIMEOUT, f"{name} {what} ({expanded} states expanded)", (), 0, lb,
                                      False, expanded, time.monotonic() - t0)
            closed.add(cells)
            expanded += 1
            hp = ev[0]
            edges: list[tuple[list[tuple[int, int]], float]] = [([(s, d)], tb) for s, d, tb in self.children(cells, ev)]
            edges += self.macros(cells, ev)
            for seq, tb in edges:
                c = cells
                edge = []
                he = hp
                for s, d in seq:
                    k = c[s]
                    edge.append((s, d, k))
                    was, now = admit[k] >> s & 1, admit[k] >> d & 1
                    he += (1 if was and not now else 0) - (1 if now and not was else 0)
                    c = self._apply(c, s, d)
                gc = g + len(seq)
                if c in closed or best_g.get(c, 1 << 30) <= gc:
                    continue
                best_g[c] = gc
                parent[c] = (cells, tuple(edge))
                known = self.evals.get(c)
                if known is not None:
                    he = known[0]
                tie += 1
                heapq.heappush(open_, (gc + W * he, he, tb, tie, c, gc, known is not None))
        return TaskPlanResult(TaskStatus.INFEASIBLE, f"no sequence of the focused moves {self.filt.description} "
                              f"allow reaches the goal ({expanded} states expanded)", (), 0, lb, False, expanded,
                              time.monotonic() - t0)


class FocusedSearch:
    """The focused search of one state, resumable: every :meth:`run` continues each variant
    (:data:`VARIANTS`) where the previous run stopped it, so budgets given in pieces add up.

    Args:
        state: the present state (with goals); its layout must be ``filt``'s.
        filt: the grasp filter of the state's layout.
        weight_map: recorded failures to avoid.
        name: what the messages call this search.
    """

    def __init__(self, state: TaskState, filt: GraspFilter, *, weight_map: WeightMap | None = None,
                 name: str = "focused task search") -> None:
        self.state = state
        self.name = name
        lb = state.misplaced()
        self._final: TaskPlanResult | None = None
        why = capacity_problem(state)
        if why:
            self._final = TaskPlanResult(TaskStatus.INVALID, why, (), 0, lb, False, 0, 0.0)
            return
        stuck = frozen_misplaced(filt, state)
        if stuck:
            names = ", ".join(str(state.layout.holes[i]) for i in stuck)
            self._final = TaskPlanResult(
                TaskStatus.INFEASIBLE, f"the tubes at {names} can never be picked: every grasp of each is blocked by "
                "tubes of the same cluster, which cannot be picked either", (), 0, lb, False, 0, 0.0)
            return
        memo: dict[tuple, int] = {}
        self._planners = [_Planner(state, filt, weight_map, w, harm, dig, memo) for w, harm, dig in VARIANTS]
        self._done: list[TaskPlanResult | None] = [None] * len(VARIANTS)

    def run(self, timeout_s: float, max_expanded: int | None = None) -> TaskPlanResult:
        """Search on for at most ``timeout_s`` [s] and ``max_expanded`` states, each variant in turn
        with its share (:data:`_SHARES`) of what is left; the result as :func:`plan_focused`'s
        (``expanded`` and ``time_s`` of this run)."""
        t0 = time.monotonic()
        lb = self.state.misplaced()
        if self._final is not None:
            return replace(self._final, time_s=time.monotonic() - t0)
        if not (timeout_s > 0):
            return TaskPlanResult(TaskStatus.INVALID, f"timeout {timeout_s!r} s must be positive", (), 0, lb, False, 0,
                                  time.monotonic() - t0)
        expanded = 0
        for v, (planner, share) in enumerate(zip(self._planners, _SHARES)):
            if self._done[v] is not None:
                continue  # this variant exhausted its focused moves in an earlier run
            left = timeout_s - (time.monotonic() - t0)
            if left <= 0:
                break
            budget = None if max_expanded is None else max(1, int((max_expanded - expanded) * share))
            res = planner.search(self.state, time.monotonic(), left * share, budget, self.name)
            expanded += res.expanded
            if res.status is TaskStatus.SOLVED:
                self._final = res
                return replace(res, expanded=expanded, time_s=time.monotonic() - t0)
            if res.status is TaskStatus.INFEASIBLE:
                self._done[v] = res
        if all(d is not None for d in self._done):
            return replace(self._done[-1], expanded=expanded, time_s=time.monotonic() - t0)  # type: ignore[arg-type]
        return TaskPlanResult(TaskStatus.TIMEOUT, f"{self.name} exceeded {timeout_s:g} s ({expanded} states expanded, "
                              f"{len(VARIANTS)} variants)", (), 0, lb, False, expanded, time.monotonic() - t0)


def plan_focused(
    state: TaskState,
    filt: GraspFilter,
    *,
    weight_map: WeightMap | None = None,
    timeout_s: float = 5.0,
    max_expanded: int | None = None,
    name: str = "focused task search",
) -> TaskPlanResult:
    """Plan the moves that arrange ``state`` under the grasp filter ``filt`` (see the module text):
    one :meth:`FocusedSearch.run`.

    Args:
        state: the present state (with goals); its layout must be ``filt``'s.
        filt: the grasp filter of the state's layout.
        weight_map: recorded failures to avoid.
        timeout_s: wall-clock budget [s].
        max_expanded: budget in expanded states (None: unlimited).
        name: what the messages call this search.

    Returns:
        The result, as :func:`task.plan_task`'s: ``solved`` with moves, ``invalid`` for an
        over-capacity problem, ``timeout``; ``infeasible`` with "can never be picked" is a proof
        (a frozen cluster holds a misplaced tube), otherwise it means no plan exists over the
        focused moves (not a proof that none exists at all).
    """
    t0 = time.monotonic()
    res = FocusedSearch(state, filt, weight_map=weight_map, name=name).run(timeout_s, max_expanded)
    return replace(res, time_s=time.monotonic() - t0)


def frozen_misplaced(filt: GraspFilter, state: TaskState) -> list[int]:
    """Padded indices of the frozen tubes (:func:`.grasp_filter.frozen_tubes`) of ``state`` if any of
    them is misplaced (the goal is then unreachable), else an empty list."""
    frozen = frozen_tubes(filt, state.cells)
    admit = state.layout.admit
    if any(not admit[state.cells[i]] >> i & 1 for i in frozen):
        return frozen
    return []
