"""Probe (docs/task_planner.md, round 9): build a chosen final state hole by hole, by SAT.

Not part of the planner: an experiment on the crowded 40-tube single racks that the fast mode
does not solve (seed 3, instances 2, 4, 5, 8, 10, 11 of ``bench/task_planner.py``). It prints
one line per attempt and a summary per instance; a plan found is shortened by the fast mode's
detour removal and replayed against the filters; ``--save DIR`` writes it (problem and moves)
as JSON.

How one attempt works:

1. A final occupancy ``F``: per type, the holes admitting only it (all of them if the type
   fills its region; else the tubes' count, leaving empty preferably the holes with few
   neighbours of other regions, with seeded noise); types beyond their region take ``*``
   holes. ``F`` must reverse-peel (every final tube removable one after another).
2. A build order: the reverse of the peel of ``F`` that always removes the accessible tube
   furthest along the sweep (``down``: highest row first, so the top rows are built first).
3. Holes are *locked* one by one: of the next ``--window`` holes of the order whose locking
   keeps the rest of ``F`` buildable (reverse peel with the locked holes fixed), one that
   already holds its type is locked at once if no unlocked tube is walled in by it
   (the present occupancy still peels with the locked holes fixed); else SAT
   (:class:`~tube_planner_daemon.task.sat.HoldGoal`) finds the fewest moves, up to the
   horizons of ``--horizons``, after which every locked hole holds its type again and one of
   the window's holes holds its own (each horizon's bounds in turn, from the smallest: so the
   fewest moves). No sequence within the largest horizon ends the attempt; if at most 6 tubes
   are misplaced then, SAT looks for the whole rest (the problem's goal) in at most 12 moves.

Usage:
    .venv/bin/python bench/probe_build_order.py                       # instances 2,4,5,8,10,11
    .venv/bin/python bench/probe_build_order.py --instances 5 --attempts 8 --save /tmp/plans
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from task_planner import SHAPES, single_rack  # noqa: E402

from tube_planner_daemon.task.fill import unfillable_mask  # noqa: E402
from tube_planner_daemon.task import WeightMap  # noqa: E402
from tube_planner_daemon.task.sat import HoldGoal, SatPlanner  # noqa: E402
from tube_planner_daemon.task.search import _Expander, _shorten  # noqa: E402
from tube_planner_daemon.task.state import (RackLayout, TaskMove, TaskState, _bits, accessible_mask,  # noqa: E402
                                           is_legal, occupancy_and_right)

_EMPTY_B = ord(".")
_MAX_MOVES = 400  #: an attempt stops beyond this many moves
_ENDGAME_LEFT = 6  #: an attempt stopped with at most this many tubes misplaced tries the rest by SAT
_ENDGAME_MOVES = 12
SWEEPS = ("down", "up", "right", "left")


def final_occupancy(lay: RackLayout, cells: bytes, rng: random.Random) -> tuple[int, dict[int, int]]:
    """``(F, type per hole of F)``: a final occupancy that fits the goal (step 1 above)."""
    counts: dict[int, int] = {}
    for b in cells:
        if b != _EMPTY_B:
            counts[b] = counts.get(b, 0) + 1
    star = lay.real_mask
    for t in counts:
        star &= lay.admit[t]
    ftype: dict[int, int] = {}
    overflow: list[int] = []
    for t, n in sorted(counts.items()):
        only = lay.admit[t] & ~star & lay.real_mask
        holes = list(_bits(only))

        def foreign(h: int, only: int = only) -> float:
            near = sum(1 for dr in (-1, 0, 1) for dc in (-1, 0, 1)
                       if (dr or dc) and lay.holes[h + dr * lay.stride + dc] is not None
                       and not only >> (h + dr * lay.stride + dc) & 1)
            return near + 3 * rng.random()

        holes.sort(key=foreign)  # full: the holes next to other regions stay empty first
        for h in holes[:n]:
            ftype[h] = t
        overflow += [t] * max(0, n - len(holes))
    stars = list(_bits(star))
    rng.shuffle(stars)
    for t, h in zip(overflow, stars):
        ftype[h] = t
    return sum(1 << h for h in ftype), ftype


def sweep_key(lay: RackLayout, sweep: str):  # type: ignore[no-untyped-def]
    def key(h: int) -> tuple[int, int]:
        r, c = divmod(h, lay.stride)
        return {"down": (r, c), "up": (-r, c), "right": (c, r), "left": (-c, r)}[sweep]
    return key


def build_order(lay: RackLayout, final: int, key) -> list[int] | None:  # type: ignore[no-untyped-def]
    """The reverse of a peel of ``final`` that removes the accessible tube of largest ``key``
    first; None if ``final`` does not peel."""
    occ, peel = final, []
    while occ:
        acc = accessible_mask(lay, occ) & occ
        if not acc:
            return None
        h = max(_bits(acc), key=key)
        peel.append(h)
        occ &= ~(1 << h)
    return peel[::-1]


def attempt(state: TaskState, seed: int, sweep: str, *, window: int, horizons: tuple[int, ...],
            deadline: float) -> tuple[list[tuple[int, int]], str]:
    """One attempt (steps 1-3 above): ``(moves as padded (src, dst), outcome)``."""
    lay = state.layout
    rng = random.Random(seed)
    for _ in range(50):
        final, ftype = final_occupancy(lay, state.cells, rng)
        order = build_order(lay, final, sweep_key(lay, sweep))
        if order is not None:
            break
    else:
        return [], "no final occupancy peels"
    cells = bytearray(state.cells)
    locked: dict[int, int] = {}
    lmask = 0
    pairs: list[tuple[int, int]] = []
    walled: set[int] = set()  # holes that hold their type but would wall a tube in; until the next lock
    while True:
        occ, right = occupancy_and_right(lay, bytes(cells))
        left = (occ & ~right).bit_count()
        if not left:
            return pairs, "solved"
        if time.monotonic() > deadline:
            return pairs, f"out of time, {left} misplaced, {len(locked)} locked"
        if len(pairs) > _MAX_MOVES:
            return pairs, f"over {_MAX_MOVES} moves, {left} misplaced, {len(locked)} locked"
        window_holes = []
        for h in order:
            hb = 1 << h
            if lmask & hb:
                continue
            if unfillable_mask(lay, lmask | hb, final & ~(lmask | hb)) == 0:
                window_holes.append(h)
                if len(window_holes) >= window:
                    break
        for h in window_holes:
            if cells[h] == ftype[h] and h not in walled:
                hb = 1 << h
                if unfillable_mask(lay, lmask | hb, occ & ~(lmask | hb)) == 0:
                    locked[h] = ftype[h]
                    lmask |= hb
                    walled.clear()
                    break
                walled.add(h)
        else:
            want = tuple((h, ftype[h]) for h in window_holes if h not in walled)
            if not want:
                return pairs, f"every window hole walls a tube in, {left} misplaced, {len(locked)} locked"
            found = None
            low = 1
            for horizon in horizons:  # the fewest moves: every smaller bound refuted first
                with SatPlanner(TaskState(lay, bytes(cells)), horizon, goal=HoldGoal(dict(locked), want)) as sat:
                    for moves in range(low, horizon + 1):
                        answer = sat.plan_within(moves, deadline=deadline)
                        if not answer.exhausted:
                            found = answer.pairs
                            break
                    low = horizon + 1
                if found is not None or time.monotonic() > deadline:
                    break
            if found is None:
                if time.monotonic() > deadline:
                    return pairs, f"out of time, {left} misplaced, {len(locked)} locked"
                return pairs, f"no sub-plan within {horizons[-1]} moves, {left} misplaced, {len(locked)} locked"
            for s, d in found:
                cells[d], cells[s] = cells[s], _EMPTY_B
            pairs += found


def endgame(start: TaskState, pairs: list[tuple[int, int]], outcome: str) -> tuple[list[tuple[int, int]], str]:
    """From where an attempt stopped with at most :data:`_ENDGAME_LEFT` tubes misplaced, the
    whole rest by SAT (the problem's own goal, at most :data:`_ENDGAME_MOVES` moves, 5 s)."""
    cells = bytearray(start.cells)
    for s, d in pairs:
        cells[d], cells[s] = cells[s], _EMPTY_B
    here = TaskState(start.layout, bytes(cells))
    if not 0 < here.misplaced() <= _ENDGAME_LEFT:
        return pairs, outcome
    with SatPlanner(here, _ENDGAME_MOVES) as sat:
        answer = sat.plan_within(_ENDGAME_MOVES, deadline=time.monotonic() + 5)
    if answer.pairs is None:
        verdict = "refuted" if answer.exhausted else "undecided"
        return pairs, f"{outcome}; the rest in {_ENDGAME_MOVES} moves by SAT: {verdict}"
    return pairs + list(answer.pairs), "solved"


def replay(state: TaskState, pairs: list[tuple[int, int]]) -> list[TaskMove]:
    """The moves of ``pairs``, each checked against the filters; the goal must be reached."""
    lay, moves = state.layout, []
    for s, d in pairs:
        move = TaskMove(chr(state.cells[s]), lay.holes[s], lay.holes[d])  # type: ignore[arg-type]
        if not is_legal(state, move):
            raise AssertionError(f"illegal move {move}")
        state = state.apply(move)
        moves.append(move)
    if not state.is_solved():
        raise AssertionError("the plan does not reach the goal")
    return moves


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instances", default="2,4,5,8,10,11", help="seed-3 40-tube single-rack instances")
    ap.add_argument("--attempts", type=int, default=16, help="attempts per instance (sweeps in turn, then the next seed)")
    ap.add_argument("--attempt-s", type=float, default=30.0, help="time per attempt")
    ap.add_argument("--window", type=int, default=5)
    ap.add_argument("--horizons", default="6,9,12,14", help="SAT horizons tried in turn per lock")
    ap.add_argument("--stop-at-first", action="store_true", help="next instance after the first plan")
    ap.add_argument("--save", help="directory for the plans found (JSON)")
    args = ap.parse_args(argv)
    horizons = tuple(int(x) for x in args.horizons.split(","))
    rng = random.Random("3-single-40")
    problems = [single_rack(40, SHAPES[i % 4], 2 + i % 3, rng) for i in range(12)]
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, window {args.window}, horizons {horizons}, "
          f"{args.attempt_s:g} s per attempt")
    summary = []
    for i in (int(x) for x in args.instances.split(",")):
        start = TaskState.from_problem(problems[i])
        found, times = [], []
        for k in range(args.attempts):
            sweep, seed = SWEEPS[k % 4], k // 4
            t0 = time.monotonic()
            pairs, outcome = attempt(start, seed, sweep, window=args.window, horizons=horizons,
                                     deadline=t0 + args.attempt_s)
            if outcome != "solved":
                pairs, outcome = endgame(start, pairs, outcome)
            dt = time.monotonic() - t0
            times.append(dt)
            print(f"instance {i} attempt {k} ({sweep}, seed {seed}): {outcome}, {len(pairs)} moves, {dt:.1f} s", flush=True)
            if outcome == "solved":
                t1 = time.monotonic()
                short = _shorten(start, _Expander(start, WeightMap()), pairs)  # the fast mode's detour removal
                moves = replay(start, short)
                print(f"  replayed: legal, goal reached; {len(pairs)} moves, {len(moves)} after removing detours "
                      f"({time.monotonic() - t1:.1f} s)", flush=True)
                found.append((len(moves), dt))
                if args.save:
                    os.makedirs(args.save, exist_ok=True)
                    rack = problems[i].racks[0]
                    with open(os.path.join(args.save, f"seed3_40_instance{i}_attempt{k}.json"), "w") as f:
                        json.dump({"instance": i, "attempt": k, "sweep": sweep, "seed": seed,
                                   "state": list(rack.state), "goal": list(rack.goal),
                                   "moves": [m.to_dict() for m in moves]}, f, indent=1)
                if args.stop_at_first:
                    break
        summary.append((i, len(times), len(found), min((n for n, _ in found), default=None),
                        statistics.median(times)))
    print("\n| instance | attempts | plans found | shortest plan (detours removed) | median time per attempt [s] |")
    print("|---|---|---|---|---|")
    for i, n, ok, best, med in summary:
        print(f"| {i} | {n} | {ok} | {best if best is not None else '-'} | {med:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
