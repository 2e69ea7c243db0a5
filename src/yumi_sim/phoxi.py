"""A simulated Photoneo PhoXi 3D Scanner M: depth rendering plus a structured-light noise model.

The scanner renders one depth image of a pybullet world (TINY renderer, works in DIRECT mode),
back-projects it with the configured pinhole intrinsics into a point cloud in the sensor's
optical frame (z forward, x right, y down; metres) and applies what structured light does to
this cell's surfaces:

* Gaussian depth noise along the viewing ray on diffuse (opaque) surfaces;
* transparent surfaces (visual alpha below ``noise.transparent_alpha_below``, i.e. the tube
  bodies; caps are opaque) lose most of their points, the survivors are noisier;
* spurious reflections: some transparent pixels return a point displaced behind the surface,
  plus a few points scattered anywhere in the view volume;
* points outside the scanning range are lost.

The world is passed in (anything with a pybullet ``client`` id); the scanner never owns it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from tube_common.errors import TubeError
from tube_vision.geometry import invert_transform
from tube_vision.sensor import SensorConfig

__all__ = ["PhoxiSim", "Scan", "save_scan", "load_scan", "projection_matrix", "view_matrix"]

# OpenGL camera axes (x right, y up, looking along -z) expressed in the optical frame.
_T_OPTICAL_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Scan:
    """One scan. ``points_sensor`` (N, 3) float32 [m] in the optical frame; ``intensity`` (N,) in [0, 1]."""

    points_sensor: np.ndarray
    intensity: np.ndarray
    T_world_sensor: np.ndarray
    frame_id: str


def projection_matrix(cfg: SensorConfig) -> np.ndarray:
    """OpenGL projection (4, 4) equivalent to the pinhole intrinsics (row 0 of the image on top)."""
    w, h, n, f = cfg.width_px, cfg.height_px, cfg.range_min_m * 0.9, cfg.range_max_m * 1.1
    # The TINY renderer samples pixel (u, row) at integer window coordinates x = u and
    # y = H - 1 - row (it flips rows on output). With the pinhole u = fx X/Z + cx, v = fy Y/Z + cy
    # at the same integer pixel indices, the window principal point is (cx, cy + 1).
    cx, cy = cfg.cx_px, cfg.cy_px + 1.0
    return np.array(
        [
            [2.0 * cfg.fx_px / w, 0.0, 1.0 - 2.0 * cx / w, 0.0],
            [0.0, 2.0 * cfg.fy_px / h, 2.0 * cy / h - 1.0, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2.0 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def view_matrix(T_world_sensor: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (4, 4): world -> OpenGL camera coordinates."""
    return invert_transform(np.asarray(T_world_sensor) @ _T_OPTICAL_GL)


