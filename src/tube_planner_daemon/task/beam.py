"""A compiled beam search over the states of one rack: a first plan for crowded racks.

Round 12 (``docs/task_planner.md``). One rack of at most 64 holes as one 64-bit board per tube
type (numba, no padding): the six filter patterns of all holes at once are eight shifted copies
of the empty holes (holes off the rack count as empty) and a dozen ANDs, as
:func:`.state.accessible_mask` does on the padded grid. One layer per move: every child of every
state kept (the filters of the spec; the weight map is not known here, so the caller does not
use this with records), children already seen in an earlier layer or in this one dropped by a
64-bit fingerprint, and the ``width`` best kept by the fast mode's level guide (misplaced tubes,
plus per misplaced tube 0 / 1 / 2 as it can be picked now / once the pickable tubes are gone /
neither, plus the same level of each type's best empty goal hole), ties at random (seeded). The
first child with every tube admitted ends the search, so the plan has as many moves as layers.

It is incomplete (a spent budget or an empty layer proves nothing) and gives no optimality; the
fast mode uses its plan as the one the other stages must beat. When it finds no plan,
:func:`beam_search` also returns the moves to its *nearest* states (the fewest tubes misplaced,
then the best guide, then the shallowest), and may stop once the fewest misplaced has not fallen
for ``stall`` layers: on crowded racks :mod:`.build` starts from them (round 15: on the 40-tube
benchmark rack 2 the beam ends with one tube misplaced that it cannot finish, and building from
there reaches the goal in under a second). About 0.12–0.16 µs per child kept (round 16: the
filters as shifts with edge masks, the children written in place and the per-layer table emptied
entry by entry, 2.5–3x round 12's kernels with the same results); the first call in a process
loads the compiled code from numba's cache (or compiles it, 5 s).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from numba import int64, njit, uint64

from tube_common.errors import StateError
from tube_planner_daemon.task.state import TaskState

__all__ = ["BeamOutcome", "beam_plan", "beam_search", "beam_supported", "hold_plan", "warm_up"]

_EMPTY_B = ord(".")

def masks(R, C):
    """The board constants of an ``R`` x ``C`` rack for :func:`acc`: every hole, the row stride,
    and the holes of the top row, the bottom row, the left and the right column."""
    top = bot = left = right = 0
    for c in range(C):
        top |= 1 << c
        bot |= 1 << ((R - 1) * C + c)
    for r in range(R):
        left |= 1 << (r * C)
        right |= 1 << (r * C + C - 1)
    return (np.uint64((1 << (R * C)) - 1), np.int64(C), np.uint64(top), np.uint64(bot), np.uint64(left),
            np.uint64(right))


@njit(cache=True, inline="always")
def acc(occ, ALL, C, top, bot, left, right):
    """The holes that pass one of the six filter patterns: bit ``i`` of ``nX`` says that hole
    ``i``'s neighbour ``X`` is empty or off the rack (the neighbour above hole ``i`` is ``i - C``)."""
    E = ~occ & ALL
    nU = ((E << uint64(C)) & ALL) | top
    nD = (E >> uint64(C)) | bot
    nL = ((E << uint64(1)) & ~left & ALL) | left
    nR = ((E >> uint64(1)) & ~right) | right
    nUL = ((E << uint64(C + 1)) & ~left & ALL) | left | top
    nUR = ((E << uint64(C - 1)) & ~right & ALL) | right | top
    nDL = ((E >> uint64(C - 1)) & ~left) | left | bot
    nDR = ((E >> uint64(C + 1)) & ~right) | right | bot
    up = nUL & nU & nUR
    lo = nDL & nD & nDR
    return ((nU & nD) | (nL & nR) | (up & nL & nDL) | (up & nR & nDR)
            | (nUL & nL & lo) | (nUR & nR & lo)) & ALL


