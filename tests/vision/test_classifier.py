"""Model files: round trip, and every way a model can fail to match the configuration."""

from __future__ import annotations

import dataclasses
from types import MappingProxyType

import numpy as np
import pytest
import torch

from tube_common.config import load_tube_types
from tube_common.errors import ConfigError
from tube_vision.classifier import EMPTY_CLASS, load_classifier, new_classifier


def _model(cfg, names=None, seed=0):
    names = names if names is not None else [t.name for t in cfg.tube_types.values()]
    return new_classifier(cfg.grid, names, seed, {"note": "untrained"})


def test_round_trip_gives_the_same_answers(tmp_path, vision_cfg):
    model = _model(vision_cfg)
    path = tmp_path / "m.pt"
    model.save(path)
    back = load_classifier(path, vision_cfg)
    assert back.classes == model.classes and back.classes[0] == EMPTY_CLASS
    x = np.random.default_rng(0).random((7, 1, vision_cfg.grid.z_cells, vision_cfg.grid.xy_cells, vision_cfg.grid.xy_cells)).astype(np.float32)
    a_idx, a_conf = model.predict(x)
    b_idx, b_conf = back.predict(x)
    assert np.array_equal(a_idx, b_idx) and np.allclose(a_conf, b_conf)
    assert np.all((a_conf >= 0) & (a_conf <= 1))
    assert back.info["note"] == "untrained"


def test_model_missing_a_configured_type_is_refused(tmp_path, vision_cfg):
    path = tmp_path / "m.pt"
    _model(vision_cfg, names=["blue_cap_16x100", "red_cap_13x75"]).save(path)
    with pytest.raises(ConfigError) as err:
        load_classifier(path, vision_cfg)
    assert "do not match the configured tube types" in str(err.value)
    assert "purple_cap_15x90" in str(err.value)


def test_model_knowing_an_unconfigured_type_is_refused(tmp_path, vision_cfg):
    path = tmp_path / "m.pt"
    _model(vision_cfg).save(path)
    tubes = load_tube_types()
    fewer = dataclasses.replace(vision_cfg, tube_types=MappingProxyType({"1": tubes["blue_cap_16x100"], "2": tubes["red_cap_13x75"]}))
    with pytest.raises(ConfigError, match="not configured in vision.tube_types: purple_cap_15x90"):
        load_classifier(path, fewer)


def test_model_with_another_grid_is_refused(tmp_path, vision_cfg):
    path = tmp_path / "m.pt"
    other = dataclasses.replace(vision_cfg.grid, z_cells=vision_cfg.grid.z_cells + 4)
    new_classifier(other, [t.name for t in vision_cfg.tube_types.values()], 0).save(path)
    with pytest.raises(ConfigError, match="retrain"):
        load_classifier(path, vision_cfg)


def test_missing_corrupt_and_foreign_files(tmp_path, vision_cfg):
    with pytest.raises(ConfigError, match="no such file"):
        load_classifier(tmp_path / "none.pt", vision_cfg)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(ConfigError, match="cannot read the model file"):
        load_classifier(bad, vision_cfg)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ConfigError, match="not a tube classifier"):
        load_classifier(foreign, vision_cfg)


def test_seeded_initialisation_is_reproducible(vision_cfg):
    a, b = _model(vision_cfg, seed=3), _model(vision_cfg, seed=3)
    for pa, pb_ in zip(a.net.parameters(), b.net.parameters()):
        assert torch.equal(pa, pb_)
