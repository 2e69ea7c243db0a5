"""Tests of tube_common.problem: the problem-format parser and writer."""

from __future__ import annotations

import textwrap

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_common.errors import ProblemFormatError
from tube_common.problem import (
    Problem,
    RackProblem,
    format_grid,
    load_problem,
    parse_problem,
    problem_to_yaml,
)

SPEC_EXAMPLE = textwrap.dedent(
    """\
    racks:
      - name: main
        rack_type: rack_5x10
        state: |
          1 . . 2 . . . . . .
          . . 2 . . . . 1 . .
          . . . . . . . . . .
          . 1 . . . 2 . . . .
          . . . . . . . . 2 .
        goal: |
          1 1 1 1 . . 2 2 2 2
          1 1 1 1 . . 2 2 2 2
          1 1 1 1 . . 2 2 2 2
          1 1 1 . . . . 2 2 2
          1 1 1 . . . . 2 2 2
    tube_types:
      "1": blue_cap_16x100
      "2": red_cap_13x75
    """
)


def test_spec_example_parses():
    p = parse_problem(SPEC_EXAMPLE)
    assert len(p.racks) == 1
    rack = p.racks[0]
    assert rack.name == "main" and rack.rack_type == "rack_5x10"
    assert rack.state[0] == "1..2......" and rack.state[4] == "........2."
    assert rack.goal is not None and rack.goal[3] == "111....222"
    assert (rack.rows, rack.cols) == (5, 10)
    assert dict(p.tube_types) == {"1": "blue_cap_16x100", "2": "red_cap_13x75"}
    assert p.rack("main") is rack


def test_json_and_list_rows_and_no_spaces_are_accepted():
    p = parse_problem('{"racks": [{"name": "a_1", "state": ["1.", "..", ".2"], "goal": ["**", "..", "12"]}]}')
    assert p.racks[0].state == ("1.", "..", ".2")
    assert p.racks[0].goal == ("**", "..", "12")
    assert p.racks[0].rack_type is None and dict(p.tube_types) == {}


def test_scene_without_goal_with_extra_keys():
    text = "racks:\n- name: main\n  pose: [0.4, 0.0, 0.0]\n  state: '1 ?'\nlight: dim\n"
    p = parse_problem(text, require_goal=False, allow_unknown=True)
    assert p.racks[0].goal is None and p.racks[0].state == ("1?",)
    assert list(p.racks[0].raw["pose"]) == [0.4, 0.0, 0.0]
    assert p.extra["light"] == "dim"


def test_round_trip_keeps_extra_keys():
    text = SPEC_EXAMPLE + "camera: top\n"
    p = parse_problem(text)
    q = parse_problem(problem_to_yaml(p))
    assert q == p and q.extra["camera"] == "top"
    assert problem_to_yaml(p.racks).startswith("racks:\n- name: main\n")


def test_format_grid_spaced_style():
    assert format_grid(("1.2", "..*")) == "1 . 2\n. . *"


def test_load_problem_missing_file(tmp_path):
    with pytest.raises(ProblemFormatError, match=r"nope\.yaml: cannot read"):
        load_problem(tmp_path / "nope.yaml")


