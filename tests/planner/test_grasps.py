"""Candidate grasps: generation, frames, the data tables and their loader."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from tube_common.config import load_tube_types
from tube_common.errors import ConfigError
from tube_planner_daemon.grasps import T_tube_tcp, generate_grasps, load_grasp_table, write_grasp_tables
from tube_planner_daemon.planner_config import GraspConfig, load_planner_config


def test_candidates_cover_rings_of_yaws_with_width_from_diameter():
    cfg = load_planner_config().grasps
    for tube in load_tube_types().values():
        cands = generate_grasps(tube, cfg)
        assert len(cands) == cfg.n_yaw * len(cfg.height_offsets_m) * len(cfg.tilts_rad)
        assert {c.ring for c in cands} == set(range(len(cfg.height_offsets_m) * len(cfg.tilts_rad)))
        for c in cands:
            assert c.spec.width_m == pytest.approx(max(tube.diameter_m, tube.cap_diameter_m) + 2 * cfg.clearance_m)
            assert 0.0 < c.spec.height_m < tube.height_m


def test_tcp_points_down_the_tube_tilted_about_the_closing_axis():
    cfg = load_planner_config().grasps
    tube = load_tube_types()["red_cap_13x75"]
    for c in generate_grasps(tube, cfg):
        T = T_tube_tcp(c.spec)
        approach = T[:3, 2]
        assert math.acos(-approach[2]) == pytest.approx(abs(c.spec.tilt_rad), abs=1e-9)
        assert abs(T[2, 0]) < 1e-12  # the closing axis x stays horizontal
        assert np.allclose(T[:3, 3], (0.0, 0.0, c.spec.height_m))


def test_tables_in_config_are_up_to_date(tmp_path):
    written = write_grasp_tables(tmp_path)
    assert written
    for path in written:
        fresh = yaml.safe_load(path.read_text())
        stored = load_grasp_table(fresh["tube_type"])
        assert [g["id"] for g in fresh["grasps"]] == [g.grasp_id for g in stored]
        assert [g["yaw_rad"] for g in fresh["grasps"]] == pytest.approx([g.spec.yaw_rad for g in stored])
        assert [g["height_m"] for g in fresh["grasps"]] == pytest.approx([g.spec.height_m for g in stored])


def test_missing_table_names_the_regeneration_command(tmp_path):
    with pytest.raises(ConfigError, match="grasps --write"):
        load_grasp_table("blue_cap_16x100", tmp_path)


def test_offset_off_the_tube_is_rejected():
    tube = load_tube_types()["red_cap_13x75"]
    bad = GraspConfig(n_yaw=4, height_offsets_m=(-0.2,), tilts_rad=(0.0,), clearance_m=0.004, grip_force_n=5.0)
    with pytest.raises(ConfigError, match="height_offsets_m"):
        generate_grasps(tube, bad)
