"""The tube classifier: a small 3D CNN over one hole's voxel column (torch, CPU).

Classes are ``empty`` followed by tube type names (``config/tubes.yaml`` keys). The model file
(``torch.save`` of plain tensors, strings and numbers, loaded with ``weights_only=True``) stores
the classes and the grid layout, so that a model that does not match the configuration is
refused with a clear :class:`ConfigError` instead of producing wrong labels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from tube_common.errors import ConfigError
from tube_vision.config import GridSpec, VisionConfig

__all__ = ["EMPTY_CLASS", "MODEL_FORMAT", "TubeNet", "TubeClassifier", "load_classifier", "new_classifier", "use_one_thread"]

EMPTY_CLASS = "empty"
MODEL_FORMAT = 1


class TubeNet(nn.Module):
    """Conv3d(1->8) -> pool -> Conv3d(8->16) -> pool -> FC(64) -> FC(n_classes)."""

    def __init__(self, grid: GridSpec, n_classes: int) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv3d(1, 8, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.MaxPool3d(2),
            nn.Conv3d(8, 16, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.MaxPool3d(2),
        )
        flat = 16 * (grid.z_cells // 4) * (grid.xy_cells // 4) * (grid.xy_cells // 4)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(flat, 64), nn.ReLU(), nn.Linear(64, n_classes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 1, Z, Y, X) -> (B, n_classes) logits
        return self.head(self.features(x))


@dataclass(frozen=True)
class TubeClassifier:
    """A trained classifier with its classes, grid layout and training record."""

    net: TubeNet
    classes: tuple[str, ...]
    grid: GridSpec
    info: Mapping[str, Any]

    def predict(self, grids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class index and confidence (softmax probability) per hole.

        Args:
            grids: float32 (B, 1, z_cells, xy_cells, xy_cells) from :func:`tube_vision.features.hole_grids`.

        Returns:
            (B,) int class indices into ``classes`` and (B,) float confidences in [0, 1].
        """
        if len(grids) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
        with torch.no_grad():
            prob = torch.softmax(self.net(torch.from_numpy(np.ascontiguousarray(grids, dtype=np.float32))), dim=1)
        conf, idx = prob.max(dim=1)
        return idx.numpy().astype(np.int64), conf.numpy().astype(np.float32)

    def save(self, path: Path) -> None:
        """Write the model file (weights, classes, grid layout, training record)."""
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        torch.save(
            {
                "format": MODEL_FORMAT,
                "classes": list(self.classes),
                "grid": self.grid.as_dict(),
                "state_dict": self.net.state_dict(),
                "info": dict(self.info),
            },
            path,
        )

    def check_against(self, cfg: VisionConfig, where: str = "model") -> None:
        """Raise :class:`ConfigError` unless this model fits the configured grid and tube types."""
        if self.grid != cfg.grid:
            raise ConfigError(where, f"grid {self.grid.as_dict()} differs from vision.classifier {cfg.grid.as_dict()}; retrain")
        known = set(self.classes[1:])
        configured = {t.name for t in cfg.tube_types.values()}
        if known != configured:
            missing = sorted(configured - known)
            extra = sorted(known - configured)
            parts = []
            if missing:
                parts.append(f"configured tube types it does not know: {', '.join(missing)}")
            if extra:
                parts.append(f"tube types not configured in vision.tube_types: {', '.join(extra)}")
            raise ConfigError(where, f"model classes do not match the configured tube types ({'; '.join(parts)}); register and retrain")


def use_one_thread() -> None:
    """Run torch on one thread: for this small net (50 holes per scan) one thread is about 5x
    faster than two on a shared 2-core machine. Entry points call it; the library never does."""
    torch.set_num_threads(1)


def new_classifier(grid: GridSpec, tube_type_names: Sequence[str], seed: int, info: Mapping[str, Any] | None = None) -> TubeClassifier:
    """An untrained classifier with seeded initial weights; classes = empty + sorted type names."""
    torch.manual_seed(seed)
    classes = (EMPTY_CLASS,) + tuple(sorted(tube_type_names))
    return TubeClassifier(TubeNet(grid, len(classes)), classes, grid, dict(info or {}))


def load_classifier(path: Path, cfg: VisionConfig | None = None) -> TubeClassifier:
    """Read a model file; with ``cfg``, also check that it fits the configuration.

    Raises:
        ConfigError: the file is missing, unreadable, of another format, or does not match ``cfg``.
    """
    path = Path(path)
    where = f"model {path}"
    if not path.is_file():
        raise ConfigError(where, "no such file; run `tube-vision register` and `tube-vision train`")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a corrupt file  # noqa: BLE001
        raise ConfigError(where, f"cannot read the model file ({type(exc).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != MODEL_FORMAT:
        raise ConfigError(where, f"not a tube classifier of format {MODEL_FORMAT}")
    try:
        classes = tuple(str(c) for c in blob["classes"])
        grid = GridSpec(**{k: type(v)(blob["grid"][k]) for k, v in GridSpec(2, 4, 0.1, 0.0).as_dict().items()})
        if not classes or classes[0] != EMPTY_CLASS:
            raise ValueError("first class must be empty")
        net = TubeNet(grid, len(classes))
        net.load_state_dict(blob["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ConfigError(where, f"malformed model file ({exc.__class__.__name__}: {str(exc).splitlines()[0][:120]})") from None
    net.eval()
    model = TubeClassifier(net, classes, grid, dict(blob.get("info", {})))
    if cfg is not None:
        model.check_against(cfg, where)
    return model
