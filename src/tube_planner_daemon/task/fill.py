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
where its goal admits it now: at least one move more than the misplaced count. The search's
guide counts these holes, so that hill-climbing fills goal regions from the inside out
instead of walling in their last holes.
"""

from __future__ import annotations

from tube_planner_daemon.task.state import RackLayout, accessible_mask

__all__ = ["must_fill_mask", "unfillable_mask"]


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
