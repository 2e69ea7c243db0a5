"""A stronger admissible lower bound on the plan length: correctly standing tubes that must move.

The plan format's ``lower_bound`` is the number of misplaced tubes ``m``: each of them
moves at least once. A tube standing *right* at the start that moves at all costs at least
one more move, so ``m + |T|`` is a lower bound for every plan that moves the right tubes
``T``. Which right tubes must move follows from the pick filter: a misplaced tube ``X``
that cannot be picked now can be picked only when one of its filter patterns is entirely
empty, and a pattern holding right tubes ``R_p`` is empty only after every tube of ``R_p``
has moved (misplaced tubes in the pattern move anyway, so they cost nothing extra). So
every plan moves a set ``T`` that contains, for each such ``X``, some ``R_p`` of one of
its patterns; the smallest such ``T`` (an exact hitting search, :func:`blocker_bound`)
gives ``m + |T|``, and the proof only uses the start state, so it holds with any weight
map (records only remove moves).

The fast mode uses it to stop refining once a plan reaches it and to claim ``optimal``
where a plan is exactly that long; ``bench/task_planner.py`` reports plan lengths against
it as well as against ``m``.
"""

from __future__ import annotations

from tube_planner_daemon.task.state import TaskState, _bits, accessible_mask, occupancy_and_right, pattern_masks

__all__ = ["blocker_bound", "blocker_constraints", "home_constraints", "plan_lower_bound"]

_MAX_NODES = 20_000  #: branch-and-bound nodes before the bound settles for what it proved


def blocker_constraints(state: TaskState) -> list[tuple[int, ...]]:
    """Per misplaced tube that cannot be picked now and whose every filter pattern holds a
    right tube: the bitboards ``R_p`` of the right tubes in each of its patterns.

    Some plan-wide set of moved right tubes must contain one ``R_p`` of every entry.
    """
    lay = state.layout
    cells = state.cells
    occ, right = occupancy_and_right(lay, cells)
    blocked = occ & ~right & ~accessible_mask(lay, occ)
    out: list[tuple[int, ...]] = []
    while blocked:
        low = blocked & -blocked
        blocked ^= low
        x = low.bit_length() - 1
        options = [m & right for m in pattern_masks(lay, x)]
        if all(options):
            out.append(tuple(sorted(set(options), key=lambda o: (o.bit_count(), o))))
    return out


def home_constraints(state: TaskState) -> list[tuple[int, tuple[tuple[int, ...], ...], int]]:
    """Per tube type with misplaced tubes: ``(K, options per candidate hole, bonus mask)``.

    The ``K`` misplaced tubes of a type end in ``K`` distinct holes admitting it, each filled
    at a time when one of its filter patterns was empty: so every right tube of that
    pattern has moved. Candidate holes are the empty ones and those of misplaced tubes (of
    other types); a moved right tube of *another* type standing in a hole admitting this
    type (``bonus mask``) can free one more (a moved right tube of the same type needs a
    hole itself, so it frees none net). Holes with an empty-of-right-tubes pattern are
    free; only types with fewer free holes than misplaced tubes give a constraint
    ``(K - free, options of the other candidates, bonus)``.
    """
    lay = state.layout
    cells = state.cells
    admit = lay.admit
    occ, right = occupancy_and_right(lay, cells)
    count: dict[int, int] = {}
    for i in _bits(occ & ~right):
        count[cells[i]] = count.get(cells[i], 0) + 1
    out = []
    for t, k in sorted(count.items()):
        cand = admit[t] & lay.real_mask & ~right
        free = 0
        others = []
        for h in _bits(cand):
            options = [m & right for m in pattern_masks(lay, h)]
            if not all(options):
                free += 1
            else:
                others.append(tuple(sorted(set(options), key=lambda o: (o.bit_count(), o))))
        if free < k:
            bonus = 0
            for i in _bits(right & admit[t]):
                if cells[i] != t:
                    bonus |= 1 << i
            out.append((k - free, tuple(others), bonus))
    return out


def blocker_bound(state: TaskState, max_nodes: int = _MAX_NODES) -> int:
    """Fewest right tubes that every plan from ``state`` must move (a lower bound on the
    extra moves beyond the misplaced count).

    Exact branch and bound over the pick constraints (:func:`blocker_constraints`: one
    pattern of each walled-in misplaced tube cleared) and the home constraints
    (:func:`home_constraints`: enough holes per type opened): take a constraint not yet
    met, branch on which pattern of which hole gets cleared. If ``max_nodes`` are spent
    before the search closes, the largest size proved insufficient plus one is returned
    (still a valid lower bound).
    """
    # every constraint as (needed, options per hole, bonus mask): met when the holes with an
    # option inside the chosen set, plus the chosen tubes in the bonus mask, reach `needed`
    cons: list[tuple[int, tuple[tuple[int, ...], ...], int]] = [
        (1, (opts,), 0) for opts in blocker_constraints(state)
    ]
    cons += home_constraints(state)
    if not cons:
        return 0
    nodes = 0

    def deficit(c: tuple[int, tuple[tuple[int, ...], ...], int], chosen: int) -> int:
        need, holes, bonus = c
        n = (chosen & bonus).bit_count()
        for opts in holes:
            if any(o & ~chosen == 0 for o in opts):
                n += 1
        return need - n

    def feasible(chosen: int, k: int) -> bool:
        """True if some superset of ``chosen`` with at most ``k`` tubes meets every constraint."""
        nonlocal nodes
        nodes += 1
        if nodes > max_nodes:
            raise _Spent
        if chosen.bit_count() > k:
            return False
        pending = None
        for c in cons:
            if deficit(c, chosen) > 0:
                branches = sum(len(opts) for opts in c[1])
                if pending is None or branches < pending[0]:
                    pending = (branches, c)
        if pending is None:
            return True
        need, holes, bonus = pending[1]
        tried = set()
        for opts in holes:
            if any(o & ~chosen == 0 for o in opts):
                continue
            for o in opts:
                nxt = chosen | o
                if nxt in tried or nxt.bit_count() > k:
                    continue
                tried.add(nxt)
                if feasible(nxt, k):
                    return True
        for i in _bits(bonus & ~chosen):
            nxt = chosen | (1 << i)
            if nxt not in tried and nxt.bit_count() <= k:
                tried.add(nxt)
                if feasible(nxt, k):
                    return True
        return False

    k = 0
    proved = -1  # sizes up to `proved` are known to be insufficient
    try:
        while not feasible(0, k):
            proved = k
            k += 1
    except _Spent:
        return proved + 1
    return k



def plan_lower_bound(state: TaskState) -> int:
    """Admissible lower bound on the number of moves of any plan: the misplaced count plus
    :func:`blocker_bound` (0 when solved)."""
    m = state.misplaced()
    return m + blocker_bound(state) if m else 0


class _Spent(Exception):
    """Node budget of the branch and bound spent (internal)."""
