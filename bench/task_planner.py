"""Benchmark of the task planner on seeded random racks; prints a markdown table.

Instances: 5x10 racks with 2-4 tube types, goal patterns of four shapes (column blocks,
alternating columns, row bands, column blocks mixed with ``*``) and 6 to 45 tubes placed
at random; two-rack separations (a 5x10 source rack whose goal keeps type 1, an empty 5x10
target rack whose goal takes the other types); and the single racks again, with an empty 5x10
buffer rack beside them (goal ``.`` everywhere: temporary placements only). Per size:
solved %, median and p95 time, median ``n_moves / lower_bound``, median ``n_moves`` over the
strong admissible bound (``plan_lower_bound``: misplaced tubes plus the right tubes every plan
must move), optimal % (proved), and the failures; "solved % of the rest" counts only the
instances not proved infeasible (feasible or unknown).

Re-planning with a weight map (``--replan N``): N scenes like the combined planner's benchmark
(one 5x10 rack, 10-25 tubes of three types with heights 100 / 75 / 90 mm, goal ``111.222.33``
per row) and the combined planner's loop: plan, walk the plan, and where a synthetic gripper
check fails record the failure (``pick`` or ``place``) and re-plan from the present state, up
to 40 plans per scene. The check is a stand-in for grasp reasoning, wider than the weight
map's 3x3 patterns like the real gripper: a pick or place fails when a tube 20 mm or more
taller stands within one row and two columns. Per number of records: calls, median / p95 /
max time, timeouts, and proposed moves that a record forbids (must be 0).

Usage:
    .venv/bin/python bench/task_planner.py            # full run (about 10 minutes)
    .venv/bin/python bench/task_planner.py --quick    # fewer instances per size
    .venv/bin/python bench/task_planner.py --optimal --sizes 6,10 --per-size 8
    .venv/bin/python bench/task_planner.py --replan 24   # re-planning with records only
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import statistics
import sys
import time

from tube_common.problem import Problem, RackProblem
from tube_planner_daemon.task import TaskMove, TaskState, TaskStatus, WeightMap, plan_lower_bound, plan_task

ROWS, COLS = 5, 10
SHAPES = ("columns", "alternating", "rows", "mixed")


def goal_pattern(shape: str, n_types: int, rng: random.Random) -> list[str]:
    """Goal rows of a 5x10 rack for ``n_types`` types in one of :data:`SHAPES`."""
    types = "123456789"[:n_types]
    if shape in ("columns", "mixed"):
        cuts = [round(i * COLS / n_types) for i in range(n_types + 1)]
        row = "".join(types[i] * (cuts[i + 1] - cuts[i]) for i in range(n_types))
        grid = [list(row) for _ in range(ROWS)]
        if shape == "mixed":
            for r in range(ROWS):
                for c in range(COLS):
                    if rng.random() < 0.2:
                        grid[r][c] = "*"
        return ["".join(g) for g in grid]
    if shape == "alternating":
        row = "".join(types[c % n_types] for c in range(COLS))
        return [row] * ROWS
    if shape == "rows":
        cuts = [round(i * ROWS / n_types) for i in range(n_types + 1)]
        out = []
        for i in range(n_types):
            out += [types[i] * COLS] * (cuts[i + 1] - cuts[i])
        return out
    raise ValueError(shape)


def _types_for(goal: list[str], n_tubes: int, n_types: int, rng: random.Random) -> list[str]:
    """Tube types for ``n_tubes`` tubes that fit the goal's capacity, every type at least once if possible."""
    own = {t: sum(row.count(t) for row in goal) for t in "123456789"[:n_types]}
    star = sum(row.count("*") for row in goal)
    out = []
    order = list(own) + [rng.choice(list(own)) for _ in range(n_tubes)]
    for t in order:
        if len(out) == n_tubes:
            break
        if own[t] > 0:
            own[t] -= 1
        elif star > 0:
            star -= 1
        else:
            continue
        out.append(t)
    return out


