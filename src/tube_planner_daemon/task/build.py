"""Building a final state hole by hole: plans for crowded racks that hill-climbing cannot finish.

At 40 tubes in 50 holes the climbs of :mod:`.search` fill goal regions greedily and end walled
in: the last holes of a full region can only be filled in an order whose patterns are still
open, and the empty holes have been used up elsewhere (``docs/task_planner.md``, rounds 7-9).
This module chooses the end first and fills it in an order known to work:

1. :func:`final_occupancy`: which holes end full, and with which type. Per type, the holes
   admitting only it -- all of them if the type fills its region, else as many as it has
   tubes, leaving empty the holes with the most neighbours of other regions (they open
   patterns there; seeded noise varies the choice); types beyond their region take ``*``
   holes.
2. :func:`build_order`: the reverse of a peel of that occupancy (tubes removed one after
   another, each pickable when removed) that always removes the accessible tube furthest
   along a *sweep* (``down``: highest row first, so the top rows are built first). Peeling
   is monotone (removing a tube only opens patterns), so a greedy peel finds an order
   whenever one exists; an occupancy that does not peel can never be filled.
3. :func:`build_attempt`: holes are *locked* one after another. Of the next ``window`` holes
   of the order whose locking keeps the rest buildable (the rest of the final occupancy still
   reverse-peels with the locked holes fixed, :func:`.fill.unfillable_mask`), one that holds
   its type already is locked at once, unless that walls in a tube that is not locked (the
   present occupancy must peel with the locked holes fixed); otherwise SAT
   (:class:`.sat.HoldGoal`) finds moves after which every locked hole holds its type again
   and one of the window's holes holds its own: the fewest within 6 moves, else any plan within
   14 (asked at once: a refutation of each bound up to 14 could take the attempt's whole time,
   round 13), within :data:`_QUERY_S`; the caller removes detours from the whole plan.
   Attempts with odd seeds ask the compiled beam first (:func:`.beam.hold_plan`, round 17: the
   same goal, several times faster where it finds a sub-plan, and other sub-plans than SAT's, so
   that the attempts differ more).
   An attempt that stops before its time is up with at most :data:`_ENDGAME_LEFT` tubes
   misplaced asks SAT for the whole rest (the problem's own goal) within :data:`_ENDGAME_MOVES`
   moves.
4. :func:`plan_by_building`: attempts over the four sweeps, then the next seed, each within
   its own time, until one reaches the goal, the deadline passes or a number of attempts failed;
   optionally several at once in worker processes (round 14: on 2 cores the 40-tube benchmark
   racks 4, 5 and 10 are built 1-3 s sooner), and optionally from other states as well
   (*origins*: moves from the start, e.g. to the compiled beam's nearest states; round 15: two of
   every three attempts, and the plan begins with the origin's moves).

It is incomplete (a failed attempt proves nothing) and its plans are long (on the 40-tube
benchmark racks 4-6x the misplaced count before the caller removes detours), so the fast
mode runs it only on crowded racks once every hill-climb got stuck, and only without
weight-map records (the SAT encoding does not hold them).
"""

from __future__ import annotations

import os
import pathlib
import pickle
import random
import selectors
import time
from typing import Callable, Sequence

from tube_planner_daemon.task.fill import unfillable_mask
from tube_planner_daemon.task.state import (RackLayout, TaskState, _bits, accessible_mask, occupancy_and_right,
                                            replay_cells)

__all__ = ["NO_FINAL", "SWEEPS", "BuildPool", "build_attempt", "build_order", "final_occupancy", "final_with_order",
           "plan_by_building", "sweep_key"]

