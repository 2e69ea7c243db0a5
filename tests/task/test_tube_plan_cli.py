"""Tests of the ``tube-plan`` command (tube_planner_daemon.cli): output and exit codes, as installed."""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import pytest

from tube_planner_daemon.cli import main

REPO = Path(__file__).resolve().parents[2]
TUBE_PLAN = REPO / ".venv" / "bin" / "tube-plan"

SOLVABLE = """\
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
"""

INFEASIBLE = "racks:\n  - name: main\n    state: [ '122', '2.2', '222' ]\n    goal: [ '.**', '*1*', '***' ]\n"
FROZEN = "racks:\n  - name: main\n    state: [ '11111', '11211', '11111', '11111' ]\n    goal: [ '*****', '**1**', '*****', '*****' ]\n"
OVER_CAPACITY = "racks:\n  - name: main\n    state: '1 1 .'\n    goal: '1 . .'\n"
RAGGED = "racks:\n  - name: main\n    state: |\n      1 . .\n      . .\n    goal: |\n      * * *\n      * * *\n"


def run(tmp_path: Path, text: str | None, *args: str) -> subprocess.CompletedProcess[str]:
    argv = [str(TUBE_PLAN)]
    if text is not None:
        f = tmp_path / "problem.yaml"
        f.write_text(text)
        argv.append(str(f))
    return subprocess.run(argv + list(args), capture_output=True, text=True, timeout=60, cwd=tmp_path)


@pytest.fixture(scope="module", autouse=True)
def _installed():
    if not TUBE_PLAN.exists():
        pytest.fail(f"{TUBE_PLAN} is missing: run make setup")


def one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_solved_text_and_json(tmp_path):
    proc = run(tmp_path, SOLVABLE)
    assert proc.returncode == 0 and proc.stderr == ""
    assert proc.stdout.startswith("solved: 4 moves (lower bound 4, optimal)")
    assert len(proc.stdout.strip().splitlines()) == 5
    proc = run(tmp_path, SOLVABLE, "--json", "--optimal", "--timeout", "5")
    assert proc.returncode == 0
    d = json.loads(proc.stdout)
    assert list(d) == ["status", "reason", "moves", "n_moves", "lower_bound", "optimal", "expanded", "time_s"]
    assert d["status"] == "solved" and d["n_moves"] == 4 == len(d["moves"]) and d["optimal"] is True
    assert set(d["moves"][0]) == {"type", "from", "to"}


def test_infeasible_exits_1(tmp_path):
    proc = run(tmp_path, INFEASIBLE, "--json")
    assert proc.returncode == 1
    d = json.loads(proc.stdout)
    assert d["status"] == "infeasible" and d["moves"] == [] and d["reason"].startswith("no sequence of legal moves")
    proc = run(tmp_path, INFEASIBLE)
    assert proc.returncode == 1 and proc.stdout.startswith("infeasible: no sequence of legal moves")


def test_frozen_tube_is_infeasible_without_search(tmp_path):
    proc = run(tmp_path, FROZEN)
    assert proc.returncode == 1 and proc.stderr == ""
    assert proc.stdout.strip() == (
        "infeasible: tube '2' at main[1,2] can never be picked: every filter pattern around it holds a "
        "tube that can never move (1 misplaced tubes are frozen, 16 tubes in all)"
    )


def test_timeout_exits_1(tmp_path):
    # a crowded 5x10 rack: the admissible search cannot finish within a tiny budget
    text = """\
racks:
  - name: main
    state: |
      1 2 1 1 2 2 1 1 . .
      1 1 . 2 1 1 1 1 . .
      . 2 . 1 . 1 . 2 . 1
      1 . . 1 2 1 1 2 . 1
      2 2 1 1 . . 1 1 . 1
    goal: |
      1 1 1 1 1 2 2 2 2 2
      1 1 1 1 1 2 2 2 2 2
      1 1 1 1 1 2 2 2 2 2
      1 1 1 1 1 2 2 2 2 2
      1 1 1 1 1 2 2 2 2 2
"""
    proc = run(tmp_path, text, "--json", "--optimal", "--timeout", "0.05")
    assert proc.returncode == 1
    d = json.loads(proc.stdout)
    assert d["status"] == "timeout" and d["optimal"] is False and d["reason"].startswith("no plan within 0.05 s")