@njit(cache=True, inline="always")
def popcount(x):
    x = x - ((x >> uint64(1)) & uint64(0x5555555555555555))
    x = (x & uint64(0x3333333333333333)) + ((x >> uint64(2)) & uint64(0x3333333333333333))
    x = (x + (x >> uint64(4))) & uint64(0x0F0F0F0F0F0F0F0F)
    return int64((x * uint64(0x0101010101010101)) >> uint64(56))


@njit(cache=True, inline="always")
def lowbit_index(x):
    return popcount((x & (~x + uint64(1))) - uint64(1))


@njit(cache=True, inline="always")
def mix(h, v):
    """One step of the 64-bit fingerprint of a state's boards (FNV-style, with a shift)."""
    h ^= v
    h *= uint64(1099511628211)
    return h ^ (h >> uint64(29))


FP_SEED = 1469598103934665603


@njit(cache=True)
def fingerprint(T):
    h = uint64(FP_SEED)
    for k in range(T.shape[0]):
        h = mix(h, T[k])
    return h | uint64(1)


@njit(cache=True)
def probe(table, h, insert):
    """Whether fingerprint ``h`` is in the open-addressing ``table``; if not and ``insert``, add it."""
    m = uint64(table.shape[0] - 1)
    i = h & m
    while True:
        v = table[i]
        if v == h:
            return True
        if v == 0:
            if insert:
                table[i] = h
            return False
        i = (i + uint64(1)) & m


@njit(cache=True)
def visit(table, h):
    """Insert ``h``; True if it was new."""
    return not probe(table, h, True)


@njit(cache=True)
def seen(table, h):
    return probe(table, h, False)


@njit(cache=True)
def insert_all(table, hashes):
    for i in range(hashes.shape[0]):
        visit(table, hashes[i])


@njit(cache=True)
def forget_all(table, hashes):
    """Empty ``table`` again after only ``hashes`` were inserted (cheaper than clearing it all)."""
    m = uint64(table.shape[0] - 1)
    for j in range(hashes.shape[0]):
        i = hashes[j] & m
        while table[i] != 0:
            table[i] = 0
            i = (i + uint64(1)) & m


@njit(cache=True, inline="always")
def guide(ch, n, A, occ, ALL, C, top, bot, left, right):
    """The level guide of state ``ch[n]`` (its occupancy ``occ``) and its misplaced count (two
    peel layers; :func:`deep_guide` for more)."""
    K = ch.shape[1]
    a0 = acc(occ, ALL, C, top, bot, left, right)
    pick0 = occ & a0
    a1 = acc(occ & ~pick0, ALL, C, top, bot, left, right)
    M = uint64(0)
    g = 0
    for k in range(K):
        mk = ch[n, k] & ~A[k]
        if mk:
            M |= mk
            EA = A[k] & ~occ  # this type's empty goal holes: 0 / 1 / 2 as the best is open now / later / neither
            if not EA & a0:
                g += 1 if EA & a1 else 2
    mis = popcount(M)
    g += mis + popcount(M & ~a0) + popcount(M & ~a1)
    return mis, g


@njit(cache=True, inline="always")
def deep_guide(ch, n, A, occ, ALL, C, top, bot, left, right, levels, buf):
    """:func:`guide` with ``levels`` peel layers instead of 2 (round 18): layer ``j`` holds the holes
    open once the tubes open in layers ``< j`` are gone (``buf[j]``). Per misplaced tube 1 plus
    the number of layers it is not open in (0 .. ``levels``), per type with a misplaced tube the
    first layer in which one of its empty goal holes is open (``levels`` if none). With 2 layers it
    is :func:`guide`."""
    K = ch.shape[1]
    rest = occ
    for j in range(levels):
        a = acc(rest, ALL, C, top, bot, left, right)
        buf[j] = a
        rest &= ~a
    M = uint64(0)
    g = 0
    for k in range(K):
        mk = ch[n, k] & ~A[k]
        if mk:
            M |= mk
            EA = A[k] & ~occ
            c = levels
            for j in range(levels):
                if EA & buf[j]:
                    c = j
                    break
            g += c
    mis = popcount(M)
    g += mis
    for j in range(levels):
        g += popcount(M & ~buf[j])
    return mis, g