def single_rack(n_tubes: int, shape: str, n_types: int, rng: random.Random) -> Problem:
    """A random 5x10 problem."""
    goal = goal_pattern(shape, n_types, rng)
    tubes = _types_for(goal, n_tubes, n_types, rng)
    cells = ["."] * (ROWS * COLS)
    for t, i in zip(tubes, rng.sample(range(ROWS * COLS), len(tubes))):
        cells[i] = t
    state = tuple("".join(cells[r * COLS : (r + 1) * COLS]) for r in range(ROWS))
    return Problem(racks=(RackProblem("main", "rack_5x10", state, tuple(goal)),))


def single_racks(n_tubes: int, count: int = 12, seed: int = 3) -> list[Problem]:
    """The first ``count`` one-rack instances of ``n_tubes`` tubes drawn with ``seed``, as the
    table's one-rack rows (and the buffer rows) draw them; for probes and tests that pin them."""
    rng = random.Random(f"{seed}-single-{n_tubes}")
    return [single_rack(n_tubes, SHAPES[i % len(SHAPES)], 2 + i % 3, rng) for i in range(count)]


def separation(n_tubes: int, n_types: int, rng: random.Random) -> Problem:
    """Two racks: keep type 1 in ``source``, move the other types into the empty ``target``."""
    types = "123456789"[:n_types]
    tubes = list(types) + [rng.choice(types) for _ in range(n_tubes - n_types)]
    cells = ["."] * (ROWS * COLS)
    for t, i in zip(tubes, rng.sample(range(ROWS * COLS), len(tubes))):
        cells[i] = t
    state = tuple("".join(cells[r * COLS : (r + 1) * COLS]) for r in range(ROWS))
    source = RackProblem("source", "rack_5x10", state, ("1" * COLS,) * ROWS)
    others = types[1:]
    cuts = [round(i * COLS / len(others)) for i in range(len(others) + 1)]
    row = "".join(others[i] * (cuts[i + 1] - cuts[i]) for i in range(len(others)))
    target = RackProblem("target", "rack_5x10", ("." * COLS,) * ROWS, (row,) * ROWS)
    return Problem(racks=(source, target))


def with_buffer(problem: Problem) -> Problem:
    """``problem`` and an empty 5x10 buffer rack beside it (goal ``.`` everywhere: no tube may
    end there), for temporary placements (``tube_planner_daemon.task.buffer``)."""
    empty = ("." * COLS,) * ROWS
    return Problem(racks=(*problem.racks, RackProblem("buffer", "rack_5x10", empty, empty)))


def _pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q * (len(values) - 1))))]


LABELS = {"single": "5x10", "separation": "5x10 -> new 5x10", "buffer": "5x10 + empty buffer 5x10"}


