"""Plans of at most T moves by Boolean satisfiability (SAT), solved with CaDiCaL (PySAT).

"Is there a plan of at most T moves?" is encoded as a propositional formula over T steps,
in the style of planning as satisfiability:

- state ``t`` (0..T): ``ty[t][h][k]`` (hole ``h`` holds a tube of type ``k``) and
  ``occ[t][h]`` (it holds a tube), at most one type per hole;
- step ``t`` (0..T-1): ``src[t][h]`` / ``dst[t][h]`` (exactly one each, or the step is a
  ``noop``), ``mt[t][k]`` the moved tube's type; a source is full before and empty after,
  a destination empty before and full after with the moved type; every other hole keeps
  what it holds (frame axioms); noops only at the end, so T is an upper bound;
- the simple filters: a source needs one of its six patterns entirely empty in state ``t``;
  a destination needs one entirely empty in state ``t+1``, which around the destination is
  the state with the picked tube already out (the destination is not in its own patterns);
- the goal in state T: no tube where its goal does not admit it.

Redundant constraints that keep proofs short, each implied by every shortest plan:

- a tube is never moved twice in a row (``a->b, b->c`` is the shorter ``a->c``, whose pick
  and place see the same holes);
- every tube standing where its goal does not admit it leaves its hole at some step;
- cost accounting: a move changes the misplaced count by -1 (a *fix*), 0 or +1 (a
  *break*), so over a plan ``(moves that are not fixes) + (breaks) <= T - lower_bound``;
  this is a cardinality constraint (a totalizer), and the horizon is chosen per call by
  assumptions, so one solver answers T, T+1, ... and keeps what it learnt.

With a :class:`HoldGoal` instead (``SatPlanner(start, T, goal=...)``) the last state must have
given holes holding given types -- every hole of ``keep`` and at least one of ``any_of`` --,
the holes of ``empty`` empty and, with ``admitted``, nothing elsewhere that its goal does not
admit; the two goal-specific constraints above are left out (a sub-goal of a longer plan:
one more hole of a final state filled while the ones filled before stay filled, :mod:`.build`;
a state from which the rest of a plan still works, :mod:`.polish`).

An unsatisfiable formula proves that no plan of at most T moves exists; a model is decoded
into a plan that the caller replays against the filters. Records of the weight map and
grasp filters other than the simple filters are not encoded: the task planner uses this
module only without them.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Mapping

from pysat.card import CardEnc, EncType, ITotalizer
from pysat.solvers import Solver

from tube_common.errors import TubeError
from tube_planner_daemon.task.state import TaskState, _bits, pattern_masks

__all__ = ["BoundedAnswer", "HoldGoal", "SatPlanner"]

_EMPTY_B = ord(".")
_CONFLICT_CHUNK = 2000  #: conflicts per solver call between two looks at the clock


@dataclass(frozen=True)
class BoundedAnswer:
    """What one question "a plan of at most ``moves`` moves?" found.

    Attributes:
        pairs: a plan as (source, destination) padded indices, or None.
        exhausted: True if proved that no plan of at most ``moves`` moves exists.
        conflicts: solver conflicts spent on the question.
    """

    pairs: tuple[tuple[int, int], ...] | None
    exhausted: bool
    conflicts: int


@dataclass(frozen=True)
class HoldGoal:
    """A goal of held holes, instead of the problem's goal: in the last state every hole of
    ``keep`` holds its type, every hole of ``empty`` is empty, at least one ``(hole, type)`` of
    ``any_of`` holds (none: no such condition), and, with ``admitted``, every other hole holds
    nothing its goal does not admit. Holes are padded indices, types bytes (``ord("1")``)."""

    keep: Mapping[int, int]
    any_of: tuple[tuple[int, int], ...] = ()
    empty: frozenset[int] = frozenset()
    admitted: bool = False


class SatPlanner:
    """One SAT encoding of a start state up to ``horizon`` moves; answers any smaller bound.

    Not thread-safe. Call :meth:`close` (or use it as a context manager) to free the solver.
    """

    def __init__(self, start: TaskState, horizon: int, goal: HoldGoal | None = None) -> None:
        if horizon < 1:
            raise TubeError(f"SAT planner: horizon {horizon} must be at least 1")
        lay = start.layout
        self.horizon = horizon
        self.lower = start.misplaced() if goal is None else 0
        self._holes = [i for i, hole in enumerate(lay.holes) if hole is not None]
        self._admit = lay.admit
        index = {i: n for n, i in enumerate(self._holes)}
        n_holes = len(self._holes)
        self._types = sorted({b for b in start.cells if b != _EMPTY_B})
        n_types = len(self._types)
        self._n_vars = 0
        clauses: list[list[int]] = []
        add = clauses.append

        def new() -> int:
            self._n_vars += 1
            return self._n_vars

        def block(rows: int, cols: int) -> list[list[int]]:
            return [[new() for _ in range(cols)] for _ in range(rows)]

        steps = horizon
        ty = [block(n_holes, n_types) for _ in range(steps + 1)]
        occ = block(steps + 1, n_holes)
        src = block(steps, n_holes)
        dst = block(steps, n_holes)
        mt = block(steps, n_types)
        noop = [new() for _ in range(steps)]
        self._src, self._dst, self._noop = src, dst, noop

        def at_most_one(lits: list[int]) -> None:
            enc = CardEnc.atmost(lits, 1, top_id=self._n_vars, encoding=EncType.seqcounter)
            self._n_vars = max(self._n_vars, enc.nv)
            clauses.extend(enc.clauses)

        # states: occupied iff some type, at most one type per hole
        for t in range(steps + 1):
            for h in range(n_holes):
                add([-occ[t][h], *ty[t][h]])
                for k in range(n_types):
                    add([-ty[t][h][k], occ[t][h]])
                for a, b in itertools.combinations(ty[t][h], 2):
                    add([-a, -b])
        # "pattern p around hole h is entirely empty in state t" (off-rack holes count as empty)
        patterns = [[[index[j] for j in _bits(m)] for m in pattern_masks(lay, i)] for i in self._holes]
        always_open = [any(not js for js in pats) for pats in patterns]
        open_lits: list[list[list[int]]] = []
        for t in range(steps + 1):
            row = []
            for h in range(n_holes):
                lits = []
                if not always_open[h]:
                    for js in patterns[h]:
                        v = new()
                        lits.append(v)
                        for j in js:
                            add([-v, -occ[t][j]])
                row.append(lits)
            open_lits.append(row)
        # steps
        for t in range(steps):
            for group in (src[t], dst[t]):
                add([*group, noop[t]])
                at_most_one([*group, noop[t]])
            add([*mt[t], noop[t]])
            at_most_one(mt[t])
            if t + 1 < steps:
                add([-noop[t], noop[t + 1]])
            for h in range(n_holes):
                s, d = src[t][h], dst[t][h]
                add([-s, occ[t][h]])
                add([-s, -occ[t + 1][h]])
                add([-d, -occ[t][h]])
                add([-d, occ[t + 1][h]])
                for k in range(n_types):
                    add([-s, -ty[t][h][k], mt[t][k]])
                    add([-d, -mt[t][k], ty[t + 1][h][k]])
                    add([s, d, -ty[t][h][k], ty[t + 1][h][k]])
                    add([s, d, ty[t][h][k], -ty[t + 1][h][k]])
                if not always_open[h]:
                    add([-s, *open_lits[t][h]])
                    add([-d, *open_lits[t + 1][h]])
                if t + 1 < steps:
                    add([-d, -src[t + 1][h]])  # never the same tube twice in a row
        # start state
        admit = lay.admit
        for h, i in enumerate(self._holes):
            b = start.cells[i]
            if b == _EMPTY_B:
                add([-occ[0][h]])
            for k, tb in enumerate(self._types):
                add([ty[0][h][k]] if b == tb else [-ty[0][h][k]])
            if goal is None and b != _EMPTY_B and not admit[b] >> i & 1:
                add([src[t][h] for t in range(steps)])  # a misplaced tube must leave
        self._total: ITotalizer | None = None
        if goal is not None:
            self._hold(goal, index, ty[steps], add)
            self._solver = Solver(name="cadical195", bootstrap_with=clauses)
            return
        # goal
        for h, i in enumerate(self._holes):
            for k, tb in enumerate(self._types):
                if not admit[tb] >> i & 1:
                    add([-ty[steps][h][k]])
        # cost accounting: per step, does the source / destination admit the moved type?
        waste: list[int] = []
        for t in range(steps):
            src_ok, dst_ok = new(), new()
            for h, i in enumerate(self._holes):
                for k, tb in enumerate(self._types):
                    ok = admit[tb] >> i & 1
                    add([-src[t][h], -mt[t][k], src_ok if ok else -src_ok])
                    add([-dst[t][h], -mt[t][k], dst_ok if ok else -dst_ok])
            not_fix, brk = new(), new()
            add([noop[t], -src_ok, not_fix])
            add([noop[t], dst_ok, not_fix])
            add([noop[t], -src_ok, dst_ok, brk])
            waste += [not_fix, brk]
        slack_max = steps - self.lower
        self._solver = Solver(name="cadical195", bootstrap_with=clauses)
        if slack_max < 0:
            self._solver.add_clause([])  # fewer steps than misplaced tubes: no plan
        else:
            # rhs[j] is forced true once more than j waste literals are; -rhs[slack] caps them
            self._total = ITotalizer(lits=waste, ubound=slack_max + 1, top_id=self._n_vars)
            self._n_vars = self._total.top_id
            for c in self._total.cnf.clauses:
                self._solver.add_clause(c)

    def _hold(self, goal: HoldGoal, index: dict[int, int], last: list[list[int]], add) -> None:  # type: ignore[no-untyped-def]
        """Clauses of a :class:`HoldGoal` over the last state ``last`` (hole -> type literals);
        a hole off the racks raises TubeError, a type no tube has makes its condition false."""

        def row(i: int) -> list[int]:
            if i not in index:
                raise TubeError(f"SAT planner: goal hole {i} is not a hole of the racks")
            return last[index[i]]

        def lit(i: int, tb: int) -> int | None:
            return row(i)[self._types.index(tb)] if tb in self._types else None

        for i, tb in goal.keep.items():
            v = lit(i, tb)
            add([v] if v is not None else [])
        for i in goal.empty:
            for v in row(i):
                add([-v])
        if goal.admitted:
            for i in self._holes:
                if i not in goal.keep and i not in goal.empty:
                    for v, tb in zip(row(i), self._types):
                        if not self._admit[tb] >> i & 1:
                            add([-v])
        if goal.any_of:
            add([v for v in (lit(i, tb) for i, tb in goal.any_of) if v is not None])

    def close(self) -> None:
        """Free the solver."""
        if self._solver is not None:
            self._solver.delete()
            self._solver = None  # type: ignore[assignment]
        if self._total is not None:
            self._total.delete()
            self._total = None

    def __enter__(self) -> SatPlanner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def plan_within(self, moves: int, *, deadline: float, max_conflicts: int | None = None) -> BoundedAnswer:
        """Is there a plan of at most ``moves`` (<= horizon) moves? Stops at ``deadline``
        (time.monotonic) or after ``max_conflicts`` conflicts with an answer that found nothing
        and proved nothing."""
        if not 0 <= moves <= self.horizon:
            raise TubeError(f"SAT planner: {moves} moves is outside 0..{self.horizon}")
        if self._solver is None:
            raise TubeError("SAT planner: used after close()")
        slack = moves - self.lower
        if slack < 0:
            return BoundedAnswer(None, True, 0)
        assumptions = [self._noop[moves]] if moves < self.horizon else []
        if self._total is not None:  # slack <= horizon - lower < len(rhs)
            assumptions.append(-self._total.rhs[slack])
        spent = 0
        before = self._conflicts()
        while True:
            chunk = _CONFLICT_CHUNK if max_conflicts is None else min(_CONFLICT_CHUNK, max_conflicts - spent)
            if chunk <= 0 or time.monotonic() > deadline:
                return BoundedAnswer(None, False, spent)
            self._solver.conf_budget(chunk)
            verdict = self._solver.solve_limited(assumptions=assumptions)
            spent = self._conflicts() - before
            if verdict is True:
                return BoundedAnswer(self._decode(self._solver.get_model()), False, spent)
            if verdict is False:
                return BoundedAnswer(None, True, spent)

    def _conflicts(self) -> int:
        return int(self._solver.accum_stats().get("conflicts", 0))

    def _decode(self, model: list[int]) -> tuple[tuple[int, int], ...]:
        true = {lit for lit in model if lit > 0}
        pairs = []
        for t in range(self.horizon):
            if self._noop[t] in true:
                break
            s = next(h for h, v in enumerate(self._src[t]) if v in true)
            d = next(h for h, v in enumerate(self._dst[t]) if v in true)
            pairs.append((self._holes[s], self._holes[d]))
        return tuple(pairs)
