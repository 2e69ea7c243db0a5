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
   An attempt that stops before its time is up with at most :data:`_ENDGAME_LEFT` tubes
   misplaced asks SAT for the whole rest (the problem's own goal) within :data:`_ENDGAME_MOVES`
   moves.
4. :func:`plan_by_building`: attempts over the four sweeps, then the next seed, each within
   its own time, until one reaches the goal, the deadline passes or a number of attempts failed;
   optionally several at once in worker processes (round 14: on 2 cores the 40-tube benchmark
   racks 4, 5 and 10 are built 1-3 s sooner).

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
import time
from typing import Callable

from tube_planner_daemon.task.fill import unfillable_mask
from tube_planner_daemon.task.state import RackLayout, TaskState, _bits, accessible_mask, occupancy_and_right

__all__ = ["NO_FINAL", "SWEEPS", "build_attempt", "build_order", "final_occupancy", "final_with_order",
           "plan_by_building", "sweep_key"]

_EMPTY_B = ord(".")
SWEEPS = ("down", "up", "right", "left")  #: build directions, in the order attempts take them
_WINDOW = 5  #: lock candidates: the next this many holes of the build order that keep the rest buildable
_HORIZONS = (6, 14)  #: SAT sub-goals: horizons tried in turn; within the first the fewest moves, ...
_QUERY_S = 1.5  #: ... within the larger ones any plan (round 13), all within this many seconds per sub-goal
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
                  query_s: float = _QUERY_S) -> tuple[Pairs, str]:
    """One attempt (steps 1-3 of the module docstring): ``(moves as padded (src, dst), outcome)``;
    the outcome is ``"solved"`` when the moves reach the goal, else why the attempt stopped.
    Sub-goals: the fewest moves within every horizon up to ``fewest_within`` (default: the first
    horizon), any plan within each larger one, at most ``query_s`` per sub-goal; round 12's
    search is ``horizons=(6, 9, 12, 14), fewest_within=14, query_s=inf``."""
    from tube_planner_daemon.task.sat import HoldGoal, SatPlanner  # pysat is loaded only when needed

    lay = start.layout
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
            query_end = min(deadline, time.monotonic() + query_s)
            for horizon in horizons:
                # up to ``fewest`` every smaller bound refuted first (the fewest moves); beyond it
                # any plan within the horizon, which is often found long before a refutation
                bounds = range(low, horizon + 1) if horizon <= fewest else (horizon,)
                with SatPlanner(TaskState(lay, bytes(cells)), horizon, goal=HoldGoal(dict(locked), want)) as sat:
                    for moves in bounds:
                        answer = sat.plan_within(moves, deadline=query_end)
                        if not answer.exhausted:
                            found = answer.pairs
                            undecided = found is None
                            break
                low = horizon + 1
                if found is not None or undecided:
                    break
            if found is None:
                if time.monotonic() > deadline:
                    return pairs, f"out of time, {left} misplaced, {len(locked)} locked"
                if undecided:
                    why = f"a sub-goal undecided within {query_s:g} s, {left} misplaced, {len(locked)} locked"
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
                     workers: int = 1, **attempt_kw) -> Pairs | None:
    """Attempts (:func:`build_attempt`, with ``attempt_kw``) over :data:`SWEEPS` in turn, then
    the next seed, each within ``attempt_s``, until one reaches the goal (its moves), ``deadline``
    passes or ``max_attempts`` failed (None). ``log(k, sweep, seed, moves, outcome, seconds)`` is
    called after each attempt, in the order the attempts end.

    ``workers`` > 1 (round 14): that many attempts at once, each in a worker process of its own
    (:class:`_Worker`, started for this call and stopped before it returns), so that with as many
    free cores the attempts take about ``1 / workers`` of the time; the first attempt to reach the
    goal wins and the others are stopped. A worker that cannot start or dies is dropped, and the
    attempts go on in this process."""
    k = 0
    if workers > 1:
        found, k = _in_workers(start, deadline=deadline, attempt_s=attempt_s, max_attempts=max_attempts, log=log,
                               workers=workers, attempt_kw=attempt_kw)
        if found is not None or k < 0:
            return found
    while time.monotonic() < deadline and (max_attempts is None or k < max_attempts):
        sweep, seed = SWEEPS[k % len(SWEEPS)], k // len(SWEEPS)
        t = time.monotonic()
        pairs, outcome = build_attempt(start, seed, sweep, deadline=min(deadline, t + attempt_s), **attempt_kw)
        if log is not None:
            log(k, sweep, seed, pairs, outcome, time.monotonic() - t)
        if outcome == "solved":
            return pairs
        k += 1
    return None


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


def _in_workers(start: TaskState, *, deadline: float, attempt_s: float, max_attempts: int | None,
                log: Callable[[int, str, int, Pairs, str, float], None] | None, workers: int,
                attempt_kw: dict) -> tuple[Pairs | None, int]:  # type: ignore[type-arg]
    """:func:`plan_by_building`'s attempts in ``workers`` worker processes: ``(plan, -1)`` when one
    reached the goal, ``(None, -1)`` when the deadline or ``max_attempts`` ended them, and
    ``(None, k)`` when every worker failed, ``k`` the first attempt that did not end (the caller
    goes on from there in this process). The attempt of a worker that fails goes to another."""
    import selectors

    launched = 0  # attempts 0 .. launched - 1 were handed to a worker ...
    retry: list[int] = []  # ... and these of them again, their worker having failed
    pool: list[_Worker] = []
    sel = selectors.DefaultSelector()

    def more() -> bool:
        return time.monotonic() < deadline and (bool(retry) or max_attempts is None or launched < max_attempts)

    def launch(w: _Worker) -> None:
        nonlocal launched
        k = retry.pop(0) if retry else launched
        sweep, seed = SWEEPS[k % len(SWEEPS)], k // len(SWEEPS)
        try:
            w.send(start, k, seed, sweep, min(deadline, time.monotonic() + attempt_s), attempt_kw)
        except OSError:
            retry.insert(0, k)
            raise
        if k == launched:
            launched += 1

    def drop(w: _Worker) -> None:
        if w.job is not None:
            retry.append(w.job[0])  # its attempt is tried again, by another worker or in this process
            retry.sort()
        sel.unregister(w.proc.stdout)
        pool.remove(w)
        w.stop()

    try:
        for _ in range(workers):
            if not more():
                break
            try:
                w = _Worker()
            except OSError:
                break
            pool.append(w)
            sel.register(w.proc.stdout, selectors.EVENT_READ, w)  # type: ignore[arg-type]
            try:
                launch(w)
            except OSError:
                drop(w)
        while any(w.job is not None for w in pool):
            ready = sel.select(timeout=max(0.0, deadline - time.monotonic()) + 1.0)
            if not ready:
                return None, -1  # an attempt overran the deadline by a second: give up on it
            for key, _ in ready:
                w = key.data
                job = w.job
                try:
                    pairs, outcome, seconds = w.receive()
                except (EOFError, OSError, pickle.UnpicklingError):
                    w.job = job
                    drop(w)
                    continue
                assert job is not None
                if log is not None:
                    log(job[0], job[1], job[2], pairs, outcome, seconds)
                if outcome == "solved":
                    return pairs, -1
                if more():
                    try:
                        launch(w)
                    except OSError:
                        drop(w)
        if not pool and more():
            return None, min(retry + [launched])  # every worker failed: the rest in this process
        return None, -1
    finally:
        for w in pool:
            w.stop()
        sel.close()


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
