"""Tubes that can never move and holes that can never be filled: cheap proofs of infeasibility.

The simple filters need one neighbour pattern of a hole entirely empty. Peel the occupied
holes: a tube is *peelable* if one of its patterns holds no tube that is still unpeeled;
repeat until nothing changes. What is left, the *frozen* set ``F``, can never move: every
pattern of a tube in ``F`` contains another tube of ``F``, so as long as all of ``F`` stands,
none of ``F`` can be picked, and nothing can be placed into a hole of ``F`` either, so by
induction over any sequence of legal moves ``F`` stands forever. Likewise an empty hole
whose every pattern contains a tube of ``F`` can never receive a tube (*dead* hole).

Consequences, each a proof that no sequence of legal moves reaches the goal (they hold
with any weight map too, which only removes moves):

- a frozen tube stands where its goal does not admit it;
- the tubes that can move do not fit into the *live* holes (neither frozen nor dead) that
  admit them (the same count as :func:`~tube_planner_daemon.task.search.capacity_problem`).

Peeling is a fixed point of :func:`~tube_planner_daemon.task.state.accessible_mask` on
bitboards, a few dozen shifts per layer. The layers themselves (how many rounds of removals
a tube is from being pickable) are returned by :func:`peel_layers` for guides.
"""

from __future__ import annotations

from tube_common.problem import ANY, TYPE_CHARS
from tube_planner_daemon.task.state import RackLayout, TaskState, accessible_mask

__all__ = ["dead_mask", "frozen_mask", "frozen_problem", "peel_layers"]

_EMPTY_B = ord(".")


def peel_layers(layout: RackLayout, occ: int) -> tuple[tuple[int, ...], int]:
    """Peel the occupied holes of ``occ`` layer by layer.

    Args:
        layout: the racks.
        occ: occupancy bitboard.

    Returns:
        ``(layers, frozen)``: ``layers[k]`` is the bitboard of tubes that become pickable once
        the tubes of all earlier layers are gone (``layers[0]``: pickable now); ``frozen`` is
        the bitboard of tubes in no layer (they can never move).
    """
    rest = occ & layout.real_mask
    layers = []
    while rest:
        layer = accessible_mask(layout, rest) & rest
        if not layer:
            break
        layers.append(layer)
        rest &= ~layer
    return tuple(layers), rest


def frozen_mask(layout: RackLayout, occ: int) -> int:
    """Bitboard of the tubes of ``occ`` that can never be picked, whatever moves are made."""
    return peel_layers(layout, occ)[1]


def dead_mask(layout: RackLayout, occ: int, frozen: int) -> int:
    """Bitboard of the empty holes of ``occ`` that can never receive a tube, given ``frozen``.

    A hole is dead when every filter pattern around it contains a frozen tube.
    """
    return layout.real_mask & ~occ & ~accessible_mask(layout, frozen)


def frozen_problem(state: TaskState) -> str:
    """Why the goal can never be reached because of frozen tubes (empty string if no proof).

    Args:
        state: the state to check.

    Returns:
        One line naming a frozen misplaced tube (and how many there are), or the type that
        does not fit into the live holes; empty if neither argument applies.
    """
    lay = state.layout
    occ = state.occupancy
    frozen = frozen_mask(lay, occ)
    if not frozen:
        return ""
    admit = lay.admit
    stuck = [i for i in _bits(frozen) if not admit[state.cells[i]] >> i & 1]
    if stuck:
        i = stuck[0]
        more = f" ({len(stuck)} misplaced tubes are frozen, {frozen.bit_count()} tubes in all)"
        return (
            f"tube '{chr(state.cells[i])}' at {lay.holes[i]} can never be picked: every filter pattern "
            f"around it holds a tube that can never move{more}"
        )
    live = lay.real_mask & ~frozen & ~dead_mask(lay, occ, frozen)
    counts = {t: 0 for t in TYPE_CHARS}
    for i in _bits(occ & ~frozen):
        counts[chr(state.cells[i])] += 1
    own = {t: 0 for t in TYPE_CHARS}
    star = 0
    for i in _bits(live):
        g = lay.goal_at(i)
        if g == ANY:
            star += 1
        elif g in own:
            own[g] += 1
    for t in TYPE_CHARS:
        if counts[t] > own[t] + star:
            return (
                f"type '{t}': {counts[t]} movable tubes but only {own[t] + star} holes admitting it can "
                f"ever be reached ({frozen.bit_count()} tubes can never move)"
            )
    over = sum(counts[t] - own[t] for t in TYPE_CHARS if counts[t] > own[t])
    if over > star:
        return (
            f"the movable tubes need {over} of the {star} '*' holes that can ever be reached "
            f"({frozen.bit_count()} tubes can never move)"
        )
    return ""


def _bits(x: int):  # type: ignore[no-untyped-def]
    while x:
        low = x & -x
        yield low.bit_length() - 1
        x ^= low
