"""Plans that use an empty buffer rack: every rack without frozen tubes becomes solvable.

A crowded rack (40 tubes in 50 holes) may need more temporary placements than its own empty
holes allow (``docs/task_planner.md``, rounds 7-10). In the lab the remedy is an empty rack
beside it: a rack whose goal is ``.`` in every hole (no tube may end there) and which is empty
at the start is a *buffer*. This module builds a plan that uses it, and is complete for the
racks it accepts:

1. **Slots.** The holes of the buffer's even rows (or even columns, whichever are more): the
   vertical (horizontal) pattern of such a hole holds only holes of odd rows (columns), which
   are never used, so a slot can always be picked from and placed into, whatever the other
   slots hold. A 5x10 buffer has 30 slots.
2. **A final state and its fill order** (:func:`.build.final_occupancy`,
   :func:`.build.build_order`): the holes of the other racks that end full, with their types,
   in an order in which each is open when the ones after it are still empty.
3. **Holes filled in that order.** The holes filled so far are *locked*. For the next hole
   ``h``: its filter pattern that holds no locked hole (the fill order guarantees one) with the
   fewest tubes is cleared into the buffer, digging where a blocker cannot be picked yet (the
   accessible unlocked tube nearest the blockers goes first); a tube of the wrong type at ``h``
   goes to the buffer too; so do tubes that locking ``h`` would wall in. Then a tube of ``h``'s
   type comes in: one that can be picked where it stands, else one from the buffer, else one
   dug out. Every move is legal by construction (and the caller replays them).

Invariant: the unlocked tubes outside the buffer can all be picked one after another with the
locked ones standing (:func:`.fill.unfillable_mask`); it holds at the start when no tube is
frozen, and is kept by unloading what a lock would wall in. So digging always ends, and with a
slot for every tube the plan is always built, each tube moved at most twice (to the buffer and
back). With fewer slots, a tube that finds the buffer full is *parked* in an open hole of its
own rack away from the hole being worked on (preferring one that ends with its type, then one
filled late); placed where a pattern is open it can be picked again, so the invariant holds.
The attempt fails only when no such hole is open, or after a bound on the moves.
"""

from __future__ import annotations

import heapq

from tube_common.errors import TubeError
from tube_planner_daemon.task.build import NO_FINAL, SWEEPS, final_with_order
from tube_planner_daemon.task.fill import unfillable_mask
from tube_planner_daemon.task.frozen import frozen_mask
from tube_planner_daemon.task.state import TaskState, _bits, accessible_mask, pattern_masks

__all__ = ["buffer_slots", "plan_with_buffer", "plan_with_buffer_best"]

_EMPTY_B = ord(".")
Pairs = list[tuple[int, int]]
_NO_BUFFER = "no empty buffer rack (a rack whose goal is '.' everywhere)"
_FROZEN = "some tubes outside the buffer can never move"


class _Stop(Exception):
    """The attempt stops: the buffer is full and no hole is open for parking, or the moves are
    over the bound (internal; the message says which)."""


def _buffers(start: TaskState) -> tuple[tuple[int, ...], int]:
    """``(slots in index order, bitboard of every hole of the buffer racks)`` of ``start``."""
    lay = start.layout
    slots: list[int] = []
    mask = 0
    for k in range(len(lay.shapes)):
        holes = [i for i, hole in enumerate(lay.holes) if hole is not None and lay.rack_of[i] == k]
        if any(start.cells[i] != _EMPTY_B for i in holes):
            continue
        if any(g != "." for row in lay.goals[k] for g in row):
            continue
        by_row = [i for i in holes if lay.holes[i].row % 2 == 0]  # type: ignore[union-attr]
        by_col = [i for i in holes if lay.holes[i].col % 2 == 0]  # type: ignore[union-attr]
        slots += by_row if len(by_row) >= len(by_col) else by_col
        mask |= sum(1 << i for i in holes)
    return tuple(sorted(slots)), mask


