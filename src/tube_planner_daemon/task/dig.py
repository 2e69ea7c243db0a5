"""Dig-out macro-moves: free one walled-in misplaced tube and send it home, as one step.

In crowded racks hill-climbing fills goal regions around a misplaced tube that cannot be
picked (e.g. a ``2`` in the middle of a full ``3`` region). Freeing it needs a long
plateau -- several right tubes out to temporary holes, the tube home, the others back --
deeper than any bounded best-first escape reaches. This module constructs that sequence
directly:

1. :func:`removal_set`: the fewest tubes whose removal makes the tube pickable, with a
   peel order. Removing tubes only ever opens filter patterns (accessibility is monotone
   in the occupancy), so a *set* of tubes is removable in some order iff it peels, and a
   best-first search over sets (priority ``|R| + `` the fewest tubes left in one pattern
   of the target) finds a smallest one.
2. :func:`dig_out`: the moves -- each blocker in peel order to a hole outside the dig area
   (a hole admitting it if one is open, else the farthest open hole), then the freed tube
   into an open hole admitting it. Every move is checked against the filters and the weight
   map's records as it is built; the search then climbs on and puts the blockers back.
"""

from __future__ import annotations

import heapq
from typing import Any, Callable

from tube_planner_daemon.task.state import RackLayout, _bits, accessible_mask, occupancy_and_right, pattern_masks

__all__ = ["dig_out", "refillable", "removal_set"]

_EMPTY_B = ord(".")
_MAX_SETS = 3000  #: removal-set search: sets expanded per target tube
_LOOSE = 4  #: ranking: a home whose blockers cannot all come back counts as this many more removals
_REACH = 3  #: removal-set search: only tubes within this many rows and columns of the target


def _near(lay: RackLayout, x: int, reach: int) -> int:
    mask = 1 << x
    for _ in range(reach):
        row = mask | (mask << 1) | (mask >> 1)
        mask = row | (row << lay.stride) | (row >> lay.stride)
    return mask & lay.real_mask


def removal_set(
    lay: RackLayout,
    occ: int,
    x: int,
    *,
    can_pick: Callable[[int, int], bool] | None = None,
    accept: Callable[[int], bool] | None = None,
    max_sets: int = _MAX_SETS,
) -> list[int] | None:
    """A smallest set of tubes (in a valid peel order) whose removal makes hole ``x`` pickable.

    Args:
        lay: the racks.
        occ: occupancy bitboard.
        x: padded index of the (occupied) target hole.
        can_pick: optional extra check ``can_pick(hole, occupancy)`` (e.g. weight-map records).
        accept: optional check of a removal set (bitboard) that opens ``x``; rejected sets
            are expanded further (a superset may pass).
        max_sets: removal sets to expand before giving up.

    Returns:
        Padded indices of the tubes to remove, in an order in which each is pickable once
        the previous ones are out; ``[]`` if ``x`` is pickable now; None if no set within
        reach (:data:`_REACH` rows and columns) and budget exists.
    """
    masks = pattern_masks(lay, x)
    xb = 1 << x
    near = _near(lay, x, _REACH) & ~xb

    def h(o: int) -> int:
        return min((o & m).bit_count() for m in masks)

    if accessible_mask(lay, occ) & xb:
        return []
    heap: list[tuple[int, int, int]] = [(h(occ), 0, 0)]
    parent: dict[int, tuple[int, int]] = {0: (-1, -1)}
    expanded = 0
    while heap:
        _, n, removed = heapq.heappop(heap)
        expanded += 1
        if expanded > max_sets:
            return None
        o = occ & ~removed
        acc = accessible_mask(lay, o)
        cand = acc & o & near
        while cand:
            low = cand & -cand
            cand ^= low
            y = low.bit_length() - 1
            r2 = removed | low
            if r2 in parent:
                continue
            if can_pick is not None and not can_pick(y, o):
                continue
            parent[r2] = (removed, y)
            o2 = o ^ low
            if accessible_mask(lay, o2) & xb and (accept is None or accept(r2)):
                order = []
                r = r2
                while r:
                    r, yy = parent[r]
                    order.append(yy)
                order.reverse()
                return order
            heapq.heappush(heap, (n + 1 + h(o2), n + 1, r2))
    return None


def refillable(lay: RackLayout, final: int, holes: int) -> bool:
    """True if the ``holes`` (a subset of the occupancy ``final``) can be filled, in some order,
    so that the occupancy ends as ``final``: the reverse order peels them from ``final``
    (each hole is open when the holes after it in the fill order are still empty)."""
    occ = final
    left = holes
    while left:
        peel = left & accessible_mask(lay, occ)
        if not peel:
            return False
        occ &= ~peel
        left &= ~peel
    return True


