"""Calibration and model of the PhoXi M scanner, loaded once from ``config/sensor.yaml``.

Used by the simulated scanner (``yumi_sim.phoxi``) to render and by vision to map clouds from
the sensor frame (optical frame: z forward, x right, y down) into the world.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tube_common.config import config_dir, load_yaml, require_number
from tube_common.errors import ConfigError
from tube_vision.geometry import make_transform

__all__ = ["SensorNoise", "SensorConfig", "load_sensor_config", "parse_sensor_config"]


@dataclass(frozen=True)
class SensorNoise:
    """Noise model of structured light on this cell's surfaces (see ``config/sensor.yaml``)."""

    depth_sigma_m: float
    transparent_alpha_below: float
    transparent_keep_fraction: float
    transparent_sigma_m: float
    reflection_fraction: float
    reflection_max_offset_m: float
    outliers_per_scan: int


@dataclass(frozen=True)
class SensorConfig:
    """Intrinsics [px], range [m], calibration ``T_world_sensor`` and noise of the scanner."""

    frame_id: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    range_min_m: float
    range_max_m: float
    T_world_sensor: np.ndarray  # (4, 4), read-only
    noise: SensorNoise
    renderer: str

    def with_pose(self, T_world_sensor: np.ndarray) -> "SensorConfig":
        """A copy with another calibration (e.g. a perturbed one in tests)."""
        T = np.array(T_world_sensor, dtype=float)
        T.setflags(write=False)
        return SensorConfig(**{**self.__dict__, "T_world_sensor": T})


def _table(raw: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = raw.get(key)
    if not isinstance(value, dict):
        raise ConfigError(f"{where}.{key}", "missing or not a mapping")
    return value


def _vector(raw: Mapping[str, Any], key: str, where: str) -> list[float]:
    value = raw.get(key)
    ok = isinstance(value, (list, tuple)) and len(value) == 3
    ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value)
    if not ok:
        raise ConfigError(f"{where}.{key}", f"expected three finite numbers, got {value!r}")
    return [float(v) for v in value]


def parse_sensor_config(raw: Any, where: str = "sensor") -> SensorConfig:
    """Validate a parsed ``sensor.yaml`` mapping; every bad value raises :class:`ConfigError` naming its key."""
    if not isinstance(raw, dict):
        raise ConfigError(where, "expected a mapping")
    frame_id = raw.get("frame_id", "phoxi_optical")
    if not isinstance(frame_id, str) or not frame_id:
        raise ConfigError(f"{where}.frame_id", f"expected a non-empty string, got {frame_id!r}")
    res = _table(raw, "resolution", where)
    intr = _table(raw, "intrinsics", where)
    rng = _table(raw, "range_m", where)
    cal = _table(raw, "T_world_sensor", where)
    noise = _table(raw, "noise", where)
    w = int(require_number(res, "width_px", f"{where}.resolution", minimum=16, maximum=4096, integer=True))
    h = int(require_number(res, "height_px", f"{where}.resolution", minimum=16, maximum=4096, integer=True))
    i = f"{where}.intrinsics"
    fx = require_number(intr, "fx_px", i, minimum=1.0)
    fy = require_number(intr, "fy_px", i, minimum=1.0)
    cx = require_number(intr, "cx_px", i, minimum=0.0, maximum=float(w))
    cy = require_number(intr, "cy_px", i, minimum=0.0, maximum=float(h))
    rmin = require_number(rng, "min", f"{where}.range_m", minimum=0.01)
    rmax = require_number(rng, "max", f"{where}.range_m", minimum=0.02)
    if rmax <= rmin:
        raise ConfigError(f"{where}.range_m.max", f"must exceed range_m.min ({rmin})")
    T = make_transform(_vector(cal, "xyz_m", f"{where}.T_world_sensor"), _vector(cal, "rpy_rad", f"{where}.T_world_sensor"))
    T.setflags(write=False)
    n = f"{where}.noise"
    noise_cfg = SensorNoise(
        depth_sigma_m=require_number(noise, "depth_sigma_m", n, minimum=0.0, maximum=0.01),
        transparent_alpha_below=require_number(noise, "transparent_alpha_below", n, minimum=0.0, maximum=1.0),
        transparent_keep_fraction=require_number(noise, "transparent_keep_fraction", n, minimum=0.0, maximum=1.0),
        transparent_sigma_m=require_number(noise, "transparent_sigma_m", n, minimum=0.0, maximum=0.05),
        reflection_fraction=require_number(noise, "reflection_fraction", n, minimum=0.0, maximum=1.0),
        reflection_max_offset_m=require_number(noise, "reflection_max_offset_m", n, minimum=0.0, maximum=0.5),
        outliers_per_scan=int(require_number(noise, "outliers_per_scan", n, minimum=0, maximum=100000, integer=True)),
    )
    renderer = raw.get("renderer", "tiny")
    if renderer != "tiny":
        raise ConfigError(f"{where}.renderer", f"unknown renderer {renderer!r}; available: tiny")
    return SensorConfig(frame_id, w, h, fx, fy, cx, cy, rmin, rmax, T, noise_cfg, renderer)


def load_sensor_config(path: Path | None = None) -> SensorConfig:
    """Load ``config/sensor.yaml`` (or ``path``)."""
    path = Path(path) if path is not None else config_dir() / "sensor.yaml"
    return parse_sensor_config(load_yaml(path), where=str(path.name).removesuffix(".yaml"))