@njit(cache=True, inline="always")
def hold_guide(ch, n, L, Wm, occ, ALL, C, top, bot, left, right):
    """For a *held* goal (:func:`hold_plan`; ``L[k]``: holes that must end holding type ``k``,
    ``Wm[k]``: holes of which one must end holding type ``k``): the guide of state ``ch[n]`` and
    how many of those holes it lacks (the locked holes not holding their type, plus 1 if no wanted
    hole holds its). Per lacking hole: 1, 1 more if it is full (the tube must leave first), 1 more
    if its filter patterns are closed; per type with a lacking hole: 0 / 1 / 2 as a tube of it that
    is free to leave can be picked now / once the pickable tubes are gone / neither."""
    K = ch.shape[1]
    a0 = acc(occ, ALL, C, top, bot, left, right)
    pick0 = occ & a0
    a1 = acc(occ & ~pick0, ALL, C, top, bot, left, right)
    met = False
    for k in range(K):
        if ch[n, k] & Wm[k]:
            met = True
    lack = 0
    g = 0
    best_w = 1 << 20
    for k in range(K):
        need = L[k] & ~ch[n, k]
        free_k = ch[n, k] & ~L[k]
        src = 0 if free_k & pick0 else (1 if free_k & a1 else 2)
        if need:
            c = popcount(need)
            lack += c
            g += c + popcount(need & occ) + popcount(need & ~a0) + src
        if not met:
            wk = Wm[k] & ~ch[n, k]
            while wk:
                h = lowbit_index(wk)
                hb = uint64(1) << uint64(h)
                wk &= ~hb
                cost = 1 + (1 if hb & occ else 0) + (0 if hb & a0 else 1) + src
                if cost < best_w:
                    best_w = cost
    if not met:
        lack += 1
        g += best_w
    return lack, g


@njit(cache=True)
def expand(beam, A, ALL, C, top, bot, left, right, table, layer_table, cap):
    """Every child of every state of ``beam`` not in ``table`` (the states kept so far), each once:
    the children's boards, fingerprints, parents, moves, guides and misplaced counts.
    ``layer_table`` must be empty; it is empty again on return."""
    return children(beam, A, A, False, ALL, C, top, bot, left, right, table, layer_table, cap, 2)


@njit(cache=True)
def expand_hold(beam, L, Wm, ALL, C, top, bot, left, right, table, layer_table, cap):
    """:func:`expand` for a held goal (:func:`hold_guide`): the last array counts the holes lacking."""
    return children(beam, L, Wm, True, ALL, C, top, bot, left, right, table, layer_table, cap, 2)