def buffer_slots(start: TaskState) -> tuple[int, ...]:
    """Padded indices of the slots of the buffer racks of ``start`` (racks whose goal admits no
    tube and that are empty), in index order; empty if there is no buffer rack."""
    return _buffers(start)[0]


def plan_with_buffer(start: TaskState, *, seed: int = 0, sweep: str = "down") -> tuple[Pairs, str]:
    """One plan through the buffer racks (module docstring): ``(moves as padded (src, dst),
    outcome)``; the outcome is ``"solved"`` when the moves reach the goal, else why none was
    built (no buffer rack, a frozen tube, no final state that can be filled, the buffer full)."""
    slots, buffer_mask = _buffers(start)
    why = _refusal(start, slots, buffer_mask)
    if why is not None:
        return [], why
    return _plan(start, slots, buffer_mask, seed, sweep)


def plan_with_buffer_best(start: TaskState, *, tries: int = 8) -> Pairs | None:
    """The shortest of :func:`plan_with_buffer` over ``tries`` (sweep, seed) pairs, or None if
    none was built (at once if there is no buffer rack or a tube is frozen)."""
    slots, buffer_mask = _buffers(start)
    why = _refusal(start, slots, buffer_mask)
    if why is not None:
        return [] if why == "solved" else None
    best: Pairs | None = None
    for k in range(tries):
        pairs, outcome = _plan(start, slots, buffer_mask, k // len(SWEEPS), SWEEPS[k % len(SWEEPS)])
        if outcome == "solved" and (best is None or len(pairs) < len(best)):
            best = pairs
    return best


def _refusal(start: TaskState, slots: tuple[int, ...], buffer_mask: int) -> str | None:
    """Why no plan through the buffer is built, whatever the seed (``"solved"``: nothing to
    do); None if one can be tried."""
    if not slots:
        return _NO_BUFFER
    if not start.misplaced():
        return "solved"
    if frozen_mask(start.layout, start.occupancy & ~buffer_mask):
        return _FROZEN
    return None


def _plan(start: TaskState, slots: tuple[int, ...], buffer_mask: int, seed: int, sweep: str) -> tuple[Pairs, str]:
    """:func:`plan_with_buffer` once the buffer is known and the rack accepted (:func:`_refusal`)."""
    lay = start.layout
    main = lay.real_mask & ~buffer_mask
    occ = start.occupancy
    chosen = final_with_order(start, seed, sweep)
    if chosen is None:
        return [], NO_FINAL
    _, ftype, order = chosen

    cells = bytearray(start.cells)
    free = list(slots)  # a heap of the free slots: the lowest index is taken first
    pairs: Pairs = []
    state = {"occ": occ, "locked": 0, "protect": 0}
    max_moves = 6 * occ.bit_count()  # parking could shuffle tubes back and forth: a bound

    def move(s: int, d: int) -> None:
        cells[d], cells[s] = cells[s], _EMPTY_B
        state["occ"] = state["occ"] & ~(1 << s) | 1 << d
        pairs.append((s, d))
        if buffer_mask >> s & 1:
            heapq.heappush(free, s)

    place_of = {h: n for n, h in enumerate(order)}
    late = len(order)  # holes that end empty: parking there blocks no fill but patterns

    def to_buffer(s: int) -> None:
        """Move the tube at ``s`` into a free slot; with none left, park it in an open hole
        away from the work (:data:`state` ``protect``), preferring a hole that ends with its
        type, then one filled late."""
        if len(pairs) > max_moves:
            raise _Stop(f"over {max_moves} moves")
        if free:
            move(s, heapq.heappop(free))
            return
        o = state["occ"] & ~(1 << s)
        spots = accessible_mask(lay, o) & main & ~o & ~(1 << s) & ~state["protect"]
        if not spots:
            raise _Stop(f"the buffer is full ({len(slots)} slots) after {len(pairs)} moves")
        k = cells[s]
        move(s, max(_bits(spots), key=lambda d: (ftype.get(d) == k, place_of.get(d, late), -d)))

    def pickable() -> int:
        o = state["occ"]
        return accessible_mask(lay, o) & o & main & ~state["locked"]

    def nearest(cands: int, to: int) -> int:
        targets = list(_bits(to))
        return min(_bits(cands), key=lambda c: (min(_distance(lay.stride, c, t) for t in targets), c))

    def dig(target: int) -> None:
        """Unload unlocked tubes until the tube at ``target`` can be picked."""
        work = state["protect"]
        while not accessible_mask(lay, state["occ"]) >> target & 1:
            pat = _cheapest_pattern(lay, target, state["occ"], state["locked"])
            blockers = pat & state["occ"]
            state["protect"] = work | _around(lay, pat | 1 << target)
            cands = pickable() & ~(1 << target)
            if not cands:  # the invariant forbids this; raise rather than loop
                raise TubeError(f"buffer plan: tube at {lay.holes[target]} walled in")
            near = cands & blockers
            to_buffer(nearest(near or cands, blockers))
        state["protect"] = work

    def clear(mask: int) -> None:
        """Unload the tubes of ``mask`` (all unlocked) into the buffer."""
        while mask & state["occ"]:
            here = mask & state["occ"]
            now = here & pickable()
            if now:
                to_buffer(next(_bits(now)))
            else:
                dig(next(_bits(here)))

    try:
        for h in order:
            t = ftype[h]
            hb = 1 << h
            locked = state["locked"]
            rest = state["occ"] & main & ~locked & ~hb
            if cells[h] == t and not unfillable_mask(lay, locked | hb, rest):
                state["locked"] = locked | hb  # right already, and locking it walls nothing in
                continue
            pat = _cheapest_pattern(lay, h, state["occ"], locked)
            state["protect"] = _around(lay, pat | hb)
            clear(pat)
            if state["occ"] & hb:
                to_buffer(h)  # the wrong type, or a tube that locked would wall others in
            walled = unfillable_mask(lay, locked | hb, state["occ"] & main & ~locked & ~hb)
            for w in _bits(walled):
                if state["occ"] >> w & 1:
                    dig(w)
                    to_buffer(w)
            direct = [s for s in _bits(pickable()) if cells[s] == t]
            stored = [s for s in slots if cells[s] == t]
            if direct:
                src = direct[0]
            elif stored:
                src = stored[0]
            else:
                pool = state["occ"] & main & ~state["locked"] & ~hb
                mine = sum(1 << s for s in _bits(pool) if cells[s] == t)
                if not mine:
                    raise TubeError(f"buffer plan: no tube of type {chr(t)} left for {lay.holes[h]}")
                src = nearest(mine, hb)
                dig(src)
            move(src, h)
            state["locked"] |= hb
    except _Stop as stop:
        return pairs, str(stop)
    done = TaskState(lay, bytes(cells))
    if done.misplaced():
        raise TubeError(f"buffer plan: {done.misplaced()} tubes misplaced after the fill order")
    return pairs, "solved"


def _cheapest_pattern(lay, h: int, occ: int, locked: int) -> int:  # type: ignore[no-untyped-def]
    """The filter pattern of ``h`` without locked holes that holds the fewest tubes."""
    pats = [m for m in pattern_masks(lay, h) if not m & locked]
    if not pats:
        raise TubeError(f"buffer plan: every pattern of {lay.holes[h]} holds a locked hole")
    return min(pats, key=lambda m: ((m & occ).bit_count(), m))


def _around(lay, mask: int) -> int:  # type: ignore[no-untyped-def]
    """``mask`` and every hole next to one of its holes (rows and columns, diagonals too)."""
    s = lay.stride
    row = mask | mask << 1 | mask >> 1
    return (row | row << s | row >> s) & lay.real_mask


def _distance(stride: int, a: int, b: int) -> int:
    ra, ca = divmod(a, stride)
    rb, cb = divmod(b, stride)
    return max(abs(ra - rb), abs(ca - cb))
