"""Tiny component factories for tests/sim/test_components.py (referenced by 'module:function')."""

from __future__ import annotations


class Counter:
    def __init__(self, ctx):
        self.ctx, self.ticks, self.closed, self.attached = ctx, 0, False, None

    def tick(self, sim_time_s):
        self.ticks += 1

    def close(self):
        self.closed = True


def make_counter(ctx):
    return Counter(ctx)


def make_watcher(ctx):
    """Needs the component called 'counter' built before it."""
    watcher = Counter(ctx)
    watcher.watched = ctx.components["counter"]
    return watcher


def attach(ctx, component):
    component.attached = ctx.cell


def make_broken(ctx):
    raise RuntimeError("factory failed")


def make_not_a_component(ctx):
    return object()