def run(sizes: list[int], per_size: int, seed: int, timeout_s: float, optimal: bool, kinds: list[str]) -> list[str]:
    """Run the benchmark; return the markdown table lines."""
    lines = [
        "| instances | tubes | n | solved % | infeasible (proved) | solved % of the rest | timeout "
        "| median time [s] | p95 time [s] | median n_moves/lower_bound | max n_moves/lower_bound "
        "| median n_moves/strong bound | optimal % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for kind in kinds:
        for size in sizes:
            # the buffer rows plan the single rows' racks, with an empty buffer rack beside them
            rng = random.Random(f"{seed}-{'single' if kind == 'buffer' else kind}-{size}")
            times, ratios, strong = [], [], []
            solved = infeasible = timeouts = proved = 0
            for i in range(per_size):
                n_types = 2 + i % 3
                if kind in ("single", "buffer"):
                    problem = single_rack(size, SHAPES[i % len(SHAPES)], n_types, rng)
                    if kind == "buffer":
                        problem = with_buffer(problem)
                elif kind == "separation":
                    problem = separation(size, 2 + i % 2, rng)
                else:
                    raise SystemExit(f"unknown kind {kind!r}; one of {', '.join(LABELS)}")
                t0 = time.perf_counter()
                res = plan_task(problem, optimal=optimal, timeout_s=timeout_s)
                times.append(time.perf_counter() - t0)
                if res.status is TaskStatus.SOLVED:
                    solved += 1
                    proved += res.optimal
                    if res.lower_bound:
                        ratios.append(res.n_moves / res.lower_bound)
                        strong.append(res.n_moves / plan_lower_bound(TaskState.from_problem(problem)))
                elif res.status is TaskStatus.INFEASIBLE:
                    infeasible += 1
                elif res.status is TaskStatus.TIMEOUT:
                    timeouts += 1
                else:
                    raise RuntimeError(f"benchmark made an invalid instance: {res.reason}")
            ratio_med = f"{statistics.median(ratios):.3f}" if ratios else "-"
            ratio_max = f"{max(ratios):.3f}" if ratios else "-"
            strong_med = f"{statistics.median(strong):.3f}" if strong else "-"
            lines.append(
                f"| {LABELS[kind]} | {size} | {per_size} "
                f"| {100 * solved / per_size:.0f} | {infeasible} "
                f"| {(f'{100 * solved / (per_size - infeasible):.0f}') if per_size > infeasible else '-'} | {timeouts} "
                f"| {statistics.median(times):.3f} | {_pct(times, 0.95):.3f} | {ratio_med} | {ratio_max} | {strong_med} "
                f"| {100 * proved / max(solved, 1):.0f} |"
            )
            print(lines[-1], file=sys.stderr, flush=True)
    return lines


HEIGHT_MM = {"1": 100, "2": 75, "3": 90}  #: --replan: tube heights of the three types
REPLAN_GOAL = ("111.222.33",) * 5


def replan_scene(rng: random.Random) -> TaskState:
    """--replan: 10-25 tubes of three types (within the goal's 15 / 15 / 10 holes) at random holes."""
    n = rng.randint(10, 25)
    cap, counts = [15, 15, 10], [0, 0, 0]
    for _ in range(n):
        t = rng.choice([t for t in range(3) if counts[t] < cap[t]])
        counts[t] += 1
    chars = [str(t + 1) for t in range(3) for _ in range(counts[t])]
    cells = ["."] * (ROWS * COLS)
    for i, ch in zip(rng.sample(range(ROWS * COLS), n), chars):
        cells[i] = ch
    state = tuple("".join(cells[r * COLS : (r + 1) * COLS]) for r in range(ROWS))
    return TaskState.from_problem(Problem(racks=(RackProblem("main", "rack_5x10", state, REPLAN_GOAL),)))


def _gripper_blocked(rows: tuple[str, ...], r: int, c: int, tube: str) -> bool:
    for dr in (-1, 0, 1):
        for dc in (-2, -1, 0, 1, 2):
            rr, cc = r + dr, c + dc
            if (dr or dc) and 0 <= rr < ROWS and 0 <= cc < COLS:
                other = rows[rr][cc]
                if other != "." and HEIGHT_MM[other] - HEIGHT_MM[tube] >= 20:
                    return True
    return False


def gripper_check(state: TaskState, move: TaskMove) -> str:
    """--replan: the failed stage of ``move`` (``pick`` / ``place``) or '' if it passes."""
    if _gripper_blocked(state.to_rows()["main"], move.src.row, move.src.col, move.tube_type):
        return "pick"
    if _gripper_blocked(state.apply(move).to_rows()["main"], move.dst.row, move.dst.col, move.tube_type):
        return "place"
    return ""


def replanning(n_scenes: int, seed: int, timeout_s: float, max_plans: int = 40) -> list[str]:
    """Run the --replan benchmark; return the markdown table lines."""
    calls: list[tuple[int, float, TaskStatus]] = []
    forbidden = 0
    outcomes = {"arranged": 0, "plan bound": 0, "task planner timeout": 0, "task planner infeasible": 0}
    for k in range(n_scenes):
        rng = random.Random(f"{seed}-replan-{k}")
        state = replan_scene(rng)
        wm = WeightMap()
        tried: dict[tuple[TaskState, TaskMove], int] = {}
        outcome = "plan bound"
        for _ in range(max_plans):
            t0 = time.perf_counter()
            res = plan_task(state, weight_map=wm, timeout_s=timeout_s)
            calls.append((len(wm), time.perf_counter() - t0, res.status))
            if not res.solved:
                outcome = f"task planner {res.status.value}"
                break
            cur = state
            for m in res.moves:
                forbidden += not wm.allows(cur, m)
                cur = cur.apply(m)
            failed = False
            for m in res.moves:
                n = tried.get((state, m), 0)
                # as the combined planner: a move that failed in this state before widens its record
                stage = ("place" if n == 1 else "pick") if n else gripper_check(state, m)
                if stage:
                    wm.record_move_failure(state, m, stage)
                    tried[(state, m)] = n + 1
                    failed = True
                    break
                state = state.apply(m)
            if not failed:
                outcome = "arranged"
                break
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
    lines = [
        "| weight-map records | calls | median time [s] | p95 time [s] | max time [s] | timeout | infeasible |",
        "|---|---|---|---|---|---|---|",
    ]
    for lo, hi in ((0, 0), (1, 9), (10, 19), (20, 39), (40, 10**9)):
        sel = [c for c in calls if lo <= c[0] <= hi]
        if not sel:
            continue
        times = [c[1] for c in sel]
        label = f"{lo}" if lo == hi else (f"{lo}-{hi}" if hi < 10**9 else f">= {lo}")
        lines.append(
            f"| {label} | {len(sel)} | {statistics.median(times):.3f} | {_pct(times, 0.95):.3f} | {max(times):.3f} "
            f"| {sum(c[2] is TaskStatus.TIMEOUT for c in sel)} | {sum(c[2] is TaskStatus.INFEASIBLE for c in sel)} |"
        )
    lines.append("")
    lines.append(f"scenes: {n_scenes}; " + ", ".join(f"{k} {v}" for k, v in outcomes.items())
                 + f"; recorded moves proposed in all calls: {forbidden}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 instances per size instead of 12")
    ap.add_argument("--per-size", type=int, default=None, help="instances per size")
    ap.add_argument("--sizes", default="6,10,14,20,25,30,35,40,45", help="comma-separated tube counts")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=10.0, help="per-instance budget [s]")
    ap.add_argument("--optimal", action="store_true", help="benchmark the --optimal mode")
    ap.add_argument("--kinds", default="single,separation,buffer",
                    help="single, separation and/or buffer (the single racks with an empty buffer rack)")
    ap.add_argument("--replan", type=int, default=0, metavar="N",
                    help="only the re-planning benchmark with weight-map records, on N scenes")
    args = ap.parse_args(argv)
    if args.replan:
        t0 = time.perf_counter()
        load0 = os.getloadavg()[0]
        lines = replanning(args.replan, args.seed, args.timeout)
        print(f"task planner re-planning benchmark: seed {args.seed}, timeout {args.timeout:g} s per call, "
              f"python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
              f"total {time.perf_counter() - t0:.0f} s, {os.cpu_count()} cpus, load average {load0:.1f} at start "
              f"and {os.getloadavg()[0]:.1f} at the end\n")
        print("\n".join(lines))
        return 0
    per_size = args.per_size or (6 if args.quick else 12)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    kinds = [k for k in args.kinds.split(",") if k]
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    lines = run(sizes, per_size, args.seed, args.timeout, args.optimal, kinds)
    mode = "optimal" if args.optimal else "fast (default)"
    print(f"task planner benchmark: mode {mode}, seed {args.seed}, timeout {args.timeout:g} s, "
          f"python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"total {time.perf_counter() - t0:.0f} s, {os.cpu_count()} cpus, load average {load0:.1f} at start "
          f"and {os.getloadavg()[0]:.1f} at the end\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