@njit(cache=True)
def children(beam, A, Wm, hold, ALL, C, top, bot, left, right, table, layer_table, cap, levels):
    """:func:`expand` (``hold`` False: the problem's goal, ``A[k]`` the holes admitting type ``k``;
    the guide with ``levels`` peel layers) and :func:`expand_hold` (``hold`` True: ``A`` and ``Wm``
    are ``L`` and ``Wm`` of :func:`hold_guide`)."""
    nbeam, K = beam.shape
    ch = np.empty((cap, K), np.uint64)
    hs = np.empty(cap, np.uint64)
    par = np.empty(cap, np.int32)
    mv = np.empty((cap, 2), np.int16)
    score = np.empty(cap, np.int32)
    mis_out = np.empty(cap, np.int32)
    buf = np.empty(max(levels, 1), np.uint64)
    n = 0
    for i in range(nbeam):
        occ = uint64(0)
        for k in range(K):
            occ |= beam[i, k]
        picks = occ & acc(occ, ALL, C, top, bot, left, right)
        while picks:
            s = lowbit_index(picks)
            sb = uint64(1) << uint64(s)
            picks &= ~sb
            occ_s = occ & ~sb
            dsts = acc(occ_s, ALL, C, top, bot, left, right) & ~occ_s & ~sb & ALL
            ks_t = 0
            for k in range(K):
                if beam[i, k] & sb:
                    ks_t = k
            while dsts:
                d = lowbit_index(dsts)
                db = uint64(1) << uint64(d)
                dsts &= ~db
                if n >= cap:
                    continue
                h = uint64(FP_SEED)
                for k in range(K):
                    v = beam[i, k]
                    if k == ks_t:
                        v = (v & ~sb) | db
                    ch[n, k] = v
                    h = mix(h, v)
                h |= uint64(1)
                if seen(table, h) or not visit(layer_table, h):
                    continue
                if hold:
                    mis, g = hold_guide(ch, n, A, Wm, occ_s | db, ALL, C, top, bot, left, right)
                else:
                    if levels == 2:
                        mis, g = guide(ch, n, A, occ_s | db, ALL, C, top, bot, left, right)
                    else:
                        mis, g = deep_guide(ch, n, A, occ_s | db, ALL, C, top, bot, left, right, levels, buf)
                hs[n] = h
                par[n] = i
                mv[n, 0] = s
                mv[n, 1] = d
                score[n] = g
                mis_out[n] = mis
                n += 1
    forget_all(layer_table, hs[:n])
    return ch[:n], hs[:n], par[:n], mv[:n], score[:n], mis_out[:n]


@njit(cache=True)
def select(score, W, seed):
    """Indices of the W best scores; ties broken at random."""
    n = score.shape[0]
    if n <= W:
        return np.arange(n)
    mx = score.max() + 1
    cnt = np.zeros(mx + 1, np.int64)
    for i in range(n):
        cnt[score[i]] += 1
    acc_ = 0
    thr = 0
    for v in range(mx + 1):
        if acc_ + cnt[v] >= W:
            thr = v
            break
        acc_ += cnt[v]
    need = W - acc_
    np.random.seed(seed)
    ties = np.empty(cnt[thr], np.int64)
    t = 0
    res = np.empty(W, np.int64)
    r = 0
    for i in range(n):
        if score[i] < thr:
            res[r] = i
            r += 1
        elif score[i] == thr:
            ties[t] = i
            t += 1
    np.random.shuffle(ties)
    for j in range(need):
        res[r] = ties[j]
        r += 1
    return res




