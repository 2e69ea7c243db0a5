"""Goal holes that must be filled, and whether they can still be filled in some order.

When the misplaced tubes of a type need every *free* hole admitting it -- empty, or holding a
misplaced tube that will leave -- (the type is *tight*),
the final occupancy of those holes is known: the tubes that stand where their goal admits
them now, plus every such hole. The last tube placed needs an empty filter pattern in that
final occupancy (the source of the last move is outside the goal), the one before it in the
final occupancy without the last one, and so on: the holes can be filled in some order only
if *reverse peeling* the final occupancy -- repeatedly emptying the must-fill holes that are
accessible (:func:`~tube_planner_daemon.task.state.accessible_mask`), never the tubes that
stay -- empties all of them. Peeling is monotone (emptying a hole never closes a pattern),
so removing whole layers at once finds the largest fillable set.

If some must-fill hole is left, no plan reaches the goal without moving a tube that stands
where its goal admits it now: at least one move more than the misplaced count. The same holds
when a type has fewer *live* free holes -- accessible with every hole but the staying tubes
empty, the most open they can ever be -- than misplaced tubes, whether tight or not
(:func:`fill_shortfall`). The search's guide counts these holes, so that hill-climbing fills
goal regions from the inside out instead of walling in their last holes.
"""

from __future__ import annotations

from tube_planner_daemon.task.state import RackLayout, TaskState, accessible_mask

__all__ = ["end_fill_problem", "fill_shortfall", "forced_full_mask", "must_fill_mask", "unfillable_mask"]

_EMPTY_B = ord(".")


def unfillable_mask(layout: RackLayout, fixed: int, fill: int) -> int:
    """Holes of ``fill`` that cannot all be filled while the tubes of ``fixed`` stay put.

    Args:
        layout: the racks.
        fixed: bitboard of tubes that stay where they are.
        fill: bitboard of holes that must all receive a tube (disjoint from ``fixed``).

    Returns:
        Bitboard of the holes of ``fill`` left after reverse peeling (0: some fill order
        exists as far as these holes' own patterns go).
    """
    occ = fixed | fill
    rest = fill
    while rest:
        layer = accessible_mask(layout, occ) & rest
        if not layer:
            break
        rest &= ~layer
        occ &= ~layer
    return rest


def must_fill_mask(layout: RackLayout, occ: int, misplaced_by_type: dict[int, int]) -> int:
    """Holes that every plan must fill (without moving tubes that stand right).

    Args:
        layout: the racks.
        occ: occupancy bitboard.
        misplaced_by_type: type byte -> bitboard of the misplaced tubes of that type.

    Returns:
        The *free* holes (empty, or holding a misplaced tube that will leave) admitting a type
        whose misplaced tubes need all of them (or more), and all free holes admitting any
        misplaced type when the misplaced tubes need all of those.
    """
    misplaced = 0
    for mt in misplaced_by_type.values():
        misplaced |= mt
    free = layout.real_mask & ~(occ & ~misplaced)
    admit = layout.admit
    out = 0
    total = 0
    any_type = 0
    for t, mt in misplaced_by_type.items():
        if not mt:
            continue
        n = mt.bit_count()
        total += n
        e = free & admit[t]
        any_type |= e
        if e.bit_count() <= n:
            out |= e
    if any_type and any_type.bit_count() <= total:
        out |= any_type
    return out


def fill_shortfall(layout: RackLayout, occ: int, misplaced_by_type: dict[int, int]) -> int:
    """How many goal holes the misplaced tubes lack while the tubes standing right stay put.

    The larger of: the must-fill holes left by :func:`unfillable_mask`, and the sum over
    types of misplaced tubes minus *live* free holes admitting the type (free holes that are
    accessible when only the staying tubes stand: a hole that is not can never be filled
    without moving one of them). Zero is necessary for a plan that moves only misplaced tubes.

    Args:
        layout: the racks.
        occ: occupancy bitboard.
        misplaced_by_type: type byte -> bitboard of the misplaced tubes of that type.
    """
    misplaced = 0
    for mt in misplaced_by_type.values():
        misplaced |= mt
    fixed = occ & ~misplaced
    free = layout.real_mask & ~fixed
    live = accessible_mask(layout, fixed) & free
    admit = layout.admit
    deficit = 0
    for t, mt in misplaced_by_type.items():
        short = mt.bit_count() - (live & admit[t]).bit_count()
        if short > 0:
            deficit += short
    fill = must_fill_mask(layout, occ, misplaced_by_type)
    peel = unfillable_mask(layout, fixed, fill).bit_count() if fill else 0
    return max(deficit, peel)


def forced_full_mask(state: TaskState) -> int:
    """Holes that hold a tube in *every* goal state, by counting.

    A type with as many tubes as holes admitting it fills all of them; all tubes together,
    as many as holes admitting any type, fill all of those.
    """
    lay = state.layout
    counts: dict[int, int] = {}
    for b in state.cells:
        if b != _EMPTY_B:
            counts[b] = counts.get(b, 0) + 1
    out = 0
    union = 0
    for t, n in counts.items():
        holes = lay.admit[t] & lay.real_mask
        union |= holes
        if n >= holes.bit_count():
            out |= holes
    if union and sum(counts.values()) >= union.bit_count():
        out |= union
    return out


def end_fill_problem(state: TaskState, frozen: int) -> str:
    """Why the goal can never be reached because its full regions cannot be filled in any order
    (empty string if no proof).

    Let ``F`` be the holes full in every goal state (:func:`forced_full_mask`) and ``frozen``
    the tubes that never move (:func:`.frozen.frozen_mask`). Reverse-peel ``F`` with only the
    frozen tubes fixed (:func:`unfillable_mask`, the most open the end can be); a remainder
    ``S`` has every filter pattern of each of its holes blocked by another hole of ``S`` or a
    frozen tube. If some hole of ``S`` must receive a tube during the plan (it is empty, or
    its tube is misplaced and must leave), take the last move that fills a hole of ``S``:
    afterwards no hole of ``S`` empties (it would need a later fill), so at that placement
    every other hole of ``S`` is full and the destination is blocked -- a contradiction.
    Weight-map records only remove moves, so the proof holds with them too.

    Args:
        state: the state to check.
        frozen: bitboard of its frozen tubes.

    Returns:
        One line naming a hole that can never be filled, or "".
    """
    lay = state.layout
    forced = forced_full_mask(state)
    if not forced:
        return ""
    rest = unfillable_mask(lay, frozen, forced & ~frozen)
    if not rest:
        return ""
    admit = lay.admit
    need = 0
    for i in _bits(rest):
        b = state.cells[i]
        if b == _EMPTY_B or not admit[b] >> i & 1:
            need |= 1 << i
    if not need:
        return ""
    i = (need & -need).bit_length() - 1
    return (
        f"goal hole {lay.holes[i]} must end holding a tube but can never be filled: the tubes need "
        f"every hole admitting them, and each filter pattern around it holds another such hole "
        f"({rest.bit_count()} holes like it) or a tube that can never move"
    )


def _bits(x: int):  # type: ignore[no-untyped-def]
    while x:
        low = x & -x
        yield low.bit_length() - 1
        x ^= low