def test_load_problem_reads_file(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(SPEC_EXAMPLE)
    assert load_problem(f) == parse_problem(SPEC_EXAMPLE)


def _rack(state: str, goal: str | None = "SAME", name: str = "main", extra: str = "") -> str:
    def block(key: str, rows: str) -> str:
        body = "\n".join("      " + r for r in rows.split("|"))
        return f"    {key}: |\n{body}\n"

    same = "|".join(" ".join("*" * len(row.split())) for row in state.split("|"))
    goal_text = "" if goal is None else block("goal", same if goal == "SAME" else goal)
    return f"  - name: {name}\n{extra}" + block("state", state) + goal_text


# Every bad input with its exact one-line message. Rows of a grid are separated by "|" here.
BAD_INPUTS = [
    # malformed YAML
    ("racks: [", "<string>: malformed YAML at line 1 col 9: expected the node content, but found '<stream end>'"),
    # empty file / not a mapping
    ("", "<string>: expected a mapping with a 'racks' list, got an empty file"),
    ("- 1\n- 2\n", "<string>: expected a mapping with a 'racks' list, got list"),
    # no racks
    ("racks: []\n", "<string>: no racks: 'racks' must be a non-empty list of racks"),
    ("tube_types: {}\n", "<string>: no racks: 'racks' must be a non-empty list of racks"),
    # a rack that is not a mapping, without name, with a bad name
    ("racks: [3]\n", "racks[0]: expected a mapping with name, state and goal, got int"),
    ("racks:\n  - state: '1'\n    goal: '1'\n", "racks[0]: missing 'name'"),
    ("racks:\n" + _rack("1", name="Main"), "racks[0]: name 'Main' must match [a-z0-9_]+"),
    # duplicate rack names
    ("racks:\n" + _rack("1") + _rack("2"), "rack 'main': duplicate rack name (racks[0] and racks[1])"),
    # missing state / goal
    ("racks:\n  - name: main\n    goal: '1'\n", "rack 'main': missing 'state'"),
    ("racks:\n" + _rack("1 .", goal=None), "rack 'main': missing 'goal'"),
    # ragged rows
    ("racks:\n" + _rack("1 . .|. .|. . ."), "rack 'main' state row 1: 2 holes, expected 3"),
    ("racks:\n" + _rack(". .|. .", goal="* *|* * *"), "rack 'main' goal row 1: 3 holes, expected 2"),
    ("racks:\n" + _rack(".|.|.|.| . . . . . . . . . . ."), "rack 'main' state row 4: 11 holes, expected 1"),
    # state and goal of different shapes
    ("racks:\n" + _rack(". .|. .", goal="* *"), "rack 'main' goal: 1 rows, state has 2"),
    ("racks:\n" + _rack(". .|. .", goal="* * *|* * *"), "rack 'main' goal row 0: 3 holes, state has 2"),
    # unknown characters
    ("racks:\n" + _rack("1 .|. x"), "rack 'main' state row 1 col 1: unknown character 'x' (allowed: . 1-9)"),
    ("racks:\n" + _rack("1 *"), "rack 'main' state row 0 col 1: unknown character '*' (allowed: . 1-9)"),
    ("racks:\n" + _rack("1 ?"), "rack 'main' state row 0 col 1: unknown character '?' (allowed: . 1-9)"),
    ("racks:\n" + _rack("1 0"), "rack 'main' state row 0 col 1: unknown character '0' (allowed: . 1-9)"),
    ("racks:\n" + _rack("1 .", goal=". a"), "rack 'main' goal row 0 col 1: unknown character 'a' (allowed: . 1-9 *)"),
    # non-text grids
    ("racks:\n  - name: main\n    state: 11\n    goal: 11\n",
     "rack 'main' state: expected rows of hole characters (a text block or a list of strings), got int 11"),
    ("racks:\n  - name: main\n    state: [11]\n    goal: ['11']\n",
     "rack 'main' state row 0: expected a string of hole characters, got 11 (quote it)"),
    ("racks:\n  - name: main\n    state: '  '\n    goal: '1'\n", "rack 'main' state: no rows"),
    ("racks:\n  - name: main\n    state: |\n      1\n\n      1\n    goal: '1'\n", "rack 'main' state row 1: empty row"),
    # rack types
    ("racks:\n" + _rack("1 .", extra="    rack_type: rack_9x9\n"),
     "rack 'main' rack_type: unknown rack type 'rack_9x9'; known: rack_5x10, rack_5x6"),
    ("racks:\n" + _rack("1 .", extra="    rack_type: rack_5x6\n"),
     "rack 'main' state: 1x2 holes, rack type 'rack_5x6' has 5x6"),
    ("racks:\n" + _rack("1 .", extra="    rack_type: 5\n"), "rack 'main' rack_type: expected a name, got 5"),
    # tube types
    ("racks:\n" + _rack("1 .") + "tube_types: [1]\n",
     "tube_types: expected a mapping from type character to tube type name, got list"),
    ("racks:\n" + _rack("1 .") + "tube_types: {a: red_cap_13x75}\n", "tube_types: key 'a' is not a type character 1-9"),
    ("racks:\n" + _rack("1 .") + "tube_types: {1: 7}\n", "tube_types '1': expected a tube type name, got 7"),
    ("racks:\n" + _rack("1 .") + "tube_types: {1: green}\n",
     "tube_types '1': unknown tube type 'green'; known: blue_cap_16x100, purple_cap_15x90, red_cap_13x75"),
]


@pytest.mark.parametrize("text, message", BAD_INPUTS)
def test_bad_input_has_exact_one_line_message(text, message):
    with pytest.raises(ProblemFormatError) as info:
        parse_problem(text)
    assert str(info.value) == message
    assert "\n" not in str(info.value)


def test_unknown_allowed_only_when_asked():
    text = "racks:\n" + _rack("1 ?")
    assert parse_problem(text, allow_unknown=True).racks[0].state == ("1?",)


def test_unknown_rack_lookup_lists_names():
    with pytest.raises(ProblemFormatError, match=r"no rack 'x'; racks: main"):
        parse_problem(SPEC_EXAMPLE).rack("x")


_grid = st.integers(1, 4).flatmap(
    lambda rows: st.integers(1, 5).flatmap(
        lambda cols: st.tuples(
            st.lists(st.text(".123", min_size=cols, max_size=cols), min_size=rows, max_size=rows),
            st.lists(st.text(".123*", min_size=cols, max_size=cols), min_size=rows, max_size=rows),
        )
    )
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_grid, min_size=1, max_size=3))
def test_write_then_parse_round_trips(grids):
    racks = tuple(
        RackProblem(name=f"r{i}", rack_type=None, state=tuple(s), goal=tuple(g)) for i, (s, g) in enumerate(grids)
    )
    problem = Problem(racks=racks, tube_types={"1": "red_cap_13x75"})
    assert parse_problem(problem_to_yaml(problem)) == problem
