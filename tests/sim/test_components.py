"""Components from configuration: order, lookup by name, ROS adapters, errors naming the entry."""

from __future__ import annotations

import pytest

from tube_common.errors import ConfigError
from yumi_sim.components import build_components, load_component_specs, parse_component_specs

FIX = "sim_component_fixture"


def test_the_shipped_config_parses():
    assert isinstance(load_component_specs(), list)


def test_components_are_built_in_order_and_see_the_earlier_ones():
    specs = parse_component_specs([
        {"name": "counter", "factory": f"{FIX}:make_counter", "ros": f"{FIX}:attach", "params": {"arm": "left"}},
        f"{FIX}:make_watcher",
    ])
    assert [s.name for s in specs] == ["counter", "make_watcher"]
    world = object()
    built = build_components(specs, world)
    counter, ctx = built["counter"]
    watcher, _ = built["make_watcher"]
    assert watcher.watched is counter and ctx.world is world and ctx.params == {"arm": "left"}
    ctx.cell = "the cell"
    specs[0].ros(ctx, counter)
    assert counter.attached == "the cell"


def test_a_failing_factory_closes_what_was_built():
    import sim_component_fixture as fix

    made = []
    original = fix.make_counter
    fix.make_counter = lambda ctx: made.append(original(ctx)) or made[-1]
    try:
        specs = parse_component_specs([f"{FIX}:make_counter", f"{FIX}:make_broken"])
        with pytest.raises(RuntimeError, match="factory failed"):
            build_components(specs, object())
    finally:
        fix.make_counter = original
    assert made and made[0].closed


@pytest.mark.parametrize("entries,words", [
    ("not a list", "expected a list"),
    ([f"{FIX}"], "expected 'module:function'"),
    (["no_such_module_xyz:f"], "cannot import no_such_module_xyz"),
    ([f"{FIX}:nope"], "has no function nope"),
    ([{"name": "a", "factory": f"{FIX}:make_counter", "colour": "red"}], "unknown keys colour"),
    ([{"factory": f"{FIX}:make_counter"}], "sim.components[0].name: missing"),
    ([f"{FIX}:make_counter", f"{FIX}:make_counter"], "duplicate component name"),
])
def test_bad_entries_name_the_entry(entries, words):
    with pytest.raises(ConfigError) as info:
        parse_component_specs(entries)
    assert words in str(info.value) and "sim.components" in str(info.value)


def test_a_factory_result_must_be_a_component():
    with pytest.raises(ConfigError, match="no tick"):
        build_components(parse_component_specs([f"{FIX}:make_not_a_component"]), object())


def test_the_tube_watch_component_samples_every_n_ticks_and_keeps_events_until_reported():
    from yumi_sim.cell_components import tube_watch_component

    class World:
        def __init__(self):
            self.calls = []

        def watch_tubes(self, during=None):
            self.calls.append(during)
            return ("event",) if len(self.calls) == 2 else ()

    world = World()
    ctx = type("Ctx", (), {"world": world, "params": {"every_ticks": 3}})()
    watch = tube_watch_component(ctx)
    watch.during = "move 1"
    for k in range(9):
        watch.tick(k * 0.004)
    assert world.calls == ["move 1"] * 3 and watch.pending == ["event"]
    seen = []
    watch.report = seen.append
    world.calls = [None]  # the next sample reports again
    for k in range(3):
        watch.tick(k * 0.004)
    assert seen == ["event"]


@pytest.mark.parametrize("every", [0, 251, 2.5, True, "5"])
def test_the_tube_watch_component_refuses_a_bad_sampling_period(every):
    from yumi_sim.cell_components import tube_watch_component

    ctx = type("Ctx", (), {"world": None, "params": {"every_ticks": every}})()
    with pytest.raises(ConfigError, match="tube_watch.params.every_ticks"):
        tube_watch_component(ctx)
