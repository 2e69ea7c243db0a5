"""``tube-plan --combined`` as a subprocess: JSON plan, figure, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

SCENE = """\
racks:
  - name: main
    rack_type: rack_5x10
    pose: {xyz: [0.40, 0.0, 0.0], rpy: [0.0, 0.0, -1.5707963]}
    state: |
      1 . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . 2
    goal: |
      . . . . 1 . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . 2 . . . . .
tube_types:
  "1": blue_cap_16x100
  "2": red_cap_13x75
"""


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tube_planner_daemon.combined_cli", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=120, env={"PYTHONPATH": str(REPO / "src"), "PATH": "/usr/bin:/bin"})


def test_json_plan_and_figure(tmp_path):
    scene = tmp_path / "scene.yaml"
    scene.write_text(SCENE)
    fig = tmp_path / "record.png"
    proc = _run("--combined", str(scene), "--json", "--figure", str(fig))
    assert proc.returncode == 0, proc.stderr
    plan = json.loads(proc.stdout)
    assert plan["status"] == "solved" and plan["n_moves"] == 2
    assert {m["arm"] for m in plan["moves"]} <= {"left", "right"}
    assert all(m["steps"] and "grasp" in m for m in plan["moves"])
    assert plan["exploration"]["attempts"][0]["id"] == "TP1"
    assert fig.exists() and fig.stat().st_size > 1000


@pytest.mark.parametrize("content, message", [
    (None, "cannot read"),
    ("racks: [", "malformed YAML"),
    (SCENE.replace("    rack_type: rack_5x10\n", ""), "rack_type"),
    (SCENE.replace('  "2": red_cap_13x75\n', ""), "tube type '2'"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, content, message):
    scene = tmp_path / "scene.yaml"
    if content is not None:
        scene.write_text(content)
    proc = _run("--combined", str(scene))
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], proc.stderr
