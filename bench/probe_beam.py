"""Probe (docs/task_planner.md, round 12): a compiled beam search over single-rack states.

Not used by the planner yet. A beam search over rack states (width ``W``, one layer per move,
children deduplicated against every state kept so far by a 64-bit fingerprint), written with
numba on 64-bit boards (one per tube type; racks of at most 64 holes): the six filters of
all holes are a dozen shifts and ANDs, as in ``task/state.py``. Children are ranked by one of two
guides, both after the fast mode's (``task/search.py``): mode 0, misplaced tubes plus per
misplaced tube 0 / 1 / 2 as it can be picked now / once the pickable tubes are gone / neither,
plus the same level of each type's best empty goal hole; mode 1, misplaced tubes plus, per
misplaced tube that cannot be picked, the tubes in its cheapest pattern (those that cannot be
picked thrice), plus that cost of each type's cheapest empty goal hole. Ties at random (seeded).

For each seeded instance of ``bench/task_planner.py`` (one 5x10 rack) it runs the fast mode
(``plan_task``, 10 s) and the beam at each ``--widths`` entry (``W:mode``), replays every beam plan
against the package's filters (``is_legal``) and prints one line per instance and the medians.

Usage:
    .venv/bin/python bench/probe_beam.py --sizes 30,35 --widths 500:0,2000:0,2000:1 --timeout 5
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import time

import numpy as np
from numba import int64, njit, uint64

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from task_planner import SHAPES, single_rack  # noqa: E402

from tube_common.plan import HoleRef  # noqa: E402
from tube_planner_daemon.task import TaskState, plan_task  # noqa: E402
from tube_planner_daemon.task.state import TaskMove, is_legal  # noqa: E402

DIRS = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]  # U D L R UL UR DL DR


def masks(R, C):
    N = R * C
    ALL = (1 << N) - 1
    valid = np.zeros(8, np.uint64)
    out = np.zeros(8, np.uint64)
    ks = np.zeros(8, np.int64)
    for j, (dr, dc) in enumerate(DIRS):
        v = 0
        for r in range(R):
            for c in range(C):
                if 0 <= r + dr < R and 0 <= c + dc < C:
                    v |= 1 << (r * C + c)
        valid[j] = v
        out[j] = ALL & ~v
        ks[j] = dr * C + dc
    return np.uint64(ALL), valid, out, ks


@njit(cache=True, inline="always")
def nbr(E, j, ALL, valid, out, ks):
    k = ks[j]
    if k > 0:
        return ((E >> uint64(k)) & valid[j]) | out[j]
    return (((E << uint64(-k)) & ALL) & valid[j]) | out[j]


@njit(cache=True)
def acc(occ, ALL, valid, out, ks):
    E = ~occ & ALL
    nU = nbr(E, 0, ALL, valid, out, ks); nD = nbr(E, 1, ALL, valid, out, ks)
    nL = nbr(E, 2, ALL, valid, out, ks); nR = nbr(E, 3, ALL, valid, out, ks)
    nUL = nbr(E, 4, ALL, valid, out, ks); nUR = nbr(E, 5, ALL, valid, out, ks)
    nDL = nbr(E, 6, ALL, valid, out, ks); nDR = nbr(E, 7, ALL, valid, out, ks)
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


def pattern_table(R, C):
    """P[h, p]: the holes of pattern p around hole h (inside the rack)."""
    pats = [[(-1, 0), (1, 0)], [(0, -1), (0, 1)],
            [(-1, -1), (-1, 0), (-1, 1), (0, -1), (1, -1)], [(-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1)],
            [(-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)], [(-1, 1), (0, 1), (1, -1), (1, 0), (1, 1)]]
    P = np.zeros((R * C, 6), np.uint64)
    for r in range(R):
        for c in range(C):
            for j, pat in enumerate(pats):
                m = 0
                for dr, dc in pat:
                    if 0 <= r + dr < R and 0 <= c + dc < C:
                        m |= 1 << ((r + dr) * C + c + dc)
                P[r * C + c, j] = m
    return P


@njit(cache=True)
def dig_cost(h, P, occ, pick):
    best = 99
    for j in range(6):
        m = P[h, j] & occ
        c = popcount(m & pick) + 3 * popcount(m & ~pick)
        if c < best:
            best = c
    return best


@njit(cache=True)
def guide2(T, A, occ, P, ALL, valid, out, ks):
    K = T.shape[0]
    a0 = acc(occ, ALL, valid, out, ks)
    pick = occ & a0
    g = 0
    mis = 0
    for k in range(K):
        mk = T[k] & ~A[k]
        if mk:
            EA = A[k] & ~occ
            bestp = 99
            while EA:
                e = lowbit_index(EA)
                EA &= EA - uint64(1)
                c = dig_cost(e, P, occ, pick)
                if c < bestp:
                    bestp = c
            g += bestp if bestp < 99 else 6
            while mk:
                t = lowbit_index(mk)
                mk &= mk - uint64(1)
                mis += 1
                if not (pick >> uint64(t)) & uint64(1):
                    g += dig_cost(t, P, occ, pick)
    return mis, g + mis


@njit(cache=True, inline="always")
def lowbit_index(x):
    return popcount((x & (~x + uint64(1))) - uint64(1))


@njit(cache=True)
def fingerprint(T):
    h = uint64(1469598103934665603)
    for k in range(T.shape[0]):
        h ^= T[k]
        h *= uint64(1099511628211)
        h ^= h >> uint64(29)
    return h | uint64(1)


@njit(cache=True)
def visit(table, h):
    """Insert h; True if it was new."""
    m = uint64(table.shape[0] - 1)
    i = h & m
    while True:
        v = table[i]
        if v == 0:
            table[i] = h
            return True
        if v == h:
            return False
        i = (i + uint64(1)) & m


@njit(cache=True)
def seen(table, h):
    m = uint64(table.shape[0] - 1)
    i = h & m
    while True:
        v = table[i]
        if v == 0:
            return False
        if v == h:
            return True
        i = (i + uint64(1)) & m


@njit(cache=True)
def insert_all(table, states):
    for i in range(states.shape[0]):
        visit(table, fingerprint(states[i]))


@njit(cache=True)
def guide(T, A, occ, ALL, valid, out, ks):
    K = T.shape[0]
    a0 = acc(occ, ALL, valid, out, ks)
    pick0 = occ & a0
    a1 = acc(occ & ~pick0, ALL, valid, out, ks)
    M = uint64(0)
    g = 0
    for k in range(K):
        mk = T[k] & ~A[k]
        if mk:
            M |= mk
            EA = A[k] & ~occ
            if EA & a0:
                g += 0
            elif EA & a1:
                g += 1
            else:
                g += 2
    mis = popcount(M)
    g += mis + popcount(M & ~a0) + popcount(M & ~a1)
    return mis, g


@njit(cache=True)
def expand(beam, nbeam, A, ALL, valid, out, ks, table, layer_table, cap, seed, P, mode):
    K = beam.shape[1]
    ch = np.empty((cap, K), np.uint64)
    par = np.empty(cap, np.int32)
    mv = np.empty((cap, 2), np.int16)
    score = np.empty(cap, np.int32)
    mis_out = np.empty(cap, np.int32)
    n = 0
    layer_table[:] = 0
    for i in range(nbeam):
        T = beam[i]
        occ = uint64(0)
        for k in range(K):
            occ |= T[k]
        picks = occ & acc(occ, ALL, valid, out, ks)
        while picks:
            s = lowbit_index(picks)
            sb = uint64(1) << uint64(s)
            picks &= ~sb
            occ_s = occ & ~sb
            dsts = acc(occ_s, ALL, valid, out, ks) & ~occ_s & ~sb & ALL
            ks_t = 0
            for k in range(K):
                if T[k] & sb:
                    ks_t = k
            while dsts:
                d = lowbit_index(dsts)
                db = uint64(1) << uint64(d)
                dsts &= ~db
                if n >= cap:
                    continue
                C2 = ch[n]
                for k in range(K):
                    C2[k] = T[k]
                C2[ks_t] = (C2[ks_t] & ~sb) | db
                h = fingerprint(C2)
                if seen(table, h) or not visit(layer_table, h):
                    continue
                if mode == 0:
                    mis, g = guide(C2, A, occ_s | db, ALL, valid, out, ks)
                else:
                    mis, g = guide2(C2, A, occ_s | db, P, ALL, valid, out, ks)
                par[n] = i
                mv[n, 0] = s
                mv[n, 1] = d
                score[n] = g
                mis_out[n] = mis
                n += 1
    return ch[:n], par[:n], mv[:n], score[:n], mis_out[:n]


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


def beam_search(rows, goal, W=2000, max_depth=400, seed=0, timeout_s=10.0, verbose=False, mode=0):
    """A plan for one rack (``rows``/``goal`` in the problem format's characters) as
    ``[((r, c), (r, c)), ...]``, or None; with the depth reached, the time and the fewest
    misplaced tubes of any state kept. ``mode`` 0: the level guide, 1: the digging guide."""
    R, C = len(rows), len(rows[0])
    P = pattern_table(R, C)
    ALL, valid, out, ks = masks(R, C)
    types = sorted({ch for row in rows for ch in row if ch != "."})
    K = len(types)
    T0 = np.zeros(K, np.uint64)
    A = np.zeros(K, np.uint64)
    for r in range(R):
        for c in range(C):
            b = 1 << (r * C + c)
            ch = rows[r][c]
            if ch != ".":
                T0[types.index(ch)] |= np.uint64(b)
            g = goal[r][c]
            for k, t in enumerate(types):
                if g == "*" or g == t:
                    A[k] |= np.uint64(b)
    table = np.zeros(1 << 22, np.uint64)
    cap = W * 256
    layer_table = np.zeros(1 << int(np.ceil(np.log2(cap)) + 1), np.uint64)
    insert_all(table, T0[None, :].copy())
    beam = T0[None, :].copy()
    layers = []
    t0 = time.perf_counter()
    best = 99
    for depth in range(max_depth):
        ch, par, mv, score, mis = expand(beam, beam.shape[0], A, ALL, valid, out, ks, table, layer_table, cap, seed + depth, P, mode)
        if ch.shape[0] == 0:
            return None, depth, time.perf_counter() - t0, best
        done = np.nonzero(mis == 0)[0]
        if done.size:
            j = int(done[0])
            moves = [(int(mv[j, 0]), int(mv[j, 1]))]
            p = int(par[j])
            for (lpar, lmv) in reversed(layers):
                moves.append((int(lmv[p, 0]), int(lmv[p, 1])))
                p = int(lpar[p])
            moves.reverse()
            return [((s // C, s % C), (d // C, d % C)) for s, d in moves], depth + 1, time.perf_counter() - t0, 0
        sel = select(score, W, seed * 1000003 + depth)
        beam = ch[sel]
        insert_all(table, beam)
        layers.append((par[sel], mv[sel]))
        best = min(best, int(mis.min()))
        if verbose and depth % 10 == 0:
            print(f"  depth {depth}: {ch.shape[0]} children, best mis {int(mis.min())} best score {int(score.min())}, {time.perf_counter()-t0:.2f} s")
        if time.perf_counter() - t0 > timeout_s:
            return None, depth, time.perf_counter() - t0, best
    return None, max_depth, time.perf_counter() - t0, best




def replay_ok(problem, plan) -> bool:
    """Every move legal under the package's filters, and the goal reached."""
    st = TaskState.from_problem(problem)
    name = problem.racks[0].name
    for s, d in plan:
        src, dst = HoleRef(name, *s), HoleRef(name, *d)
        ch = st.tube_at(src)
        if ch is None:
            return False
        m = TaskMove(ch, src, dst)
        if not is_legal(st, m):
            return False
        st = st.apply(m)
    return st.is_solved()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="30,35")
    ap.add_argument("--widths", default="500:0,2000:0,2000:1", help="beam widths and guides, W:mode, comma-separated")
    ap.add_argument("--timeout", type=float, default=5.0, help="per beam run [s]")
    ap.add_argument("--instances", default=None, help="instance numbers, comma-separated (default all 12)")
    args = ap.parse_args(argv)
    widths = [tuple(int(y) for y in x.split(":")) for x in args.widths.split(",")]
    beam_search(["1.", ".2"], ["2.", ".1"], W=10, max_depth=3)  # compile (or load numba's cache)
    for size in [int(x) for x in args.sizes.split(",")]:
        rng0 = random.Random(f"3-single-{size}")
        problems = [single_rack(size, SHAPES[i % 4], 2 + i % 3, rng0) for i in range(12)]
        chosen = range(12) if args.instances is None else [int(x) for x in args.instances.split(",")]
        ratios: dict[str, list[float]] = {"fast": []}
        times: dict[str, list[float]] = {"fast": []}
        print(f"{size} tubes, one 5x10 rack (seed 3), beam runs of at most {args.timeout:g} s")
        for i in chosen:
            p = problems[i]
            r = p.racks[0]
            lb = TaskState.from_problem(p).misplaced()
            t = time.perf_counter()
            res = plan_task(p, timeout_s=10.0)
            tf = time.perf_counter() - t
            cells = [f"instance {i:2d}, lower bound {lb:2d}: fast {res.status.value} "
                     f"{res.n_moves if res.moves else '-'} moves {tf:.2f} s"]
            solved = bool(res.moves)
            if solved:
                ratios["fast"].append(res.n_moves / lb)
                times["fast"].append(tf)
            for W, mode in widths:
                key = f"beam {W}/{mode}"
                plan, depth, dt, best = beam_search(r.state, r.goal, W=W, seed=0, timeout_s=args.timeout, mode=mode)
                if plan is not None and not replay_ok(p, plan):
                    raise SystemExit(f"instance {i}: the beam's plan breaks the filters")
                cells.append(f"{key}: {len(plan) if plan else '-'} moves {dt:.2f} s"
                             + ("" if plan else f" (best {best} misplaced)"))
                if solved and plan:
                    ratios.setdefault(key, []).append(len(plan) / lb)
                    times.setdefault(key, []).append(dt)
            print(" | ".join(cells), flush=True)
        for key in ratios:
            if ratios[key]:
                print(f"  {key}: {len(ratios[key])} of the instances the fast mode solves, median n_moves/lower_bound "
                      f"{statistics.median(ratios[key]):.3f}, median time {statistics.median(times[key]):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
