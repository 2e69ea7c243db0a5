"""Loading of the cell's geometry configuration into frozen dataclasses.

Configuration is read once, validated once, and every bad value names its key.
The configuration folder is ``config/`` at the top of the repository unless the
environment variable ``TUBE_CONFIG_DIR`` names another one.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import yaml

from tube_common.errors import ConfigError

__all__ = [
    "RackType",
    "TubeType",
    "config_dir",
    "load_yaml",
    "load_rack_types",
    "load_tube_types",
    "require_number",
]


def config_dir() -> Path:
    """Return the configuration folder (``$TUBE_CONFIG_DIR`` or the repository's ``config/``)."""
    env = os.environ.get("TUBE_CONFIG_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "config"


def load_yaml(path: Path) -> Any:
    """Read one YAML file; a missing file or a syntax error raises :class:`ConfigError`."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(str(path), f"malformed YAML{where}") from None


def require_number(
    table: Mapping[str, Any],
    key: str,
    where: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    integer: bool = False,
) -> float:
    """Fetch ``table[key]`` as a finite number within bounds, or raise naming ``where.key``."""
    path = f"{where}.{key}"
    if key not in table:
        raise ConfigError(path, "missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(path, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(path, f"expected a finite number, got {value!r}")
    if integer and int(value) != value:
        raise ConfigError(path, f"expected a whole number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(path, f"{value!r} is below the minimum {minimum!r}")
    if maximum is not None and value > maximum:
        raise ConfigError(path, f"{value!r} is above the maximum {maximum!r}")
    return int(value) if integer else float(value)


def _rgba(table: Mapping[str, Any], key: str, where: str) -> tuple[float, float, float, float]:
    value = table.get(key, [0.7, 0.7, 0.7, 1.0])
    if not (isinstance(value, (list, tuple)) and len(value) == 4):
        raise ConfigError(f"{where}.{key}", f"expected four numbers r, g, b, a, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
            raise ConfigError(f"{where}.{key}", f"each of r, g, b, a must lie in [0, 1], got {value!r}")
    return tuple(float(v) for v in value)  # type: ignore[return-value]


@dataclass(frozen=True)
class RackType:
    """Geometry of one kind of rack. Lengths in metres; see ``config/racks.yaml`` for the frame."""

    name: str
    rows: int
    cols: int
    pitch_x_m: float
    pitch_y_m: float
    wall_m: float
    border_m: float
    height_m: float
    base_m: float
    mass_kg: float
    color_rgba: tuple[float, float, float, float]

    @property
    def size_x_m(self) -> float:
        """Outer length of the rack along x [m]."""
        return self.cols * self.pitch_x_m + self.wall_m + 2.0 * self.border_m

    @property
    def size_y_m(self) -> float:
        """Outer width of the rack along y [m]."""
        return self.rows * self.pitch_y_m + self.wall_m + 2.0 * self.border_m

    @property
    def hole_x_m(self) -> float:
        """Inner size of a hole cell along x [m]."""
        return self.pitch_x_m - self.wall_m

    @property
    def hole_y_m(self) -> float:
        """Inner size of a hole cell along y [m]."""
        return self.pitch_y_m - self.wall_m

    def hole_center_in_rack(self, row: int, col: int) -> tuple[float, float, float]:
        """Centre of hole (row, col) on the hole floor, in the rack frame [m]."""
        if not (0 <= row < self.rows and 0 <= col < self.cols):
            raise ConfigError(
                f"racks.{self.name}", f"hole ({row}, {col}) outside the {self.rows}x{self.cols} grid"
            )
        x = (col - (self.cols - 1) / 2.0) * self.pitch_x_m
        y = ((self.rows - 1) / 2.0 - row) * self.pitch_y_m
        return (x, y, self.base_m)


@dataclass(frozen=True)
class TubeType:
    """One kind of tube: a cylinder body with a cap. Lengths in metres."""

    name: str
    diameter_m: float
    height_m: float
    cap_height_m: float
    cap_diameter_m: float
    mass_kg: float
    grasp_below_top_m: float
    body_rgba: tuple[float, float, float, float]
    cap_rgba: tuple[float, float, float, float]


def _parse_rack_type(name: str, table: Any) -> RackType:
    where = f"racks.{name}"
    if not isinstance(table, dict):
        raise ConfigError(where, "expected a mapping")
    num = lambda key, **kw: require_number(table, key, where, **kw)  # noqa: E731
    rack = RackType(
        name=name,
        rows=int(num("rows", minimum=1, maximum=64, integer=True)),
        cols=int(num("cols", minimum=1, maximum=64, integer=True)),
        pitch_x_m=num("pitch_x_m", minimum=0.005, maximum=0.1),
        pitch_y_m=num("pitch_y_m", minimum=0.005, maximum=0.1),
        wall_m=num("wall_m", minimum=0.0005, maximum=0.01),
        border_m=num("border_m", minimum=0.0, maximum=0.05),
        height_m=num("height_m", minimum=0.01, maximum=0.2),
        base_m=num("base_m", minimum=0.001, maximum=0.05),
        mass_kg=num("mass_kg", minimum=0.01, maximum=10.0),
        color_rgba=_rgba(table, "color_rgba", where),
    )
    if rack.base_m >= rack.height_m:
        raise ConfigError(f"{where}.base_m", "the hole floor must lie below the rack top (height_m)")
    return rack


def _parse_tube_type(name: str, table: Any) -> TubeType:
    where = f"tubes.{name}"
    if not isinstance(table, dict):
        raise ConfigError(where, "expected a mapping")
    num = lambda key, **kw: require_number(table, key, where, **kw)  # noqa: E731
    tube = TubeType(
        name=name,
        diameter_m=num("diameter_m", minimum=0.003, maximum=0.05),
        height_m=num("height_m", minimum=0.02, maximum=0.3),
        cap_height_m=num("cap_height_m", minimum=0.0, maximum=0.1),
        cap_diameter_m=num("cap_diameter_m", minimum=0.003, maximum=0.06),
        mass_kg=num("mass_kg", minimum=0.001, maximum=0.5),
        grasp_below_top_m=num("grasp_below_top_m", minimum=0.0, maximum=0.1),
        body_rgba=_rgba(table, "body_rgba", where),
        cap_rgba=_rgba(table, "cap_rgba", where),
    )
    if tube.cap_height_m >= tube.height_m:
        raise ConfigError(f"{where}.cap_height_m", "the cap must be shorter than the tube")
    if tube.grasp_below_top_m >= tube.height_m:
        raise ConfigError(f"{where}.grasp_below_top_m", "the grasp must lie on the tube")
    return tube


@lru_cache(maxsize=8)
def load_rack_types(path: Path | None = None) -> Mapping[str, RackType]:
    """Load ``config/racks.yaml`` (or ``path``) into ``{name: RackType}``."""
    path = Path(path) if path is not None else config_dir() / "racks.yaml"
    raw = load_yaml(path)
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(str(path), "expected a non-empty mapping of rack types")
    return {str(name): _parse_rack_type(str(name), table) for name, table in raw.items()}


@lru_cache(maxsize=8)
def load_tube_types(path: Path | None = None) -> Mapping[str, TubeType]:
    """Load ``config/tubes.yaml`` (or ``path``) into ``{name: TubeType}``."""
    path = Path(path) if path is not None else config_dir() / "tubes.yaml"
    raw = load_yaml(path)
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(str(path), "expected a non-empty mapping of tube types")
    return {str(name): _parse_tube_type(str(name), table) for name, table in raw.items()}
