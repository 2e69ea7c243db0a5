"""The exploration record: ids in the seed's style, colours, plain form, the Figure S3 drawing."""

from __future__ import annotations

import pytest

from tube_planner_daemon.exploration import ExplorationRecord, draw_exploration, step_colour


def _record() -> ExplorationRecord:
    rec = ExplorationRecord()
    rec.task_plan("solved", 0.01, n_moves=3)
    rec.step("GR", 0, "success", 0.1, "1: a[0,0] -> a[0,1]")
    rec.step("MP", 0, "success", 0.2, "1: a[0,0] -> a[0,1]")
    rec.step("GR", 1, "success", 0.1, "2: a[1,0] -> a[1,1]")
    rec.step("MP", 1, "failed", 0.3, "2: a[1,0] -> a[1,1]", reason="transit: timeout")
    rec.task_plan("solved", 0.01, n_moves=2)
    rec.step("GR", 0, "failed", 0.1, "2: a[1,0] -> a[2,2]")
    rec.task_plan("solved", 0.01, n_moves=2)
    rec.step("GR", 0, "success", 0.1, "2: a[1,0] -> a[3,3]")
    rec.step("MP", 0, "success", 0.1, "2: a[1,0] -> a[3,3]")
    return rec


def test_ids_follow_the_seed():
    rec = _record()
    assert [a.attempt_id for a in rec.attempts] == [
        "TP1", "GR1.0", "MP1.0", "GR1.1", "MP1.1", "TP2", "GR2.0", "TP3", "GR3.0", "MP3.0"]
    assert rec.n_task_plans == 3 and rec.n_reexplorations == 2


def test_colours_blue_orange_red():
    rec = {a.attempt_id: a for a in _record().attempts}
    assert step_colour(rec["GR1.0"], rec["MP1.0"]) == "blue"
    assert step_colour(rec["GR1.1"], rec["MP1.1"]) == "orange"
    assert step_colour(rec["GR2.0"], None) == "red"


def test_plain_form_round_trips():
    rec = _record()
    back = ExplorationRecord.from_dict(rec.to_dict())
    assert back.attempts == rec.attempts and back.to_dict() == rec.to_dict()


def test_misuse_raises():
    rec = ExplorationRecord()
    with pytest.raises(ValueError, match="needs a TP first"):
        rec.step("GR", 0, "success", 0.0, "")
    rec.task_plan("solved", 0.0)
    with pytest.raises(ValueError, match="not GR or MP"):
        rec.step("XX", 0, "success", 0.0, "")


def test_figure_is_written(tmp_path):
    out = draw_exploration(_record(), tmp_path / "record.png", title="crafted")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
