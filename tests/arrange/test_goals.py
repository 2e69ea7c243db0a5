"""Goal pattern resolution: every accepted form, and every bad input with its message."""

import pytest

from tube_exec.goals import GoalError, load_named_goals, resolve_goal

ONE = {"main": (2, 4)}
TWO = {"source": (2, 3), "target": (2, 3)}
NAMED = {"halves": "11..\n..22", "split": {"source": "111;111", "target": "222;222"}}


@pytest.mark.parametrize(
    "pattern, shapes, expected",
    [
        ("11..;..22", ONE, {"main": ("11..", "..22")}),          # ';' separates rows
        ("1 1 . .\n. . 2 2\n", ONE, {"main": ("11..", "..22")}),  # spaced rows, new lines
        ("halves", ONE, {"main": ("11..", "..22")}),              # a named pattern
        ("split", TWO, {"source": ("111", "111"), "target": ("222", "222")}),  # named, two racks
        ("{source: '***;***', target: '2.2;2.2'}", TWO,
         {"source": ("***", "***"), "target": ("2.2", "2.2")}),  # an inline mapping
    ],
)
def test_accepted_forms(pattern, shapes, expected):
    assert resolve_goal(pattern, shapes, NAMED) == expected


@pytest.mark.parametrize(
    "pattern, shapes, message",
    [
        ("", ONE, "goal_pattern is empty: give rows of goal characters, a pattern name (available: halves, split), or from_rack"),
        ("nosuch", ONE, "goal_pattern 'nosuch' is not a known pattern name (available: halves, split)"),
        ("11..;..2", ONE, "goal for rack 'main' row 1: 3 holes, the rack has 4"),
        ("11..", ONE, "goal for rack 'main' has 1 rows, the rack has 2"),
        ("11x.;..22", ONE, "goal for rack 'main' row 0: unknown character 'x' (use . * or 1-9)"),
        ("111;111", TWO, "goal_pattern gives one grid but 2 racks are in front of the robot (source, target): give a mapping rack name -> rows"),
        ("{source: '111;111'}", TWO, "goal gives no grid for rack 'target' (every rack needs one)"),
        ("{other: '111;111'}", TWO, "goal names rack 'other', which is not in front of the robot (seen: source, target)"),
        ("{source: [1, 2]}", TWO, "goal for rack 'source' must be rows of characters"),
    ],
)
def test_bad_goals_name_the_problem(pattern, shapes, message):
    with pytest.raises(GoalError) as exc:
        resolve_goal(pattern, shapes, NAMED)
    assert str(exc.value) == message


def test_no_rack_in_front_of_the_robot():
    with pytest.raises(GoalError, match="no rack is in front of the robot"):
        resolve_goal("1", {}, NAMED)


def test_shipped_named_goals_are_valid_for_their_racks():
    named = load_named_goals()
    assert named, "config/goals.yaml ships patterns"
    for name, value in named.items():
        shapes = {k: (5, 10) for k in value} if isinstance(value, dict) else {"main": (5, 10)}
        goals = resolve_goal(name, shapes, named)
        assert all(len(rows) == 5 and all(len(r) == 10 for r in rows) for rows in goals.values())


def test_goal_read_from_a_rack_and_kept(tmp_path):
    from tube_exec.goals import CapturedGoals, goal_from_rows

    rows = goal_from_rows(("1.2", "..3"))
    store = CapturedGoals(tmp_path / "goals.yaml")
    store.save("from_rack", rows)
    named = store.load()
    assert resolve_goal("from_rack", {"main": (2, 3)}, named) == {"main": ("1.2", "..3")}


@pytest.mark.parametrize(
    "rows, message",
    [
        (("1?2", "..3"), "the goal rack's row 0 has unknown holes ('?'): scan it again"),
        (("...", "..."), "the goal rack holds no tube: nothing to read a pattern from"),
    ],
)
def test_goal_from_a_rack_refuses_what_it_cannot_read(rows, message):
    from tube_exec.goals import goal_from_rows

    with pytest.raises(GoalError) as exc:
        goal_from_rows(rows)
    assert str(exc.value) == message


def test_captured_goal_names_are_checked(tmp_path):
    from tube_exec.goals import CapturedGoals

    with pytest.raises(GoalError, match="must be"):
        CapturedGoals(tmp_path / "g.yaml").save("Bad Name", ("1",))