_EMPTY_B = ord(".")
SWEEPS = ("down", "up", "right", "left")  #: build directions, in the order attempts take them
_WINDOW = 5  #: lock candidates: the next this many holes of the build order that keep the rest buildable
_HORIZONS = (6, 14)  #: SAT sub-goals: horizons tried in turn; within the first the fewest moves, ...
_QUERY_S = 1.5  #: ... within the larger ones any plan (round 13), all within this many seconds per sub-goal
_HOLD_WIDTH = 1000  #: sub-goals of attempts with odd seeds: the compiled beam of this width first (beam.hold_plan) ...
_HOLD_ACCEPT = 6  #: ... whose sub-plans of at most this many moves are taken at once (else SAT within the first horizon; round 17)
_MAX_MOVES = 400  #: an attempt stops beyond this many moves
_ENDGAME_LEFT = 6  #: an attempt stopped with at most this many tubes misplaced asks SAT for the rest ...
_ENDGAME_MOVES = 12  #: ... within this many moves
_ENDGAME_S = 1.0  #: ... and this many seconds (at most)
_WORKER_ARGS = ("-m", "tube_planner_daemon.task.build")  #: how a worker process (_Worker) is started

Pairs = list[tuple[int, int]]


def final_occupancy(lay: RackLayout, cells: bytes, rng: random.Random) -> tuple[int, dict[int, int]]:
    """``(bitboard of the holes that end full, type byte per such hole)`` for the tubes of
    ``cells`` (step 1 of the module docstring)."""
    counts: dict[int, int] = {}
    for b in cells:
        if b != _EMPTY_B:
            counts[b] = counts.get(b, 0) + 1
    star = lay.real_mask
    for t in counts:
        star &= lay.admit[t]
    s = lay.stride
    ftype: dict[int, int] = {}
    overflow: list[int] = []
    for t, n in sorted(counts.items()):
        only = lay.admit[t] & ~star & lay.real_mask

        def foreign(h: int, only: int = only) -> float:
            near = sum(1 for dr in (-1, 0, 1) for dc in (-1, 0, 1)
                       if (dr or dc) and lay.holes[h + dr * s + dc] is not None and not only >> (h + dr * s + dc) & 1)
            return near + 3 * rng.random()

        holes = sorted(_bits(only), key=foreign)  # the holes next to other regions stay empty first
        for h in holes[:n]:
            ftype[h] = t
        overflow += [t] * max(0, n - len(holes))
    stars = list(_bits(star))
    rng.shuffle(stars)
    for t, h in zip(overflow, stars):
        ftype[h] = t
    return sum(1 << h for h in ftype), ftype