@pytest.mark.parametrize(
    "text, args, message",
    [
        (OVER_CAPACITY, (), "tube-plan: type '1': 2 tubes but only 1 holes admit it"),
        (RAGGED, (), "tube-plan: rack 'main' state row 1: 2 holes, expected 3"),
        ("racks: [\n", (), None),  # malformed YAML: message checked below
        ("racks: []\n", (), None),
        (SOLVABLE.replace("name: main", "name: main\n  - name: main\n    state: '1'\n    goal: '1'"), (), None),
        (SOLVABLE, ("--timeout", "soon"), "tube-plan: error: argument --timeout: 'soon' is not a number of seconds "
                                          "(usage: tube-plan PROBLEM [--json] [--optimal] [--timeout S])"),
        (SOLVABLE, ("--figure", "x.png"), "tube-plan: error: --figure needs --combined SCENE "
                                          "(usage: tube-plan PROBLEM [--json] [--optimal] [--timeout S])"),
        (None, (), "tube-plan: error: missing PROBLEM (a problem file) "
                   "(usage: tube-plan PROBLEM [--json] [--optimal] [--timeout S])"),
        (SOLVABLE, ("--bogus",), "tube-plan: error: unrecognized arguments: --bogus "
                                 "(usage: tube-plan PROBLEM [--json] [--optimal] [--timeout S])"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, text, args, message):
    proc = run(tmp_path, text, *args)
    assert proc.returncode == 2
    line = one_line_error(proc)
    if message is not None:
        assert line == message
    else:
        assert line.startswith("tube-plan: ")


def test_bad_input_messages_name_the_problem(tmp_path):
    assert "malformed YAML at line 2" in one_line_error(run(tmp_path, "racks: [\n"))
    assert one_line_error(run(tmp_path, "racks: []\n")).endswith("no racks: 'racks' must be a non-empty list of racks")
    dup = "racks:\n  - {name: a, state: '1', goal: '1'}\n  - {name: a, state: '1', goal: '1'}\n"
    assert one_line_error(run(tmp_path, dup)) == "tube-plan: rack 'a': duplicate rack name (racks[0] and racks[1])"
    missing = run(tmp_path, None, str(tmp_path / "nope.yaml"))
    assert missing.returncode == 2 and one_line_error(missing).endswith("nope.yaml: cannot read: No such file or directory")


def test_invalid_with_json_still_prints_the_plan_object(tmp_path):
    proc = run(tmp_path, OVER_CAPACITY, "--json")
    assert proc.returncode == 2
    d = json.loads(proc.stdout)
    assert d["status"] == "invalid" and d["reason"] == "type '1': 2 tubes but only 1 holes admit it"
    assert one_line_error(proc) == "tube-plan: type '1': 2 tubes but only 1 holes admit it"


def test_combined_is_delegated(monkeypatch, capsys):
    # the hand-over itself: a stand-in module records the arguments it receives (the real
    # tube_planner_daemon.combined_cli belongs to the combined planner and is tested there)
    calls = []
    stand_in = types.ModuleType("tube_planner_daemon.combined_cli")
    stand_in.main = lambda argv: calls.append(argv) or 7  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "tube_planner_daemon.combined_cli", stand_in)
    assert main(["--combined", "scene.yaml", "--json", "--figure", "f.png"]) == 7
    assert calls == [["--combined", "scene.yaml", "--json", "--figure", "f.png"]]


def test_combined_not_importable_exits_2(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tube_planner_daemon.combined_cli", None)  # import fails
    assert main(["--combined", "scene.yaml"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tube-plan: --combined is not available: cannot import tube_planner_daemon.combined_cli")
    assert len(err.strip().splitlines()) == 1


def test_combined_rejects_a_problem_argument(capsys):
    assert main(["p.yaml", "--combined", "scene.yaml"]) == 2
    assert capsys.readouterr().err.startswith("tube-plan: error: --combined SCENE takes no PROBLEM")
