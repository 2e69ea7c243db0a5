"""Tests of tube_planner_daemon.task.state: states, moves and the six simple filters."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import ProblemFormatError, StateError
from tube_common.plan import HoleRef
from tube_common.problem import Problem, RackProblem, parse_problem
from tube_planner_daemon.task import (
    PATTERNS,
    TaskMove,
    TaskState,
    access_levels,
    accessible_mask,
    is_legal,
    open_patterns,
)


def make_state(*racks: tuple[str, str, str]) -> TaskState:
    """State from (name, state rows "/"-separated, goal rows "/"-separated)."""
    return TaskState.from_problem(
        Problem(racks=tuple(RackProblem(n, None, tuple(s.split("/")), tuple(g.split("/"))) for n, s, g in racks))
    )


def star(rows: str) -> str:
    return "/".join("*" * len(r) for r in rows.split("/"))


def naive_open(rows: list[str], r: int, c: int) -> list[str]:
    """The spec's table, literally: patterns whose holes are all empty or off the rack."""

    def empty(rr: int, cc: int) -> bool:
        return not (0 <= rr < len(rows) and 0 <= cc < len(rows[0])) or rows[rr][cc] == "."

    return [name for name, offs in PATTERNS.items() if all(empty(r + dr, c + dc) for dr, dc in offs)]


def pickable(state: TaskState, rack: str, r: int, c: int) -> bool:
    lay = state.layout
    return bool(accessible_mask(lay, state.occupancy) >> lay.index(HoleRef(rack, r, c)) & 1)


# Each row: grid ("/" between rows), the hole, the patterns that must be open there.
FILTER_TABLE = [
    # a corner is always free: upper-left L lies entirely off the rack
    ("111/111/111", (0, 0), ["upper-left L"]),
    ("111/111/111", (0, 2), ["upper-right L"]),
    ("111/111/111", (2, 0), ["lower-left L"]),
    ("111/111/111", (2, 2), ["lower-right L"]),
    # a full rack's edge middle and centre are blocked
    ("111/111/111", (0, 1), []),
    ("111/111/111", (1, 0), []),
    ("111/111/111", (1, 1), []),
    # top edge: vertical needs only the hole below
    ("111/1.1/111", (0, 1), ["vertical"]),
    # left edge: horizontal needs only the hole to the right
    ("111/1.1/111", (1, 0), ["horizontal"]),
    # bottom and right edges
    ("111/1.1/111", (2, 1), ["vertical"]),
    ("111/1.1/111", (1, 2), ["horizontal"]),
    # interior: vertical and horizontal
    (".1./111/.1.", (1, 1), []),
    ("111/.1./111", (1, 1), ["horizontal"]),
    ("1.1/111/1.1", (1, 1), ["vertical"]),
    # interior L shapes
    ("...\n".strip() + "/.11/.11", (1, 1), ["upper-left L"]),
    (".../11./11.", (1, 1), ["upper-right L"]),
    (".11/.11/...", (1, 1), ["lower-left L"]),
    ("11./11./...", (1, 1), ["lower-right L"]),
    # all empty around: all six
    ("...\n".strip() + "/.1./...", (1, 1), list(PATTERNS)),
    # top edge, L pattern through the column to the left
    (".11/.11/111", (0, 1), ["upper-left L"]),
    # one-row rack: vertical is always off the rack
    ("111", (0, 1), ["vertical"]),
    # one-column rack: horizontal is always off the rack
    ("1/1/1", (1, 0), ["horizontal"]),
]


@pytest.mark.parametrize("grid, hole, expected", FILTER_TABLE)
def test_filter_table(grid, hole, expected):
    s = make_state(("main", grid, star(grid)))
    i = s.layout.index(HoleRef("main", *hole))
    assert list(open_patterns(s.layout, s.cells, i)) == expected
    assert naive_open(grid.split("/"), *hole) == expected
    assert bool(accessible_mask(s.layout, s.occupancy) >> i & 1) == bool(expected)


_grids = st.integers(1, 5).flatmap(
    lambda rows: st.integers(1, 6).flatmap(
        lambda cols: st.lists(st.text(".1", min_size=cols, max_size=cols), min_size=rows, max_size=rows)
    )
)


@settings(max_examples=150, deadline=None)
@given(_grids, _grids)
def test_bitboard_filters_match_the_spec_table(grid_a, grid_b):
    # two racks of different widths share one padded grid; neither leaks into the other
    s = make_state(("a", "/".join(grid_a), star("/".join(grid_a))), ("b", "/".join(grid_b), star("/".join(grid_b))))
    acc = accessible_mask(s.layout, s.occupancy)
    a0, a1 = access_levels(s.layout, s.occupancy)
    assert a0 == acc and a1 & a0 == a0
    for name, grid in (("a", grid_a), ("b", grid_b)):
        for r in range(len(grid)):
            for c in range(len(grid[0])):
                i = s.layout.index(HoleRef(name, r, c))
                assert bool(acc >> i & 1) == bool(naive_open(grid, r, c))


def test_place_is_evaluated_with_the_picked_tube_out():
    # (1,1) is blocked horizontally only by the tube at (1,0) that moves into it
    s = make_state(("main", ".1./2../.1.", "***/***/***"))
    assert not pickable(s, "main", 1, 1)  # as a place target while (1,0) still holds its tube
    assert is_legal(s, TaskMove("2", HoleRef("main", 1, 0), HoleRef("main", 1, 1)))