def sweep_key(lay: RackLayout, sweep: str) -> Callable[[int], tuple[int, int]]:
    """Sort key of padded holes along a sweep (one of :data:`SWEEPS`); the build order peels the
    largest first, so the holes it builds first are those of the smallest key."""
    if sweep not in SWEEPS:
        raise ValueError(f"unknown sweep {sweep!r}; one of {', '.join(SWEEPS)}")
    stride = lay.stride
    if sweep == "down":
        return lambda h: divmod(h, stride)
    if sweep == "up":
        return lambda h: (-(h // stride), h % stride)
    if sweep == "right":
        return lambda h: (h % stride, h // stride)
    return lambda h: (-(h % stride), h // stride)


def build_order(lay: RackLayout, final: int, key: Callable[[int], tuple[int, int]]) -> list[int] | None:
    """The holes of ``final`` in an order in which they can be filled one after another (each
    open when the holes after it are still empty): the reverse of the peel that removes the
    accessible tube of the largest ``key`` first. None if ``final`` does not peel."""
    occ, peel = final, []
    while occ:
        acc = accessible_mask(lay, occ) & occ
        if not acc:
            return None
        h = max(_bits(acc), key=key)
        peel.append(h)
        occ &= ~(1 << h)
    return peel[::-1]


NO_FINAL = "no final occupancy can be filled in any order"  #: outcome when :func:`final_with_order` finds none


def final_with_order(start: TaskState, seed: int, sweep: str,
                     tries: int = 50) -> tuple[int, dict[int, int], list[int]] | None:
    """``(final occupancy, type per final hole, build order)`` for ``start``: the first of
    ``tries`` final occupancies (:func:`final_occupancy`, seeded) that has a build order along
    ``sweep`` (:func:`build_order`); None if none has."""
    lay = start.layout
    rng = random.Random(seed)
    for _ in range(tries):
        final, ftype = final_occupancy(lay, start.cells, rng)
        order = build_order(lay, final, sweep_key(lay, sweep))
        if order is not None:
            return final, ftype, order
    return None


def build_attempt(start: TaskState, seed: int, sweep: str, *, deadline: float, window: int = _WINDOW,
                  horizons: tuple[int, ...] = _HORIZONS, fewest_within: int | None = None,
                  query_s: float = _QUERY_S, hold_width: int | None = None,
                  query_conflicts: int | None = None) -> tuple[Pairs, str]:
    """One attempt (steps 1-3 of the module docstring): ``(moves as padded (src, dst), outcome)``;
    the outcome is ``"solved"`` when the moves reach the goal, else why the attempt stopped.
    Sub-goals: the fewest moves within every horizon up to ``fewest_within`` (default: the first
    horizon), any plan within each larger one, at most ``query_s`` per sub-goal; round 12's
    search is ``horizons=(6, 9, 12, 14), fewest_within=14, query_s=inf``. With ``hold_width``
    (None: :data:`_HOLD_WIDTH` on odd seeds, else 0; only on one rack of at most 64 holes) the
    compiled beam of that width looks first (:func:`.beam.hold_plan`, up to the last horizon); its
    sub-plan is taken if it has at most :data:`_HOLD_ACCEPT` moves, or if SAT finds none within
    the first horizon (round 17). With ``query_conflicts`` each sub-goal's SAT questions get that
    many solver conflicts in all instead of ``query_s`` (only ``deadline`` bounds them in time), so
    that the attempt does not depend on the machine's speed or load while its deadline holds."""
    from tube_planner_daemon.task.beam import beam_supported, hold_plan
    from tube_planner_daemon.task.sat import HoldGoal, SatPlanner  # pysat is loaded only when needed

    lay = start.layout
    if hold_width is None:
        hold_width = _HOLD_WIDTH if seed % 2 == 1 else 0
    if not beam_supported(start):
        hold_width = 0
    fewest = horizons[0] if fewest_within is None else fewest_within
    chosen = final_with_order(start, seed, sweep)
    if chosen is None:
        return [], NO_FINAL
    final, ftype, order = chosen
    cells = bytearray(start.cells)
    locked: dict[int, int] = {}
    lmask = 0
    pairs: Pairs = []
    walled: set[int] = set()  # hold their type but would wall a tube in; forgotten at the next lock
    while True:
        occ, right = occupancy_and_right(lay, bytes(cells))
        left = (occ & ~right).bit_count()
        if not left:
            return pairs, "solved"
        if time.monotonic() > deadline:
            return pairs, f"out of time, {left} misplaced, {len(locked)} locked"
        if len(pairs) > _MAX_MOVES:
            return pairs, f"over {_MAX_MOVES} moves, {left} misplaced, {len(locked)} locked"
        candidates = []
        for h in order:
            hb = 1 << h
            if not lmask & hb and unfillable_mask(lay, lmask | hb, final & ~(lmask | hb)) == 0:
                candidates.append(h)
                if len(candidates) >= window:
                    break
        for h in candidates:
            if cells[h] == ftype[h] and h not in walled:
                hb = 1 << h
                if unfillable_mask(lay, lmask | hb, occ & ~(lmask | hb)) == 0:
                    locked[h] = ftype[h]
                    lmask |= hb
                    walled.clear()
                    break
                walled.add(h)
        else:
            want = tuple((h, ftype[h]) for h in candidates if h not in walled)
            if not want:
                why = f"every candidate hole walls a tube in, {left} misplaced, {len(locked)} locked"
                return _endgame(start, cells, pairs, why, deadline)
            found = None
            low = 1
            undecided = False
            query_end = deadline if query_conflicts is not None else min(deadline, time.monotonic() + query_s)
            conflicts_left = query_conflicts
            if hold_width:
                # the compiled beam first (round 17): 5-30 ms where SAT takes 40-130 ms on a 40-tube rack
                found = hold_plan(TaskState(lay, bytes(cells)), locked, want, width=hold_width,
                                  max_depth=horizons[-1], timeout_s=max(0.0, query_end - time.monotonic()),
                                  seed=seed)
            spare = None
            if found is not None and len(found) > _HOLD_ACCEPT:
                spare, found = found, None  # SAT may find fewer moves within the first horizon
            for horizon in (horizons if spare is None else horizons[:1]) if found is None else ():
                # up to ``fewest`` every smaller bound refuted first (the fewest moves); beyond it
                # any plan within the horizon, which is often found long before a refutation
                bounds = range(low, horizon + 1) if horizon <= fewest else (horizon,)
                with SatPlanner(TaskState(lay, bytes(cells)), horizon, goal=HoldGoal(dict(locked), want)) as sat:
                    for moves in bounds:
                        answer = sat.plan_within(moves, deadline=query_end, max_conflicts=conflicts_left)
                        if conflicts_left is not None:
                            conflicts_left = max(0, conflicts_left - answer.conflicts)
                        if not answer.exhausted:
                            found = answer.pairs
                            undecided = found is None
                            break
                low = horizon + 1
                if found is not None or undecided:
                    break
            if found is None and spare is not None:
                found = spare
            if found is None:
                if time.monotonic() > deadline:
                    return pairs, f"out of time, {left} misplaced, {len(locked)} locked"
                if undecided:
                    within = f"{query_s:g} s" if query_conflicts is None else f"{query_conflicts} conflicts"
                    why = f"a sub-goal undecided within {within}, {left} misplaced, {len(locked)} locked"
                else:
                    why = f"no sub-plan within {horizons[-1]} moves, {left} misplaced, {len(locked)} locked"
                return _endgame(start, cells, pairs, why, deadline)
            for s, d in found:
                cells[d], cells[s] = cells[s], _EMPTY_B
            pairs += found


def _endgame(start: TaskState, cells: bytearray, pairs: Pairs, why: str, deadline: float) -> tuple[Pairs, str]:
    """Where an attempt stopped, before its time was up, with at most :data:`_ENDGAME_LEFT` tubes
    misplaced: the whole rest by SAT (the problem's own goal), within :data:`_ENDGAME_MOVES` moves."""
    from tube_planner_daemon.task.sat import SatPlanner

    if time.monotonic() > deadline:
        return pairs, why
    here = TaskState(start.layout, bytes(cells))
    if not 0 < here.misplaced() <= _ENDGAME_LEFT:
        return pairs, why
    with SatPlanner(here, _ENDGAME_MOVES) as sat:
        answer = sat.plan_within(_ENDGAME_MOVES, deadline=min(deadline, time.monotonic() + _ENDGAME_S))
    if answer.pairs is None:
        return pairs, f"{why}; the rest within {_ENDGAME_MOVES} moves by SAT: {'no' if answer.exhausted else 'undecided'}"
    return pairs + list(answer.pairs), "solved"


def plan_by_building(start: TaskState, *, deadline: float, attempt_s: float, max_attempts: int | None = None,
                     log: Callable[[int, str, int, Pairs, str, float], None] | None = None,
                     workers: int = 1, origins: Sequence[Pairs] = (), **attempt_kw) -> Pairs | None:
    """Attempts (:func:`build_attempt`, with ``attempt_kw``) over :data:`SWEEPS` in turn, then
    the next seed, each within ``attempt_s``, until one reaches the goal (its moves), ``deadline``
    passes or ``max_attempts`` failed (None). ``log(k, sweep, seed, moves, outcome, seconds)`` is
    called after each attempt, in the order the attempts end.

    ``workers`` > 1 (round 14): that many attempts at once, each in a worker process of its own
    (:class:`BuildPool`, started for this call and stopped before it returns), so that with as
    many free cores the attempts take about ``1 / workers`` of the time; the first attempt to reach
    the goal wins and the others are stopped. A worker that cannot start or dies is dropped, and
    the attempts go on in this process.

    ``origins`` (round 15): moves from ``start`` (legal, not checked here) to other states to build
    from. Two of every three attempts (the first two, the fourth and fifth, ...) are from them, one
    origin after another (each origin's attempts take the sweeps and seeds as the start's do), the
    others from ``start``; an attempt from an origin that reaches the goal returns the origin's
    moves followed by its own. (From one of the compiled beam's nearest states an attempt that
    succeeds takes about 0.5 s; on the 40-tube benchmark rack 2, 8 such states, the four sweeps
    each: 8 of 32 attempts built, 5 of the 8 states by some sweep.)"""
    jobs = _Jobs(start, origins)
    if workers > 1:
        pool = BuildPool(start, deadline=deadline, attempt_s=attempt_s, max_attempts=max_attempts, log=log,
                         workers=workers, jobs=jobs, **attempt_kw)
        try:
            pool.run()
        finally:
            pool.close()
        if pool.plan is not None or pool.resume_at is None:
            return pool.plan
        return _in_process(jobs, pool.resume_at, deadline=deadline, attempt_s=attempt_s, max_attempts=max_attempts,
                           log=log, attempt_kw=attempt_kw)
    return _in_process(jobs, 0, deadline=deadline, attempt_s=attempt_s, max_attempts=max_attempts, log=log,
                       attempt_kw=attempt_kw)


def _in_process(jobs: _Jobs, k: int, *, deadline: float, attempt_s: float, max_attempts: int | None,
                log: Callable[[int, str, int, Pairs, str, float], None] | None,
                attempt_kw: dict) -> Pairs | None:  # type: ignore[type-arg]
    """Attempts ``k``, ``k + 1``, ... of ``jobs`` one after another in this process."""
    while time.monotonic() < deadline and (max_attempts is None or k < max_attempts):
        base, sweep, seed = jobs.spec(k)
        t = time.monotonic()
        pairs, outcome = build_attempt(base, seed, sweep, deadline=min(deadline, t + attempt_s), **attempt_kw)
        if log is not None:
            log(k, sweep, seed, pairs, outcome, time.monotonic() - t)
        if outcome == "solved":
            return jobs.plan(k, pairs)
        k += 1
    return None


class _Jobs:
    """The attempts of :func:`plan_by_building`: attempt ``k`` as ``(state to build from, sweep,
    seed)``, decided when it is first asked for (origins may be added meanwhile), and the whole
    plan of a solved attempt."""

    def __init__(self, start: TaskState, origins: Sequence[Pairs] = ()) -> None:
        self.start = start
        self.prefixes: list[Pairs] = []
        self.bases: list[TaskState] = []
        self._specs: list[tuple[int, int]] = []  # per attempt: (origin, or -1 for the start; its own number)
        self._own: dict[int, int] = {}  # attempts made so far per origin (-1: the start)
        self._from_origins = 0
        self._since = 0  # the first attempt decided after the first origin came
        self._share = (2, 3)  # of the attempts from then on, this share from the origins
        self.add_origins(origins)

    def add_origins(self, origins: Sequence[Pairs], share: tuple[int, int] = (2, 3)) -> None:
        """More states to build from, as moves from the start; of the attempts not yet asked for,
        ``share`` (a fraction) take them in turn, the first of them at once (the share is the
        first call's)."""
        if origins and not self.bases:
            self._since = len(self._specs)
            self._share = share
        for moves in origins:
            self.prefixes.append(list(moves))
            self.bases.append(TaskState(self.start.layout, replay_cells(self.start, moves)[-1]))

    def spec(self, k: int) -> tuple[TaskState, str, int]:
        while len(self._specs) <= k:
            n = len(self._specs)
            origin = -1
            num, den = self._share
            if self.bases and den * self._from_origins < num * (n - self._since + 1):
                origin = self._from_origins % len(self.bases)
                self._from_origins += 1
            own = self._own.get(origin, 0)
            self._own[origin] = own + 1
            self._specs.append((origin, own))
        origin, own = self._specs[k]
        return (self.start if origin < 0 else self.bases[origin]), SWEEPS[own % len(SWEEPS)], own // len(SWEEPS)

    def plan(self, k: int, pairs: Pairs) -> Pairs:
        """The whole plan from the start of attempt ``k``'s moves ``pairs``."""
        origin = self._specs[k][0]
        return pairs if origin < 0 else self.prefixes[origin] + pairs


class _Worker:
    """A process that runs attempts for :func:`plan_by_building` (``python -m`` this module): jobs
    and results are pickled over its stdin and stdout; ``time.monotonic`` is the machine's clock,
    the same in every process, so a job's deadline holds there. Stopped by :meth:`stop`."""

    def __init__(self) -> None:
        import subprocess
        import sys

        import tube_planner_daemon

        src = str(pathlib.Path(tube_planner_daemon.__file__).resolve().parents[1])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
        self.proc = subprocess.Popen([sys.executable, *_WORKER_ARGS], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.job: tuple[int, str, int] | None = None  # (k, sweep, seed) running

    def send(self, start: TaskState, k: int, seed: int, sweep: str, until: float, attempt_kw: dict) -> None:  # type: ignore[type-arg]
        assert self.proc.stdin is not None
        pickle.dump((start, seed, sweep, until, attempt_kw), self.proc.stdin)
        self.proc.stdin.flush()
        self.job = (k, sweep, seed)

    def receive(self) -> tuple[Pairs, str, float]:
        assert self.proc.stdout is not None
        self.job = None
        return pickle.load(self.proc.stdout)  # type: ignore[no-any-return]

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait()
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()


class BuildPool:
    """:func:`plan_by_building`'s attempts in worker processes (:class:`_Worker`), driven from this
    process without blocking it (round 15): :meth:`poll` takes in what the workers finished and
    hands them the next attempts, so the fast mode can start the attempts from the start while
    it runs the beam search, add the beam's nearest states as origins (:meth:`add_origins`), and
    wait for the rest later (:meth:`run`). :meth:`close` stops every worker: callers use
    ``try``/``finally``.

    After :meth:`run` (or once :attr:`finished`): :attr:`plan` is the first plan found, or None;
    :attr:`resume_at` is None, or the first attempt not ended when every worker failed (the caller
    goes on from there in its own process). The attempt of a worker that fails goes to another."""

    def __init__(self, start: TaskState, *, deadline: float, attempt_s: float, max_attempts: int | None = None,
                 log: Callable[[int, str, int, Pairs, str, float], None] | None = None, workers: int = 1,
                 jobs: _Jobs | None = None, **attempt_kw) -> None:
        self.jobs = jobs if jobs is not None else _Jobs(start)
        self.deadline, self.attempt_s, self.max_attempts = deadline, attempt_s, max_attempts
        self.log, self.attempt_kw = log, attempt_kw
        self.plan: Pairs | None = None
        self.resume_at: int | None = None
        self.finished = False
        self._launched = 0  # attempts 0 .. launched - 1 were handed to a worker ...
        self._retry: list[int] = []  # ... and these of them again, their worker having failed
        self._pool: list[_Worker] = []
        self._sel = selectors.DefaultSelector()
        self.grow(workers)

    def add_origins(self, origins: Sequence[Pairs], share: tuple[int, int] = (2, 3)) -> None:
        """Origins for the attempts not yet handed out (see :func:`plan_by_building` and
        ``_Jobs.add_origins``)."""
        self.jobs.add_origins(origins, share)

    def grow(self, workers: int) -> None:
        """Start workers until there are ``workers``, each with an attempt."""
        while not self.finished and len(self._pool) < workers and self._more():
            try:
                w = _Worker()
            except OSError:
                break
            self._pool.append(w)
            self._sel.register(w.proc.stdout, selectors.EVENT_READ, w)  # type: ignore[arg-type]
            try:
                self._launch(w)
            except OSError:
                self._drop(w)
        self._settle()

    def poll(self) -> bool:
        """Take in what has ended, without waiting; True once finished."""
        if not self.finished:
            self._step(0.0)
        return self.finished

    def run(self) -> None:
        """Wait until a plan is found, the attempts are over, or the deadline has passed."""
        while not self.finished:
            if not self._step(max(0.0, self.deadline - time.monotonic()) + 1.0):
                self.finished = True  # an attempt overran the deadline by a second: give up on it

    def close(self) -> None:
        """Stop every worker (idempotent)."""
        self.finished = True
        for w in self._pool:
            w.stop()
        self._pool.clear()
        self._sel.close()

    def _more(self) -> bool:
        return time.monotonic() < self.deadline and (
            bool(self._retry) or self.max_attempts is None or self._launched < self.max_attempts)

    def _launch(self, w: _Worker) -> None:
        k = self._retry.pop(0) if self._retry else self._launched
        base, sweep, seed = self.jobs.spec(k)
        try:
            w.send(base, k, seed, sweep, min(self.deadline, time.monotonic() + self.attempt_s), self.attempt_kw)
        except OSError:
            self._retry.insert(0, k)
            raise
        if k == self._launched:
            self._launched += 1

    def _drop(self, w: _Worker) -> None:
        if w.job is not None:
            self._retry.append(w.job[0])  # its attempt is tried again, by another worker or in this process
            self._retry.sort()
        self._sel.unregister(w.proc.stdout)
        self._pool.remove(w)
        w.stop()

    def _settle(self) -> None:
        """Finished when nothing runs: with the attempts over, or every worker failed."""
        if self.finished or any(w.job is not None for w in self._pool):
            return
        self.finished = True
        if not self._pool and self._more():
            self.resume_at = min(self._retry + [self._launched])  # every worker failed: the rest in this process

    def _step(self, timeout: float) -> bool:
        """One round: wait up to ``timeout`` for workers that finished, hand out the next
        attempts; False if nothing ended within ``timeout`` while attempts run."""
        if not any(w.job is not None for w in self._pool):
            self._settle()
            return True
        ready = self._sel.select(timeout=timeout)
        for key, _ in ready:
            w = key.data
            job = w.job
            try:
                pairs, outcome, seconds = w.receive()
            except (EOFError, OSError, pickle.UnpicklingError):
                w.job = job
                self._drop(w)
                continue
            assert job is not None
            if self.log is not None:
                self.log(job[0], job[1], job[2], pairs, outcome, seconds)
            if outcome == "solved":
                self.plan = self.jobs.plan(job[0], pairs)
                self.finished = True
                return True
            if self._more():
                try:
                    self._launch(w)
                except OSError:
                    self._drop(w)
        self._settle()
        return bool(ready) or timeout == 0.0


def _serve() -> None:
    """A worker process (:class:`_Worker`): attempts from stdin, results to stdout, until EOF."""
    import sys

    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            start, seed, sweep, until, attempt_kw = pickle.load(stdin)
        except EOFError:
            return
        t = time.monotonic()
        pairs, outcome = build_attempt(start, seed, sweep, deadline=until, **attempt_kw)
        pickle.dump((pairs, outcome, time.monotonic() - t), stdout)
        stdout.flush()


if __name__ == "__main__":
    _serve()