class PhoxiSim:
    """Simulated scanner over a pybullet world.

    Args:
        world: object with a ``client`` attribute (pybullet physics client id), e.g.
            ``yumi_sim.world.SimWorld``.
        config: validated sensor configuration (``tube_vision.sensor.load_sensor_config``).
    """

    def __init__(self, world: Any, config: SensorConfig) -> None:
        self._world = world
        self._cfg = config
        self._proj = projection_matrix(config)
        self._proj_gl = self._proj.T.reshape(-1).tolist()  # pybullet wants column-major
        v, u = np.mgrid[0 : config.height_px, 0 : config.width_px]
        self._ray_x = ((u - config.cx_px) / config.fx_px).astype(np.float64).reshape(-1)
        self._ray_y = ((v - config.cy_px) / config.fy_px).astype(np.float64).reshape(-1)
        self._near = config.range_min_m * 0.9
        self._far = config.range_max_m * 1.1

    @property
    def config(self) -> SensorConfig:
        """The sensor configuration in use."""
        return self._cfg

    def _transparent_links(self, client: int) -> set[int]:
        """Segmentation codes (object + link) whose visual shapes are all transparent."""
        codes: set[int] = set()
        limit = self._cfg.noise.transparent_alpha_below
        for i in range(pb.getNumBodies(physicsClientId=client)):
            body = pb.getBodyUniqueId(i, physicsClientId=client)
            alphas: dict[int, list[float]] = {}
            for shape in pb.getVisualShapeData(body, physicsClientId=client):
                alphas.setdefault(int(shape[1]), []).append(float(shape[7][3]))
            for link, values in alphas.items():
                if values and max(values) < limit:
                    codes.add(body + ((link + 1) << 24))
        return codes

    def render_depth(self, T_world_sensor: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render the noise-free depth image.

        Returns:
            depth_m (H, W) float64 distance along the optical axis [m], ``inf`` where nothing is hit;
            segmentation (H, W) int32 pybullet object+link codes (-1 for background).
        """
        client = int(self._world.client)
        T = self._cfg.T_world_sensor if T_world_sensor is None else T_world_sensor
        view = view_matrix(T).T.reshape(-1).tolist()
        _, _, _, depth_buf, seg = pb.getCameraImage(
            self._cfg.width_px,
            self._cfg.height_px,
            viewMatrix=view,
            projectionMatrix=self._proj_gl,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            physicsClientId=client,
        )
        d = np.asarray(depth_buf, dtype=np.float64).reshape(self._cfg.height_px, self._cfg.width_px)
        n, f = self._near, self._far
        with np.errstate(divide="ignore"):
            z = (f * n) / (f - (f - n) * d)
        z[d >= 1.0] = np.inf
        return z, np.asarray(seg, dtype=np.int64).reshape(d.shape)

    def scan(self, rng: np.random.Generator, T_world_sensor: np.ndarray | None = None, *, noise: bool = True) -> np.ndarray:
        """Take one scan; the points only: float32 (N, 3) [m] in the optical frame (see :meth:`acquire`)."""
        return self.acquire(rng, T_world_sensor, noise=noise).points_sensor

    def acquire(self, rng: np.random.Generator, T_world_sensor: np.ndarray | None = None, *, noise: bool = True) -> Scan:
        """Take one scan with per-point intensity and the pose it was taken from.

        Args:
            rng: the random generator of the noise model (seed it for reproducible scans).
            T_world_sensor: render from this pose instead of the calibrated one (calibration
                error studies); the returned scan still states the pose used.
            noise: False gives the ideal cloud (no noise, no lost or spurious points).

        Returns:
            The scan; ``points_sensor`` is float32 (N, 3) in the optical frame [m].
        """
        cfg, nz = self._cfg, self._cfg.noise
        T = np.array(cfg.T_world_sensor if T_world_sensor is None else T_world_sensor, dtype=float)
        z, seg = self.render_depth(T)
        z = z.reshape(-1)
        seg = seg.reshape(-1)
        valid = np.isfinite(z) & (z >= cfg.range_min_m) & (z <= cfg.range_max_m)
        idx = np.flatnonzero(valid)
        zs = z[idx]
        transparent = np.zeros(idx.size, dtype=bool)
        if noise:
            codes = self._transparent_links(int(self._world.client))
            if codes:
                transparent = np.isin(seg[idx], np.fromiter(codes, dtype=np.int64))
        intensity = np.full(idx.size, 0.8)
        if noise:
            zs = zs + rng.normal(0.0, nz.depth_sigma_m, size=zs.size)
            tr = np.flatnonzero(transparent)
            u = rng.random(tr.size)
            keep_tr = u < nz.transparent_keep_fraction
            reflect = (~keep_tr) & (u < nz.transparent_keep_fraction + nz.reflection_fraction)
            zs[tr[keep_tr]] += rng.normal(0.0, nz.transparent_sigma_m, size=int(keep_tr.sum()))
            zs[tr[reflect]] += rng.uniform(0.0, nz.reflection_max_offset_m, size=int(reflect.sum()))
            lost = np.zeros(idx.size, dtype=bool)
            lost[tr[~(keep_tr | reflect)]] = True
            intensity[transparent] = 0.25
            intensity[tr[reflect]] = 1.0
            keep = ~lost
            idx, zs, intensity = idx[keep], zs[keep], intensity[keep]
        pts = np.empty((idx.size, 3), dtype=np.float64)
        pts[:, 0] = self._ray_x[idx] * zs
        pts[:, 1] = self._ray_y[idx] * zs
        pts[:, 2] = zs
        if noise and nz.outliers_per_scan:
            k = nz.outliers_per_scan
            u = rng.uniform(0, cfg.width_px - 1, size=k)
            v = rng.uniform(0, cfg.height_px - 1, size=k)
            zo = rng.uniform(cfg.range_min_m, cfg.range_max_m, size=k)
            out = np.stack([(u - cfg.cx_px) / cfg.fx_px * zo, (v - cfg.cy_px) / cfg.fy_px * zo, zo], axis=1)
            pts = np.concatenate([pts, out])
            intensity = np.concatenate([intensity, np.full(k, 1.0)])
        pts32 = pts.astype(np.float32)
        T.setflags(write=False)
        return Scan(points_sensor=pts32, intensity=intensity.astype(np.float32), T_world_sensor=T, frame_id=cfg.frame_id)


def save_scan(path: Path, scan: Scan) -> None:
    """Write a scan to ``.npz`` (points, intensity, T_world_sensor, frame_id) or ``.ply`` (ASCII, points only)."""
    path = Path(path)
    if path.suffix == ".npz":
        np.savez_compressed(
            path,
            points_sensor=scan.points_sensor,
            intensity=scan.intensity,
            T_world_sensor=scan.T_world_sensor,
            frame_id=np.array(scan.frame_id),
        )
    elif path.suffix == ".ply":
        header = (
            "ply\nformat ascii 1.0\ncomment frame " + scan.frame_id + "\n"
            f"element vertex {len(scan.points_sensor)}\nproperty float x\nproperty float y\nproperty float z\n"
            "property float intensity\nend_header\n"
        )
        body = np.column_stack([scan.points_sensor, scan.intensity])
        with open(path, "w", encoding="ascii") as fh:
            fh.write(header)
            np.savetxt(fh, body, fmt="%.6f")
    else:
        raise TubeError(f"scan file {path}: unknown suffix {path.suffix!r}; use .npz or .ply")


def load_scan(path: Path) -> Scan:
    """Read a scan written by :func:`save_scan` in ``.npz`` form; a bad file raises :class:`TubeError`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            pts = np.asarray(data["points_sensor"], dtype=np.float32)
            inten = np.asarray(data["intensity"], dtype=np.float32) if "intensity" in data else np.ones(len(pts), np.float32)
            T = np.asarray(data["T_world_sensor"], dtype=float)
            frame = str(data["frame_id"]) if "frame_id" in data else "phoxi_optical"
    except (OSError, KeyError, ValueError) as exc:
        raise TubeError(f"scan file {path}: cannot read ({exc})") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or T.shape != (4, 4):
        raise TubeError(f"scan file {path}: expected points (N, 3) and T_world_sensor (4, 4)")
    return Scan(points_sensor=pts, intensity=inten, T_world_sensor=T, frame_id=frame)
