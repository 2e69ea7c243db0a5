"""Registration (seed Text S1 item 3): scans of racks in known patterns -> a labelled dataset.

Each registration scan places one rack, filled in a known ground-truth pattern, at a random
pose around the nominal one (``jitter_xy_m``, ``jitter_yaw_rad``), scans it with the simulated
PhoXi (noise on), detects the rack as recognition would, and cuts every hole's voxel column
out at the *detected* pose. The labels come from the pattern. Scans whose detection is off
(a wrong pose would give wrong labels) are skipped and counted.

The cell is built by a *cell factory* (a callable taking rack placements and the tube types
and returning a context manager with a pybullet ``client``): the full simulator's world or the
light :class:`tube_vision.synthetic.SyntheticCell`.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ContextManager, Iterator, Mapping, Sequence

import numpy as np

from tube_common.config import RackType, TubeType
from tube_common.errors import TubeError
from tube_vision.classifier import EMPTY_CLASS
from tube_vision.config import VisionConfig
from tube_vision.features import hole_grids
from tube_vision.geometry import make_transform, matrix_to_rpy, pose_error, transform_points
from tube_vision.rack_detect import detect_racks
from tube_vision.sensor import SensorConfig
from tube_vision.synthetic import RackPlacement, SyntheticCell

__all__ = [
    "SceneSample",
    "sample_scene",
    "random_pattern",
    "synthetic_cell_factory",
    "sim_cell_factory",
    "CELL_FACTORIES",
    "Dataset",
    "register",
    "save_dataset",
    "load_dataset",
]

CellFactory = Callable[[Sequence[RackPlacement], Mapping[str, TubeType]], ContextManager[Any]]

NOMINAL_XY_WORLD_M = (0.40, 0.0)  # [m] the rack's nominal place under the sensor
MAX_LABEL_POSE_ERROR_M = 0.003  # [m] detections further off than this are not used for labels
MAX_LABEL_YAW_ERROR_RAD = math.radians(3.0)


@dataclass(frozen=True)
class SceneSample:
    """One random scene: the rack placement (ground truth) and the noise seed of its scan."""

    placement: RackPlacement
    noise_seed: int


def random_pattern(rng: np.random.Generator, rack: RackType, chars: Sequence[str]) -> tuple[str, ...]:
    """Random contents: a fill ratio drawn in [0.1, 0.9], each hole a uniformly drawn type.

    One scene in eight is a structured pattern instead (all one type, or a checkerboard of two),
    so that dense neighbourhoods are well represented.
    """
    kind = rng.random()
    grid = np.full((rack.rows, rack.cols), ".", dtype="<U1")
    if kind < 0.0625:
        grid[:, :] = rng.choice(list(chars))
    elif kind < 0.125:
        a, b = rng.choice(list(chars), size=2)
        for r in range(rack.rows):
            for c in range(rack.cols):
                grid[r, c] = a if (r + c) % 2 == 0 else b
    else:
        fill = rng.uniform(0.1, 0.9)
        full = rng.random((rack.rows, rack.cols)) < fill
        types = rng.choice(list(chars), size=(rack.rows, rack.cols))
        grid[full] = types[full]
    return tuple("".join(row) for row in grid)


def sample_scene(
    rng: np.random.Generator,
    rack: RackType,
    chars: Sequence[str],
    *,
    jitter_xy_m: float = 0.10,
    jitter_yaw_rad: float = math.radians(30.0),
    nominal_yaw_rad: float = 0.0,
    pattern: tuple[str, ...] | None = None,
) -> SceneSample:
    """A random rack pose (uniform within +-jitter around the nominal one) and contents."""
    x = NOMINAL_XY_WORLD_M[0] + rng.uniform(-jitter_xy_m, jitter_xy_m)
    y = NOMINAL_XY_WORLD_M[1] + rng.uniform(-jitter_xy_m, jitter_xy_m)
    yaw = nominal_yaw_rad + rng.uniform(-jitter_yaw_rad, jitter_yaw_rad)
    rows = pattern if pattern is not None else random_pattern(rng, rack, chars)
    T = make_transform((x, y, 0.0), (0.0, 0.0, yaw))
    T.setflags(write=False)
    return SceneSample(RackPlacement("main", rack, T, rows), int(rng.integers(0, 2**31 - 1)))


def synthetic_cell_factory(placements: Sequence[RackPlacement], tube_types: Mapping[str, TubeType]) -> SyntheticCell:
    """Cell factory of the light synthetic cell (table, racks, tubes)."""
    return SyntheticCell(placements, tube_types)


def sim_cell_factory(placements: Sequence[RackPlacement], tube_types: Mapping[str, TubeType]) -> Any:
    """Cell factory of the full simulator (``yumi_sim.world.SimWorld``: robot, table, racks, tubes).

    The scene is built with every rack at a reachable nominal pose (scene validation checks
    reach), then each rack is moved to its sampled pose with ``set_rack_pose_world``: vision
    must see racks anywhere under the sensor, reachable or not.
    """
    from yumi_sim.scene import parse_scene  # the simulator is optional for the vision core
    from yumi_sim.world import SimWorld

    lines = ["racks:"]
    for i, p in enumerate(placements):
        y0 = 0.0 if len(placements) == 1 else (-0.115 if i % 2 else 0.115)
        lines += [
            f"  - name: {p.name}",
            f"    rack_type: {p.rack_type.name}",
            f"    pose: {{xyz: [0.40, {y0}, 0.0], rpy: [0.0, 0.0, -1.5707963]}}",
            "    state: |",
            *[f"      {row}" for row in p.rows],
        ]
    used = sorted({ch for p in placements for row in p.rows for ch in row if ch != "."} or set(tube_types))
    lines.append("tube_types:")
    lines += [f'  "{ch}": {tube_types[ch].name}' for ch in used]
    world = SimWorld(parse_scene("\n".join(lines) + "\n", "<registration scene>"))
    for p in placements:
        T = np.asarray(p.T_world_rack)
        world.set_rack_pose_world(p.name, T[:3, 3].tolist(), list(matrix_to_rpy(T)))
    return world


CELL_FACTORIES: Mapping[str, CellFactory] = {"sim": sim_cell_factory, "synthetic": synthetic_cell_factory}


@dataclass(frozen=True)
class Dataset:
    """A labelled registration dataset.

    Attributes:
        grids: float16 (M, 1, Z, Y, X) hole columns; labels: int64 (M,) indices into ``classes``;
        scan_index: int64 (M,) which scan each hole came from; classes: ``empty`` + type names;
        grid: the grid layout as a dict; meta: how it was made (seed, counts, skipped scans).
    """

    grids: np.ndarray
    labels: np.ndarray
    scan_index: np.ndarray
    classes: tuple[str, ...]
    grid: Mapping[str, float]
    meta: Mapping[str, Any] = field(default_factory=dict)

    def digest(self) -> str:
        """Short content hash (identifies the dataset in the model's training record)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.grids).tobytes())
        h.update(np.ascontiguousarray(self.labels).tobytes())
        return h.hexdigest()[:16]


def iter_scans(
    n_scans: int,
    seed: int,
    cfg: VisionConfig,
    sensor: SensorConfig,
    cell_factory: CellFactory,
    *,
    rack: RackType | None = None,
    patterns: Sequence[tuple[str, ...]] = (),
    noise: bool = True,
) -> Iterator[tuple[SceneSample, np.ndarray]]:
    """Yield ``(scene, points_sensor)`` for ``n_scans`` seeded random scenes.

    Scenes are drawn from ``np.random.default_rng(seed)``; with ``patterns`` given the contents
    cycle through them instead of being random.
    """
    from yumi_sim.phoxi import PhoxiSim  # the simulated scanner (pybullet)

    rng = np.random.default_rng(seed)
    rack = rack if rack is not None else cfg.rack.rack_types[0]
    chars = sorted(cfg.tube_types)
    tube_types = dict(cfg.tube_types)
    for i in range(n_scans):
        pattern = patterns[i % len(patterns)] if patterns else None
        scene = sample_scene(rng, rack, chars, nominal_yaw_rad=cfg.rack.reference_yaw_rad, pattern=pattern)
        with cell_factory([scene.placement], tube_types) as cell:
            scan = PhoxiSim(cell, sensor).acquire(np.random.default_rng(scene.noise_seed), noise=noise)
        yield scene, scan.points_sensor


def register(
    n_scans: int,
    seed: int,
    cfg: VisionConfig,
    sensor: SensorConfig,
    cell_factory: CellFactory = sim_cell_factory,
    *,
    patterns: Sequence[tuple[str, ...]] = (),
    progress: Callable[[int, int], None] | None = None,
) -> Dataset:
    """Take ``n_scans`` registration scans and build the labelled dataset (see the module docs)."""
    if n_scans < 1:
        raise TubeError(f"register: n_scans must be at least 1, got {n_scans}")
    classes = (EMPTY_CLASS,) + tuple(sorted(t.name for t in cfg.tube_types.values()))
    index_of = {EMPTY_CLASS: 0, **{t.name: classes.index(t.name) for t in cfg.tube_types.values()}}
    grids, labels, scan_idx = [], [], []
    skipped: list[str] = []
    for i, (scene, pts) in enumerate(iter_scans(n_scans, seed, cfg, sensor, cell_factory, patterns=patterns)):
        if progress is not None:
            progress(i + 1, n_scans)
        det = detect_racks(transform_points(sensor.T_world_sensor, pts), cfg)
        if not det.ok or len(det.racks) != 1:
            skipped.append(f"scan {i}: {det.reason or 'more than one rack'}")
            continue
        fit = det.racks[0]
        dt, dr = pose_error(fit.T_world_rack, scene.placement.T_world_rack)
        if dt > MAX_LABEL_POSE_ERROR_M or dr > MAX_LABEL_YAW_ERROR_RAD:
            skipped.append(f"scan {i}: detection off by {dt * 1000:.1f} mm / {math.degrees(dr):.1f} deg")
            continue
        g = hole_grids(det.points_world, fit.T_world_rack, fit.rack_type, cfg.grid)  # as recognise() does
        truth = "".join(scene.placement.rows)
        lab = [0 if ch == "." else index_of[cfg.tube_types[ch].name] for ch in truth]
        grids.append(g.astype(np.float16))
        labels.append(np.asarray(lab, dtype=np.int64))
        scan_idx.append(np.full(len(lab), i, dtype=np.int64))
    if not grids:
        raise TubeError(f"register: none of the {n_scans} scans gave a usable rack detection: {skipped[0]}")
    meta = {"n_scans": n_scans, "seed": seed, "skipped": len(skipped), "skipped_reasons": skipped[:20]}
    return Dataset(np.concatenate(grids), np.concatenate(labels), np.concatenate(scan_idx), classes, cfg.grid.as_dict(), meta)


def save_dataset(path: Path, ds: Dataset) -> None:
    """Write a dataset to ``.npz``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path,
        grids=ds.grids,
        labels=ds.labels,
        scan_index=ds.scan_index,
        classes=np.array(ds.classes),
        grid_keys=np.array(list(ds.grid.keys())),
        grid_values=np.array([float(v) for v in ds.grid.values()]),
        meta_seed=np.array(int(ds.meta.get("seed", -1))),
        meta_n_scans=np.array(int(ds.meta.get("n_scans", -1))),
        meta_skipped=np.array(int(ds.meta.get("skipped", 0))),
    )


def load_dataset(path: Path) -> Dataset:
    """Read a dataset written by :func:`save_dataset`; a bad file raises :class:`TubeError`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as d:
            grid = {str(k): float(v) for k, v in zip(d["grid_keys"], d["grid_values"])}
            for k in ("xy_cells", "z_cells"):
                grid[k] = int(grid[k])
            ds = Dataset(
                grids=d["grids"], labels=d["labels"].astype(np.int64), scan_index=d["scan_index"].astype(np.int64),
                classes=tuple(str(c) for c in d["classes"]), grid=grid,
                meta={"seed": int(d["meta_seed"]), "n_scans": int(d["meta_n_scans"]), "skipped": int(d["meta_skipped"])},
            )
    except (OSError, KeyError, ValueError) as exc:
        raise TubeError(f"dataset {path}: cannot read ({exc})") from None
    if ds.grids.ndim != 5 or len(ds.grids) != len(ds.labels) or len(ds.labels) != len(ds.scan_index):
        raise TubeError(f"dataset {path}: inconsistent arrays")
    if ds.labels.size and (ds.labels.min() < 0 or ds.labels.max() >= len(ds.classes)):
        raise TubeError(f"dataset {path}: labels outside the {len(ds.classes)} classes")
    return ds
