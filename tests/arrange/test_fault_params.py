"""Fault-injection parameters: defaults, and every bad input named."""

import pytest

from tube_common.errors import TubeError
from yumi_sim.fault_injection import FAULT_KINDS, parse_params


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_every_kind_has_defaults(kind):
    params = parse_params(kind, "")
    assert isinstance(params, dict) and params


@pytest.mark.parametrize(
    "kind, params, message",
    [
        ("melt", "", "unknown fault kind 'melt'; kinds: overload, slip, rack_shift, egm_loss, egm_timeout, can_silence, misdetect"),
        ("overload", "{speed: 3}", "overload has no parameter 'speed'; parameters: arm, delay_s"),
        ("overload", "{delay_s: -1}", "overload.delay_s must be >= 0, got -1"),
        ("overload", "{arm: middle}", "overload.arm must be left or right, got 'middle'"),
        ("egm_loss", "{n: 0}", "egm_loss.n must be a whole number >= 1, got 0"),
        ("misdetect", "{type: 0}", "misdetect.type must be a tube type character 1-9, got 0"),
        ("misdetect", "{hole: [1]}", "misdetect.hole must be [row, col], got [1]"),
        ("slip", "[1, 2]", "params_yaml of slip must be a mapping, e.g. '{delay_s: 0.5}'"),
        ("slip", "{a: [", "params_yaml of slip does not parse as YAML"),
        ("rack_shift", "{dx_m: .nan}", "rack_shift.dx_m must be a finite number, got nan"),
    ],
)
def test_bad_parameters_are_named(kind, params, message):
    with pytest.raises(TubeError) as exc:
        parse_params(kind, params)
    assert str(exc.value) == message


def test_values_override_defaults():
    p = parse_params("egm_timeout", "{duration_s: 2.5, arm: left}")
    assert p["duration_s"] == 2.5 and p["arm"] == "left" and p["delay_s"] == 0.5