def test_illegal_moves():
    s = make_state(("main", "1.1/111/111", "***/***/***"))
    m = lambda t, a, b: TaskMove(t, HoleRef("main", *a), HoleRef("main", *b))  # noqa: E731
    assert not is_legal(s, m("1", (1, 1), (0, 1)))  # centre cannot be picked
    assert not is_legal(s, m("2", (0, 0), (0, 1)))  # wrong type
    assert not is_legal(s, m("1", (0, 0), (1, 0)))  # destination occupied
    assert not is_legal(s, m("1", (0, 0), (0, 0)))  # no-op
    # the corner can be picked, but the top-edge hole next to it has no open pattern
    assert not is_legal(s, m("1", (0, 0), (0, 1)))
    s2 = make_state(("main", "1../111/111", "***/***/***"))
    assert is_legal(s2, m("1", (0, 0), (0, 1)))  # horizontal opens once the corner tube is out
    with pytest.raises(StateError, match=r"no rack 'x'; racks: main"):
        is_legal(s, TaskMove("1", HoleRef("x", 0, 0), HoleRef("main", 0, 1)))
    with pytest.raises(StateError, match=r"hole main\[3,0\] is outside the 3x3 rack 'main'"):
        is_legal(s, m("1", (3, 0), (0, 1)))


def test_state_value_semantics():
    a = make_state(("main", "1./.2", "12/.."))
    b = make_state(("main", "1./.2", "12/.."))
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a.to_rows() == {"main": ("1.", ".2")}
    assert a.misplaced() == 1 and not a.is_solved()
    mv = TaskMove("2", HoleRef("main", 1, 1), HoleRef("main", 0, 1))
    c = a.apply(mv)
    assert c.to_rows() == {"main": ("12", "..")} and c.is_solved()
    assert a.to_rows() == {"main": ("1.", ".2")}  # unchanged
    assert c != a
    assert TaskMove.from_dict(mv.to_dict()) == mv
    assert mv.to_dict() == {"type": "2", "from": {"rack": "main", "row": 1, "col": 1},
                            "to": {"rack": "main", "row": 0, "col": 1}}
    with pytest.raises(StateError, match=r"holds '1', not '2'"):
        a.apply(TaskMove("2", HoleRef("main", 0, 0), HoleRef("main", 1, 0)))
    with pytest.raises(StateError, match=r"is not empty"):
        a.apply(TaskMove("1", HoleRef("main", 0, 0), HoleRef("main", 1, 1)))


def test_legal_moves_match_is_legal():
    s = make_state(("main", "12./.1./2..", "***/***/***"), ("new", "../..", "../.."))
    moves = s.legal_moves()
    holes = [h for k, n in enumerate(s.layout.names) for h in
             (HoleRef(n, r, c) for r in range(s.layout.shapes[k][0]) for c in range(s.layout.shapes[k][1]))]
    expected = {
        TaskMove(t, src, dst)
        for src, t in s.tubes() for dst in holes
        if is_legal(s, TaskMove(t, src, dst))
    }
    assert set(moves) == expected
    assert any(m.dst.rack == "new" for m in moves)  # across racks


def test_to_problem_round_trip():
    s = make_state(("main", "1./.2", "12/.."), ("new", "..", "**"))
    p = s.to_problem(tube_types={"1": "red_cap_13x75"})
    assert TaskState.from_problem(parse_problem(__import__("tube_common.problem", fromlist=["x"]).problem_to_yaml(p))) == s


def test_unknown_holes_cannot_be_planned():
    p = parse_problem("racks:\n- name: main\n  state: '1 ?'\n  goal: '* *'\n", allow_unknown=True)
    with pytest.raises(ProblemFormatError, match=r"rack 'main' state row 0 col 1: '\?' is not a known hole"):
        TaskState.from_problem(p)


@st.composite
def _layouts_and_cells(draw):
    racks = []
    for r in range(draw(st.integers(1, 2))):
        rows, cols = draw(st.integers(1, 5)), draw(st.integers(1, 10))
        cells = "/".join("".join(draw(st.lists(st.sampled_from("12."), min_size=cols, max_size=cols)))
                         for _ in range(rows))
        racks.append((f"r{r}", cells, "/".join("*" * cols for _ in range(rows))))
    return make_state(*racks)


@settings(max_examples=150, deadline=None)
@given(_layouts_and_cells())
def test_neighbourhood_is_the_3x3_pattern_with_hash_off_the_rack(state):
    # the weight map's key: written out here hole by hole, the layout slices its rows
    lay = state.layout
    for i, hole in enumerate(lay.holes):
        if hole is None:
            continue
        rows = []
        for dr in (-1, 0, 1):
            row = ""
            for dc in (-1, 0, 1):
                j = i + dr * lay.stride + dc
                row += chr(state.cells[j]) if lay.holes[j] is not None else "#"
            rows.append(row)
        assert lay.neighbourhood(state.cells, i) == "/".join(rows)
        assert lay.neighbourhood(bytearray(state.cells), i) == "/".join(rows)
