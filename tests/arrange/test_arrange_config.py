"""config/arrange.yaml is validated once, at start-up, with errors that name the key."""

from __future__ import annotations

import pytest
import yaml

from tube_common.config import config_dir
from tube_common.errors import ConfigError
from tube_exec.node import load_arrange_config


def _write(tmp_path, **arrange):
    raw = yaml.safe_load((config_dir() / "arrange.yaml").read_text())
    raw["arrange"].update(arrange)
    path = tmp_path / "arrange.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_the_shipped_config_plans_ahead():
    assert load_arrange_config().settings.plan_ahead is True


def test_plan_ahead_can_be_switched_off(tmp_path):
    assert load_arrange_config(_write(tmp_path, plan_ahead=False)).settings.plan_ahead is False


@pytest.mark.parametrize("value", ["yes", 1, None])
def test_plan_ahead_must_be_a_boolean(tmp_path, value):
    with pytest.raises(ConfigError, match=r"arrange.plan_ahead must be true or false, got"):
        load_arrange_config(_write(tmp_path, plan_ahead=value))
