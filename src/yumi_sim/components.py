"""The cell's components as configuration (``components`` in ``config/sim.yaml``), ROS-free.

Each entry names a factory that builds one component (``tick(sim_time_s)``, ``close()``) and,
optionally, a ROS adapter that the node calls once ROS is up (to offer the component's
services or topics). Components are built in list order; a factory sees the components built
before it (by name), so that e.g. the fault injector can reach the EGM controllers::

    components:
      - name: egm_left
        factory: yumi_sim.egm_controller:make_component   # factory(ctx) -> component
        ros: yumi_sim.egm_controller:attach_ros           # optional: attach(ctx, component)
        params: {arm: left}                               # optional, passed as ctx.params

``ctx`` is a :class:`ComponentContext`. A plain string ``"module:function"`` is an entry
with only a factory, named after the function.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping

from tube_common.config import config_dir, load_yaml
from tube_common.errors import ConfigError

__all__ = ["ComponentSpec", "ComponentContext", "load_component_specs", "build_components"]


@dataclass(frozen=True)
class ComponentSpec:
    """One configured component: its name, factory, optional ROS adapter and parameters."""

    name: str
    factory: Callable[["ComponentContext"], Any]
    ros: Callable[["ComponentContext", Any], Any] | None = None
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class ComponentContext:
    """What a factory (and a ROS adapter) gets.

    Attributes:
        world: the ``yumi_sim.world.SimWorld``.
        params: this entry's ``params`` (read-only).
        components: components built so far, by name (read-only view).
        cell: the ``yumi_sim.cell.SimCell`` (None while factories run; set before ROS adapters
            run: hold ``cell.lock`` when touching the world from a ROS callback).
    """

    world: Any
    params: Mapping[str, Any]
    components: Mapping[str, Any]
    cell: Any = None


def _resolve(ref: Any, key: str) -> Callable[..., Any]:
    if not isinstance(ref, str) or ref.count(":") != 1:
        raise ConfigError(key, f"expected 'module:function', got {ref!r}")
    module_name, func_name = ref.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(key, f"cannot import {module_name}: {exc}") from None
    func = getattr(module, func_name, None)
    if not callable(func):
        raise ConfigError(key, f"{module_name} has no function {func_name}")
    return func


def parse_component_specs(entries: Any) -> list[ComponentSpec]:
    """Validate the ``components`` list (see the module docstring); raises ConfigError naming the entry."""
    if entries is None:
        return []
    if not isinstance(entries, list):
        raise ConfigError("sim.components", "expected a list of components")
    specs: list[ComponentSpec] = []
    for i, entry in enumerate(entries):
        key = f"sim.components[{i}]"
        if isinstance(entry, str):
            entry = {"name": entry.rsplit(":", 1)[-1], "factory": entry}
        if not isinstance(entry, dict):
            raise ConfigError(key, f"expected 'module:function' or a mapping with name and factory, got {entry!r}")
        unknown = set(entry) - {"name", "factory", "ros", "params"}
        if unknown:
            raise ConfigError(key, f"unknown keys {', '.join(sorted(map(str, unknown)))} (name, factory, ros, params)")
        name = entry.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{key}.name", "missing")
        if any(s.name == name for s in specs):
            raise ConfigError(f"{key}.name", f"duplicate component name {name!r}")
        params = entry.get("params") or {}
        if not isinstance(params, dict):
            raise ConfigError(f"{key}.params", "expected a mapping")
        specs.append(ComponentSpec(
            name=name,
            factory=_resolve(entry.get("factory"), f"{key}.factory"),
            ros=_resolve(entry["ros"], f"{key}.ros") if entry.get("ros") is not None else None,
            params=MappingProxyType(dict(params)),
        ))
    return specs


def load_component_specs(path: Path | None = None) -> list[ComponentSpec]:
    """The components of ``config/sim.yaml`` (or ``path``); raises ConfigError naming a bad entry."""
    raw = load_yaml(path if path is not None else config_dir() / "sim.yaml")
    return parse_component_specs(raw.get("components") if isinstance(raw, dict) else None)


def build_components(specs: list[ComponentSpec], world: Any) -> dict[str, tuple[Any, ComponentContext]]:
    """Build every component in order: name -> (component, its context).

    If a factory raises, the components built so far are closed and the error propagates.
    """
    built: dict[str, tuple[Any, ComponentContext]] = {}
    view: dict[str, Any] = {}
    try:
        for spec in specs:
            ctx = ComponentContext(world=world, params=spec.params, components=MappingProxyType(view))
            component = spec.factory(ctx)
            for method in ("tick", "close"):
                if not callable(getattr(component, method, None)):
                    raise ConfigError(f"sim.components {spec.name}", f"the factory's result has no {method}()")
            built[spec.name] = (component, ctx)
            view[spec.name] = component
    except BaseException:
        for component, _ in reversed(list(built.values())):
            try:
                component.close()
            except Exception:
                pass
        raise
    return built
