"""Vision and sensor configuration: the shipped files load; every bad value names its key."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from tube_common.config import config_dir
from tube_common.errors import ConfigError
from tube_vision.config import load_vision_config, parse_vision_config
from tube_vision.sensor import load_sensor_config, parse_sensor_config


def _raw(name):
    return yaml.safe_load((config_dir() / name).read_text())


def test_shipped_configs_load():
    cfg = load_vision_config()
    sensor = load_sensor_config()
    assert cfg.rack.rack_types[0].name == "rack_5x10"
    assert set(cfg.tube_types) == {"1", "2", "3"}
    assert (sensor.width_px, sensor.height_px) == (1032, 772)
    assert 0.458 <= sensor.range_min_m < sensor.range_max_m <= 1.118
    # the sensor stands within its range above the table (z = 0)
    assert sensor.range_min_m < sensor.T_world_sensor[2, 3] < sensor.range_max_m
    assert not sensor.T_world_sensor.flags.writeable


def _set(raw, path, value):
    d = raw
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    for k in keys[:-1]:
        d = d[k]
    if value is KeyError:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value
    return raw


# (dotted key, bad value, text the error must contain)
VISION_CASES = [
    ("workspace_world_m.x", [0.5, 0.1], "vision.workspace_world_m.x"),
    ("table_z_world_m", "somewhere", "vision.table_z_world_m"),
    ("non_finite_points", "ignore", "vision.non_finite_points"),
    ("segmentation.dbscan_eps_m", -1.0, "vision.segmentation.dbscan_eps_m"),
    ("rack.rack_types", ["rack_9x9"], "unknown rack type 'rack_9x9'"),
    ("rack.icp_max_distance_m", [], "vision.rack.icp_max_distance_m"),
    ("rack.names", ["main"], "vision.rack.names"),
    ("rack.names.1", {"Main": [0.4, 0.0]}, "rack name 'Main'"),
    ("rack.names.2", {"a": [0.4, 0.1]}, "vision.rack.names.2"),
    ("rack.names.1", {"main": "centre"}, "vision.rack.names.1.main"),
    ("rack.max_racks", 5, "vision.rack.names.3"),
    ("classifier.confidence_threshold", 1.5, "vision.classifier.confidence_threshold"),
    ("classifier.z_cells", KeyError, "vision.classifier.z_cells: missing"),
    ("tube_types", {"x": "blue_cap_16x100"}, "type character 'x'"),
    ("tube_types", {"1": "green_cap"}, "unknown tube type 'green_cap'"),
    ("tube_types", {"1": "blue_cap_16x100", "2": "blue_cap_16x100"}, "two characters"),
    ("loose", KeyError, "vision.loose: missing or not a mapping"),
    ("loose.rack_margin_m", 0.5, "vision.loose.rack_margin_m"),
    ("loose.min_points", 0, "vision.loose.min_points"),
    ("loose.dbscan_min_points", 2.5, "vision.loose.dbscan_min_points"),
    ("loose.length_tolerance_m", KeyError, "vision.loose.length_tolerance_m: missing"),
    ("loose.type_length_tolerance_m", "big", "vision.loose.type_length_tolerance_m"),
]


@pytest.mark.parametrize("key,value,text", VISION_CASES)
def test_bad_vision_values_name_their_key(key, value, text):
    raw = _set(copy.deepcopy(_raw("vision.yaml")), key, value)
    with pytest.raises(ConfigError) as err:
        parse_vision_config(raw)
    assert text in str(err.value)


SENSOR_CASES = [
    ("resolution.width_px", 0, "sensor.resolution.width_px"),
    ("intrinsics.fx_px", "big", "sensor.intrinsics.fx_px"),
    ("range_m.max", 0.3, "sensor.range_m"),
    ("T_world_sensor.xyz_m", [0.0, 0.0], "sensor.T_world_sensor.xyz_m"),
    ("noise.depth_sigma_m", float("nan"), "sensor.noise.depth_sigma_m"),
    ("noise.transparent_keep_fraction", 2.0, "sensor.noise.transparent_keep_fraction"),
    ("renderer", "opengl", "unknown renderer 'opengl'"),
]


@pytest.mark.parametrize("key,value,text", SENSOR_CASES)
def test_bad_sensor_values_name_their_key(key, value, text):
    raw = _set(copy.deepcopy(_raw("sensor.yaml")), key, value)
    with pytest.raises(ConfigError) as err:
        parse_sensor_config(raw)
    assert text in str(err.value)


def test_sensor_with_pose_keeps_the_rest():
    sensor = load_sensor_config()
    T = np.eye(4)
    moved = sensor.with_pose(T)
    assert np.array_equal(moved.T_world_sensor, T) and moved.fx_px == sensor.fx_px