def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel: ``make setup`` calls it once, and
    :func:`beam_search` once per process before its clock starts (loading takes 0.4-0.5 s, which
    would otherwise come out of the first search's budget: round 16)."""
    global _loaded
    _loaded = True
    _search(("12.", "21.", "..."), ("21.", "12.", "..."), 50, 10, 0, 5.0)


_loaded = False  #: whether this process has loaded the kernels (warm_up)


def beam_supported(start: TaskState) -> bool:
    """One rack of at most 64 holes."""
    return len(start.layout.names) == 1 and start.layout.shapes[0][0] * start.layout.shapes[0][1] <= 64


Pairs = list[tuple[int, int]]


@dataclass(frozen=True)
class BeamOutcome:
    """What :func:`beam_search` found: ``plan`` (padded ``(source, destination)`` pairs) or None,
    and without a plan the moves from the start to its nearest states, best first (``near``),
    with the number of tubes each leaves misplaced (``near_misplaced``)."""

    plan: Pairs | None
    near: tuple[Pairs, ...] = ()
    near_misplaced: int | None = None


def beam_plan(start: TaskState, *, width: int, timeout_s: float, seed: int = 0,
              max_depth: int = 400, levels: int = 2) -> Pairs | None:
    """A plan from ``start`` as padded ``(source, destination)`` pairs, or None (budget spent,
    ``max_depth`` layers, or no child left). ``start`` must pass :func:`beam_supported`."""
    return beam_search(start, width=width, timeout_s=timeout_s, seed=seed, max_depth=max_depth, levels=levels).plan


def beam_search(start: TaskState, *, width: int, timeout_s: float, seed: int = 0, max_depth: int = 400,
                keep: int = 0, stall: int | None = None, poll: Callable[[], bool] | None = None,
                levels: int = 2) -> BeamOutcome:
    """:func:`beam_plan` that also keeps, when it finds no plan, the moves to its ``keep``
    nearest states (see the module docstring), and stops once the fewest misplaced tubes of a
    layer has not fallen for ``stall`` layers (None: never), or when ``poll()``, called after
    every layer, returns True. ``levels``: peel layers of the guide (:func:`deep_guide`; 2, the
    fast mode's guide, to 8)."""
    if not 1 <= levels <= 8:
        raise StateError(f"beam_search: levels {levels} outside 1..8")
    lay = start.layout
    if not beam_supported(start):
        raise StateError("beam_plan: one rack of at most 64 holes only")
    if start.is_solved():
        return BeamOutcome([])
    if not _loaded:
        warm_up()
    rows = start.to_rows()[lay.names[0]]
    plan, near, near_m = _search(rows, lay.goals[0], width, max_depth, seed, timeout_s, keep=keep, stall=stall,
                                 poll=poll, levels=levels)
    if plan is not None:
        return BeamOutcome(_padded(lay, plan))
    return BeamOutcome(None, tuple(_padded(lay, m) for m in near), near_m)


def _padded(lay, moves: list[tuple[tuple[int, int], tuple[int, int]]]) -> Pairs:
    """``((row, col), (row, col))`` moves on the layout's only rack as padded ``(source, destination)`` pairs."""
    base, stride = lay.bases[0], lay.stride
    pad = lambda rc: base + (rc[0] + 1) * stride + rc[1] + 1  # noqa: E731
    return [(pad(s), pad(d)) for s, d in moves]


def hold_plan(start: TaskState, keep: Mapping[int, int], any_of: Sequence[tuple[int, int]], *, width: int,
              max_depth: int, timeout_s: float, seed: int = 0) -> Pairs | None:
    """Moves (padded ``(source, destination)`` pairs) after which every hole of ``keep`` holds
    its type and at least one ``(hole, type)`` of ``any_of`` holds (padded holes, type bytes):
    :class:`.sat.HoldGoal`'s goal with ``keep`` and ``any_of`` only, as :mod:`.build` asks it, by
    the beam with :func:`hold_guide` (round 17). None: not found within ``max_depth`` layers or
    ``timeout_s`` (that proves nothing), or a type that has no tube. ``start`` must pass
    :func:`beam_supported`."""
    lay = start.layout
    if not beam_supported(start):
        raise StateError("hold_plan: one rack of at most 64 holes only")
    if not any_of:
        raise StateError("hold_plan: any_of must name at least one (hole, type)")
    if not _loaded:
        warm_up()
    (R, C), base, stride = lay.shapes[0], lay.bases[0], lay.stride
    bit = lambda p: ((p - base) // stride - 1) * C + (p - base) % stride - 1  # noqa: E731
    types = sorted({b for b in start.cells if b != _EMPTY_B})
    K = len(types)
    T0, L, Wm = (np.zeros(K, np.uint64) for _ in range(3))
    for p in range(len(start.cells)):
        b = start.cells[p]
        if lay.holes[p] is not None and b != _EMPTY_B:
            T0[types.index(b)] |= np.uint64(1 << bit(p))
    for masks_, holes in ((L, keep.items()), (Wm, any_of)):
        for p, t in holes:
            if not 0 <= p < len(lay.holes) or lay.holes[p] is None:
                raise StateError(f"hold_plan: goal hole {p} is not a hole of the rack")
            if t in types:
                masks_[types.index(t)] |= np.uint64(1 << bit(p))
            elif masks_ is L:
                return None  # no tube of that type to keep there
    if not Wm.any():
        return None  # no tube of any wanted type
    if all(int(T0[k]) & int(L[k]) == int(L[k]) for k in range(K)) and any(int(T0[k]) & int(Wm[k]) for k in range(K)):
        return []
    plan, _, _ = _layers(T0, L, Wm, True, R, C, width, max_depth, seed, timeout_s)
    return None if plan is None else _padded(lay, plan)


def _moves_to(layers: list, j: int, mv: np.ndarray, par: np.ndarray, C: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """The moves to child ``j`` of the layer after ``layers`` (each layer: the kept states'
    parents and moves), as ((row, col), (row, col)) pairs."""
    moves = [(int(mv[j, 0]), int(mv[j, 1]))]
    p = int(par[j])
    for lpar, lmv in reversed(layers):
        moves.append((int(lmv[p, 0]), int(lmv[p, 1])))
        p = int(lpar[p])
    moves.reverse()
    return [((s // C, s % C), (d // C, d % C)) for s, d in moves]


def _search(rows, goal, W, max_depth, seed, timeout_s, *, keep=0, stall=None, poll=None, levels=2):
    """``(plan or None, moves to the nearest states, their misplaced count)``, moves as
    ((row, col), (row, col)) pairs."""
    R, C = len(rows), len(rows[0])
    types = sorted({ch for row in rows for ch in row if ch != "."})
    K = len(types)
    T0 = np.zeros(K, np.uint64)
    A = np.zeros(K, np.uint64)
    for r in range(R):
        for c in range(C):
            b = np.uint64(1 << (r * C + c))
            ch = rows[r][c]
            if ch != ".":
                T0[types.index(ch)] |= b
            g = goal[r][c]
            for k, t in enumerate(types):
                if g == "*" or g == t:
                    A[k] |= b
    return _layers(T0, A, A, False, R, C, W, max_depth, seed, timeout_s, keep=keep, stall=stall, poll=poll,
                   levels=levels)


def _layers(T0, A, Wm, hold, R, C, W, max_depth, seed, timeout_s, *, keep=0, stall=None, poll=None, levels=2):
    """:func:`_search` on boards: ``T0[k]`` the holes of type ``k`` at the start, ``A``, ``Wm`` and
    ``levels`` as :func:`children` takes them."""
    board = masks(R, C)
    deadline = time.monotonic() + timeout_s
    cap = W * 256
    table = np.zeros(1 << max(16, int(np.ceil(np.log2(W * max_depth + 1))) + 1), np.uint64)
    layer_table = np.zeros(1 << (int(np.ceil(np.log2(cap))) + 1), np.uint64)
    visit(table, np.uint64(fingerprint(T0)))
    beam = T0[None, :].copy()
    layers: list = []
    nearest: list = []  # (score, depth, index, moves, parents) of the states with the fewest misplaced so far
    fewest, fewest_at = 1 << 30, 0
    for depth in range(max_depth):
        ch, hs, par, mv, score, mis = children(beam, A, Wm, hold, *board, table, layer_table, cap, levels)
        if ch.shape[0] == 0:
            break
        done = np.nonzero(mis == 0)[0]
        if done.size:
            return _moves_to(layers, int(done[0]), mv, par, C), [], None
        m = int(mis.min())
        if m < fewest:
            fewest, fewest_at, nearest = m, depth, []
        if keep and m == fewest:
            at = np.nonzero(mis == m)[0]
            for j in at[np.argsort(score[at], kind="stable")][:keep]:
                nearest.append((int(score[j]), depth, int(j), mv, par))  # the moves are made at the end
            nearest.sort(key=lambda e: (e[0], e[1]))
            del nearest[keep:]
        sel = select(score, W, seed * 1000003 + depth)
        beam = ch[sel]
        insert_all(table, hs[sel])
        layers.append((par[sel], mv[sel]))
        if time.monotonic() > deadline or (stall is not None and depth - fewest_at > stall):
            break
        if poll is not None and poll():
            break
    # a state kept from layer ``depth`` has its parent among the states kept from the layer before
    return None, [_moves_to(layers[:d], j, mv, par, C) for _, d, j, mv, par in nearest], (fewest if nearest else None)
