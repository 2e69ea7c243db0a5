"""Vision configuration (``config/vision.yaml``), validated once into frozen dataclasses."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from tube_common.config import RackType, TubeType, config_dir, load_rack_types, load_tube_types, load_yaml, require_number
from tube_common.errors import ConfigError

__all__ = ["GridSpec", "RackFitConfig", "LooseConfig", "VisionConfig", "load_vision_config", "parse_vision_config"]

_NON_FINITE = ("reject", "drop")


@dataclass(frozen=True)
class GridSpec:
    """The classifier's fixed-size input: a voxel grid over one hole's column (rack frame)."""

    xy_cells: int
    z_cells: int
    z_max_m: float  # [m] top of the column above the rack bottom
    inset_m: float  # [m] the hole cell shrunk by this on each side

    def as_dict(self) -> dict[str, float]:
        """Plain mapping, stored in the model file to check that a model fits the config."""
        return {"xy_cells": self.xy_cells, "z_cells": self.z_cells, "z_max_m": self.z_max_m, "inset_m": self.inset_m}


@dataclass(frozen=True)
class RackFitConfig:
    """Rack detection parameters (see ``config/vision.yaml``)."""

    rack_types: tuple[RackType, ...]
    band_m: float
    size_tolerance_m: float
    template_spacing_m: float
    icp_max_distance_m: tuple[float, ...]
    icp_iterations: int
    min_fitness: float
    max_rmse_m: float
    symmetry_margin: float
    reference_yaw_rad: float
    max_racks: int
    names: Mapping[int, Mapping[str, tuple[float, float]]]  # racks seen -> {name: anchor xy [m]}
    name_margin_m: float = 0.03  # [m] the naming must beat every other naming by this much in total distance


@dataclass(frozen=True)
class LooseConfig:
    """Detection of tubes outside the holes and of other objects (``loose`` in ``config/vision.yaml``).

    Attributes:
        rack_margin_m: points within this of a fitted rack's box (and at most this above its top) are the rack [m].
        standing_cap_tolerance_m: a hole column topping out this near a tube type's cap top is a standing tube [m].
        dbscan_eps_m / dbscan_min_points: clustering of the remaining (voxel-downsampled) points [m].
        merge_gap_m: clusters this near each other that are tube-shaped only together are one tube [m].
        min_points: clusters with fewer cloud points are noise.
        length_tolerance_m / width_tolerance_m / height_tolerance_m: how far a lying tube's measured
            length, width and top may lie outside the configured tube types' ranges [m].
        type_length_tolerance_m: a length this near exactly one type's height names that type [m].
    """

    rack_margin_m: float = 0.003
    standing_cap_tolerance_m: float = 0.006
    dbscan_eps_m: float = 0.008
    dbscan_min_points: int = 2
    merge_gap_m: float = 0.02
    min_points: int = 40
    length_tolerance_m: float = 0.012
    width_tolerance_m: float = 0.004
    height_tolerance_m: float = 0.005
    type_length_tolerance_m: float = 0.007


@dataclass(frozen=True)
class VisionConfig:
    """Everything recognition needs, validated.

    Attributes:
        workspace_min_world_m / workspace_max_world_m: crop box corners [m].
        table_z_world_m: table top height [m], or None to estimate it from each cloud.
        tube_types: type character -> tube type (geometry) for the problem format.
    """

    workspace_min_world_m: tuple[float, float, float]
    workspace_max_world_m: tuple[float, float, float]
    table_z_world_m: float | None
    above_table_min_m: float
    non_finite_points: str
    voxel_m: float
    dbscan_eps_m: float
    dbscan_min_points: int
    min_rack_fraction: float
    rack: RackFitConfig
    model_path: Path
    confidence_threshold: float
    min_points_per_hole: int
    empty_max_points_above_top: int
    grid: GridSpec
    tube_types: Mapping[str, TubeType]
    loose: LooseConfig = LooseConfig()

    @property
    def char_of_type(self) -> Mapping[str, str]:
        """Tube type name -> type character."""
        return {t.name: ch for ch, t in self.tube_types.items()}


def _section(raw: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = raw.get(key)
    if not isinstance(value, dict):
        raise ConfigError(f"{where}.{key}", "missing or not a mapping")
    return value


def _interval(table: Mapping[str, Any], key: str, where: str) -> tuple[float, float]:
    value = table.get(key)
    ok = isinstance(value, (list, tuple)) and len(value) == 2
    ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if not ok or not value[0] < value[1]:
        raise ConfigError(f"{where}.{key}", f"expected [low, high] with low < high, got {value!r}")
    return float(value[0]), float(value[1])


def parse_vision_config(
    raw: Any,
    where: str = "vision",
    *,
    rack_types: Mapping[str, RackType] | None = None,
    tube_types: Mapping[str, TubeType] | None = None,
    repo_root: Path | None = None,
) -> VisionConfig:
    """Validate a parsed ``vision.yaml``; a bad value raises :class:`ConfigError` naming its key."""
    if not isinstance(raw, dict):
        raise ConfigError(where, "expected a mapping")
    rack_types = load_rack_types() if rack_types is None else rack_types
    tube_types = load_tube_types() if tube_types is None else tube_types
    repo_root = Path(__file__).resolve().parents[2] if repo_root is None else repo_root
    ws = _section(raw, "workspace_world_m", where)
    bx, by, bz = (_interval(ws, k, f"{where}.workspace_world_m") for k in ("x", "y", "z"))
    table = raw.get("table_z_world_m", "estimate")
    if table == "estimate":
        table_z = None
    else:
        table_z = require_number(raw, "table_z_world_m", where, minimum=-2.0, maximum=2.0)
    non_finite = raw.get("non_finite_points", "reject")
    if non_finite not in _NON_FINITE:
        raise ConfigError(f"{where}.non_finite_points", f"{non_finite!r} is not one of {', '.join(_NON_FINITE)}")
    seg = _section(raw, "segmentation", where)
    s = f"{where}.segmentation"
    rk = _section(raw, "rack", where)
    r = f"{where}.rack"
    names_rt = rk.get("rack_types")
    if not isinstance(names_rt, list) or not names_rt:
        raise ConfigError(f"{r}.rack_types", "expected a non-empty list of rack type names")
    for name in names_rt:
        if name not in rack_types:
            raise ConfigError(f"{r}.rack_types", f"unknown rack type {name!r}; available: {', '.join(sorted(rack_types))}")
    dists = rk.get("icp_max_distance_m")
    if not (isinstance(dists, list) and dists and all(isinstance(d, (int, float)) and 0 < d < 0.05 for d in dists)):
        raise ConfigError(f"{r}.icp_max_distance_m", f"expected a list of distances in (0, 0.05) m, got {dists!r}")
    max_racks = int(require_number(rk, "max_racks", r, minimum=1, maximum=16, integer=True))
    raw_names = rk.get("names")
    if not isinstance(raw_names, dict):
        raise ConfigError(f"{r}.names", "expected a mapping: number of racks seen -> {rack name: [x, y] anchor}")
    names: dict[int, Mapping[str, tuple[float, float]]] = {}
    for count in range(1, max_racks + 1):
        table = raw_names.get(count, raw_names.get(str(count)))
        where_n = f"{r}.names.{count}"
        if not isinstance(table, dict) or len(table) != count:
            raise ConfigError(where_n, f"expected {count} rack name(s) with their [x, y] anchors, got {table!r}")
        entry: dict[str, tuple[float, float]] = {}
        for name, xy in table.items():
            if not (isinstance(name, str) and name and name.replace("_", "a").isalnum() and name == name.lower() and name.isascii()):
                raise ConfigError(where_n, f"rack name {name!r} is not [a-z0-9_]+")
            if not (isinstance(xy, list) and len(xy) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xy)):
                raise ConfigError(f"{where_n}.{name}", f"expected an anchor [x, y] in metres, got {xy!r}")
            entry[name] = (float(xy[0]), float(xy[1]))
        names[count] = MappingProxyType(entry)
    rack_cfg = RackFitConfig(
        rack_types=tuple(rack_types[n] for n in names_rt),
        band_m=require_number(rk, "band_m", r, minimum=0.0002, maximum=0.01),
        size_tolerance_m=require_number(rk, "size_tolerance_m", r, minimum=0.001, maximum=0.05),
        template_spacing_m=require_number(rk, "template_spacing_m", r, minimum=0.0002, maximum=0.005),
        icp_max_distance_m=tuple(float(d) for d in dists),
        icp_iterations=int(require_number(rk, "icp_iterations", r, minimum=1, maximum=500, integer=True)),
        name_margin_m=require_number(rk, "name_margin_m", r, minimum=0.0, maximum=0.5),
        min_fitness=require_number(rk, "min_fitness", r, minimum=0.0, maximum=1.0),
        max_rmse_m=require_number(rk, "max_rmse_m", r, minimum=0.00001, maximum=0.01),
        symmetry_margin=require_number(rk, "symmetry_margin", r, minimum=0.0, maximum=1.0),
        reference_yaw_rad=require_number(rk, "reference_yaw_rad", r, minimum=-7.0, maximum=7.0),
        max_racks=max_racks,
        names=MappingProxyType(names),
    )
    cl = _section(raw, "classifier", where)
    c = f"{where}.classifier"
    model = cl.get("model")
    if not isinstance(model, str) or not model:
        raise ConfigError(f"{c}.model", "expected a path to the model file")
    model_path = Path(model) if Path(model).is_absolute() else repo_root / model
    grid = GridSpec(
        xy_cells=int(require_number(cl, "xy_cells", c, minimum=2, maximum=32, integer=True)),
        z_cells=int(require_number(cl, "z_cells", c, minimum=4, maximum=128, integer=True)),
        z_max_m=require_number(cl, "z_max_m", c, minimum=0.02, maximum=0.5),
        inset_m=require_number(cl, "inset_m", c, minimum=0.0, maximum=0.005),
    )
    tt = raw.get("tube_types")
    if not isinstance(tt, dict) or not tt:
        raise ConfigError(f"{where}.tube_types", "expected a mapping of type character -> tube type name")
    chars: dict[str, TubeType] = {}
    for ch, name in tt.items():
        ch = str(ch)
        if len(ch) != 1 or ch not in "123456789":
            raise ConfigError(f"{where}.tube_types", f"type character {ch!r} is not one of 1-9")
        if name not in tube_types:
            raise ConfigError(f"{where}.tube_types.{ch}", f"unknown tube type {name!r}; available: {', '.join(sorted(tube_types))}")
        chars[ch] = tube_types[name]
    if len({t.name for t in chars.values()}) != len(chars):
        raise ConfigError(f"{where}.tube_types", "a tube type appears under two characters")
    lo = _section(raw, "loose", where)
    w = f"{where}.loose"
    loose = LooseConfig(
        rack_margin_m=require_number(lo, "rack_margin_m", w, minimum=0.0, maximum=0.02),
        standing_cap_tolerance_m=require_number(lo, "standing_cap_tolerance_m", w, minimum=0.0005, maximum=0.02),
        dbscan_eps_m=require_number(lo, "dbscan_eps_m", w, minimum=0.001, maximum=0.05),
        dbscan_min_points=int(require_number(lo, "dbscan_min_points", w, minimum=1, maximum=1000, integer=True)),
        merge_gap_m=require_number(lo, "merge_gap_m", w, minimum=0.0, maximum=0.1),
        min_points=int(require_number(lo, "min_points", w, minimum=1, maximum=100000, integer=True)),
        length_tolerance_m=require_number(lo, "length_tolerance_m", w, minimum=0.0, maximum=0.05),
        width_tolerance_m=require_number(lo, "width_tolerance_m", w, minimum=0.0, maximum=0.02),
        height_tolerance_m=require_number(lo, "height_tolerance_m", w, minimum=0.0, maximum=0.02),
        type_length_tolerance_m=require_number(lo, "type_length_tolerance_m", w, minimum=0.0, maximum=0.05),
    )
    return VisionConfig(
        workspace_min_world_m=(bx[0], by[0], bz[0]),
        workspace_max_world_m=(bx[1], by[1], bz[1]),
        table_z_world_m=table_z,
        above_table_min_m=require_number(raw, "above_table_min_m", where, minimum=0.0, maximum=0.05),
        non_finite_points=str(non_finite),
        voxel_m=require_number(seg, "voxel_m", s, minimum=0.0005, maximum=0.02),
        dbscan_eps_m=require_number(seg, "dbscan_eps_m", s, minimum=0.001, maximum=0.05),
        dbscan_min_points=int(require_number(seg, "dbscan_min_points", s, minimum=1, maximum=1000, integer=True)),
        min_rack_fraction=require_number(seg, "min_rack_fraction", s, minimum=0.05, maximum=1.0),
        rack=rack_cfg,
        model_path=model_path,
        confidence_threshold=require_number(cl, "confidence_threshold", c, minimum=0.0, maximum=1.0),
        min_points_per_hole=int(require_number(cl, "min_points_per_hole", c, minimum=0, maximum=10000, integer=True)),
        empty_max_points_above_top=int(require_number(cl, "empty_max_points_above_top", c, minimum=1, maximum=10000, integer=True)),
        grid=grid,
        tube_types=MappingProxyType(dict(sorted(chars.items()))),
        loose=loose,
    )


def load_vision_config(path: Path | None = None) -> VisionConfig:
    """Load ``config/vision.yaml`` (or ``path``) against the rack and tube configuration."""
    path = Path(path) if path is not None else config_dir() / "vision.yaml"
    return parse_vision_config(load_yaml(path), where=path.name.removesuffix(".yaml"))