def dig_out(
    lay: RackLayout,
    cells: bytes,
    compiled: Any,
    use_wm: bool,
    max_targets: int = 4,
) -> list[list[tuple[int, int]]]:
    """Dig-out sequences that each bring one misplaced tube of ``cells`` home.

    Per misplaced tube ``x``: the removal set that makes it pickable (:func:`removal_set`,
    empty if it is pickable now), then, unless a hole admitting it is open once those are
    out, the smallest removal set that opens an empty hole ``h`` admitting it. Targets
    with nothing to remove (a direct move exists) are skipped.

    Args:
        lay: the racks.
        cells: the state.
        compiled: the weight map's compiled records (``pick_blocked`` / ``place_blocked``).
        use_wm: False when there are no records.
        max_targets: at most this many targets, those with the fewest tubes to remove first.

    Returns:
        Move sequences (``(src, dst)`` padded indices), cheapest first: blockers out (to
        holes outside the dig area), then the target into its hole. Every move passes the
        filters and the records in turn.
    """
    occ, right = occupancy_and_right(lay, cells)
    misplaced = occ & ~right
    plans: list[tuple[int, int, list[int], int, int]] = []
    for x in _bits(misplaced):
        xb = 1 << x
        order1 = removal_set(lay, occ, x)
        if order1 is None:
            continue
        o1 = occ & ~xb
        for y in order1:
            o1 &= ~(1 << y)
        kept = sum(1 << y for y in order1)  # the blockers' holes stay free for their way back
        homes = lay.admit[cells[x]] & lay.real_mask & ~occ & ~kept
        open_homes = homes & accessible_mask(lay, o1)
        if open_homes:
            if not order1:
                continue  # a direct move: not a plateau this macro is for
            h = min(_bits(open_homes), key=lambda d: _dist(lay, d, x))
            plans.append((len(order1), x, order1, h, 0))
            continue
        # a home hole: preferably one whose blockers can all come back once x stands in it
        # (their holes refill in some order); else the smallest removal set at all
        for strict in (True, False):
            best = None
            for h in _bits(homes):
                final = o1 | (1 << h)
                accept = (lambda r, f=final: refillable(lay, f, r)) if strict else None
                order2 = removal_set(lay, o1, h, max_sets=_MAX_SETS // 4, accept=accept)
                if order2 is not None and (best is None or len(order2) < len(best[1])):
                    best = (h, order2)
            if best is not None:
                plans.append((len(order1) + len(best[1]) + (0 if strict else _LOOSE), x, order1 + best[1], best[0], 0))
    plans.sort(key=lambda e: (e[0], e[1]))
    out = []
    for _, x, order, h, _n2 in plans[:max_targets]:
        seq = _build(lay, cells, occ, x, h, order, compiled, use_wm)
        if seq is not None:
            out.append(seq)
    return out


def _dist(lay: RackLayout, a: int, b: int) -> int:
    ar, ac = divmod(a, lay.stride)
    br, bc = divmod(b, lay.stride)
    return abs(ar - br) + abs(ac - bc)


def _build(
    lay: RackLayout, cells: bytes, occ: int, x: int, h: int, order: list[int], compiled: Any, use_wm: bool
) -> list[tuple[int, int]] | None:
    """The moves of one dig-out (see :func:`dig_out`): blockers ``order`` out, then ``x`` into
    ``h``; None if a move fails the filters or the records.

    Blockers go to holes outside the dig area (the patterns of ``x`` and ``h`` and the
    blockers' holes); preferably not next to a blocker still to move, then into a hole
    admitting them, then far from ``x``."""
    admit = lay.admit
    area = (1 << x) | (1 << h)
    for m in pattern_masks(lay, x) + pattern_masks(lay, h):
        area |= m
    soft = 0
    for y in order:
        area |= 1 << y
        for m in pattern_masks(lay, y):
            soft |= m
    c = bytearray(cells)
    o = occ
    seq: list[tuple[int, int]] = []

    def move(s: int, only: int | None) -> bool:
        nonlocal o
        bs = 1 << s
        if not accessible_mask(lay, o) & bs:
            return False
        frozen = bytes(c)
        if use_wm and compiled.pick_mask >> s & 1 and compiled.pick_blocked(frozen, s):
            return False
        o_s = o ^ bs
        acc = accessible_mask(lay, o_s) & lay.real_mask & ~o
        dsts = acc & (1 << only) if only is not None else acc & ~area
        prefer = admit[c[s]]
        best = None
        for d in _bits(dsts):
            if use_wm and compiled.place_mask >> d & 1 and compiled.place_blocked(frozen, s, d):
                continue
            key = (soft >> d & 1, 0 if prefer >> d & 1 else 1, -_dist(lay, d, x), d)
            if best is None or key < best[0]:
                best = (key, d)
        if best is None:
            return False
        d = best[1]
        c[d], c[s] = c[s], _EMPTY_B
        o = o_s | (1 << d)
        seq.append((s, d))
        return True

    for y in order:
        if not move(y, None):
            return None
    if not move(x, h):
        return None
    return seq

