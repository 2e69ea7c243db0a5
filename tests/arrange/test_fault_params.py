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
        ("melt", "", "unknown fault kind 'melt'; kinds: overload, slip, rack_shift, egm_loss, egm_timeout, can_silence, can_mute, misdetect"),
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


def test_misdetect_picks_an_empty_hole_of_the_real_world_and_serves_one_scan():
    """The default misdetect (no hole given) on the pybullet world: a phantom cap, for one scan."""
    from tube_common.config import config_dir
    from yumi_sim.cell_components import phantom_cap_points
    from yumi_sim.fault_injection import FaultInjector
    from yumi_sim.scene import load_scene
    from yumi_sim.world import SimWorld

    world = SimWorld(load_scene(config_dir() / "scenes" / "small.yaml"))
    try:
        inj = FaultInjector(world, {}, None,
                            cloud_phantom=lambda rack, r, c, t: phantom_cap_points(world, rack, r, c, t))
        inj.schedule("misdetect", -1, "{type: 2}")
        inj.tick(world.sim_time_s)
        assert inj.pending == 0 and inj.events[0].kind == "misdetect"
        pts = inj.take_phantom_points()
        assert pts is not None and pts.shape[1] == 3 and len(pts) > 50
        assert inj.take_phantom_points() is None  # one scan only
    finally:
        world.close()
