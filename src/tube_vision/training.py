"""Training and evaluation of the tube classifier on a registration dataset (seeded, CPU)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from tube_common.errors import ConfigError, TubeError
from tube_vision.classifier import TubeClassifier, new_classifier
from tube_vision.config import GridSpec, VisionConfig
from tube_vision.registration import Dataset

__all__ = ["TrainReport", "EvalReport", "train", "evaluate", "format_confusion"]


@dataclass(frozen=True)
class TrainReport:
    """What training did: epochs, final training loss and the held-out accuracy per epoch."""

    epochs: int
    final_loss: float
    val_accuracy: tuple[float, ...]
    n_train: int
    n_val: int


@dataclass(frozen=True)
class EvalReport:
    """Per-hole results of a model on a dataset.

    Attributes:
        accuracy: share of holes labelled correctly (unknown counts as not correct).
        wrong: share of holes given a wrong, confident label (the dangerous case).
        unknown: share of holes left unknown (confidence below the threshold).
        confusion: (n_classes, n_classes + 1) counts, rows = truth, columns = answer, last = unknown.
        classes: class names.
    """

    accuracy: float
    wrong: float
    unknown: float
    confusion: np.ndarray
    classes: tuple[str, ...]
    n: int


def _check_dataset(ds: Dataset, cfg: VisionConfig) -> None:
    if GridSpec(**ds.grid) != cfg.grid:  # type: ignore[arg-type]
        raise ConfigError("dataset", f"grid {dict(ds.grid)} differs from vision.classifier {cfg.grid.as_dict()}; register again")
    configured = {t.name for t in cfg.tube_types.values()}
    if set(ds.classes[1:]) != configured:
        raise ConfigError("dataset", f"classes {', '.join(ds.classes[1:])} differ from the configured tube types {', '.join(sorted(configured))}; register again")


def train(
    ds: Dataset,
    cfg: VisionConfig,
    *,
    seed: int = 0,
    epochs: int = 12,
    batch_size: int = 64,
    lr: float = 0.003,
    val_share: float = 0.15,
    progress: Callable[[int, float, float], None] | None = None,
) -> tuple[TubeClassifier, TrainReport]:
    """Train a new classifier (seeded and deterministic on one thread).

    The last ``val_share`` of the scans (by scan index) is held out for the per-epoch accuracy.
    Training applies random flips and 180 deg turns of the hole columns (a tube is symmetric).
    """
    _check_dataset(ds, cfg)
    if len(ds.labels) < 10:
        raise TubeError(f"train: the dataset has only {len(ds.labels)} holes")
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    scans = np.unique(ds.scan_index)
    n_val_scans = int(round(len(scans) * val_share)) if len(scans) > 3 else 0
    val_scans = scans[len(scans) - n_val_scans :]
    is_val = np.isin(ds.scan_index, val_scans)
    x_all = torch.from_numpy(ds.grids.astype(np.float32))
    y_all = torch.from_numpy(ds.labels)
    x_tr, y_tr = x_all[~torch.from_numpy(is_val)], y_all[~torch.from_numpy(is_val)]
    x_va, y_va = x_all[torch.from_numpy(is_val)], y_all[torch.from_numpy(is_val)]
    model = new_classifier(cfg.grid, ds.classes[1:], seed)
    net = model.net
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    counts = torch.bincount(y_tr, minlength=len(ds.classes)).float().clamp(min=1.0)
    loss_fn = nn.CrossEntropyLoss(weight=(counts.sum() / counts) / len(ds.classes))
    val_acc: list[float] = []
    loss_value = float("nan")
    for epoch in range(epochs):
        net.train()
        order = torch.randperm(len(y_tr), generator=gen)
        total, seen = 0.0, 0
        for start in range(0, len(order), batch_size):
            idx = order[start : start + batch_size]
            xb = x_tr[idx]
            flips = torch.randint(0, 4, (1,), generator=gen).item()
            if flips & 1:
                xb = torch.flip(xb, dims=[3])
            if flips & 2:
                xb = torch.flip(xb, dims=[4])
            opt.zero_grad()
            loss = loss_fn(net(xb), y_tr[idx])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            seen += len(idx)
        sched.step()
        loss_value = total / max(1, seen)
        net.eval()
        if len(y_va):
            with torch.no_grad():
                pred = net(x_va).argmax(dim=1)
            val_acc.append(float((pred == y_va).float().mean()))
        if progress is not None:
            progress(epoch + 1, loss_value, val_acc[-1] if val_acc else float("nan"))
    net.eval()
    info = {
        "seed": seed,
        "epochs": epochs,
        "dataset": ds.digest(),
        "dataset_seed": int(ds.meta.get("seed", -1)),
        "n_train": int(len(y_tr)),
        "n_val": int(len(y_va)),
        "val_accuracy": val_acc[-1] if val_acc else -1.0,
    }
    model = TubeClassifier(net, model.classes, cfg.grid, info)
    return model, TrainReport(epochs, loss_value, tuple(val_acc), int(len(y_tr)), int(len(y_va)))


def evaluate(model: TubeClassifier, ds: Dataset, threshold: float) -> EvalReport:
    """Per-hole accuracy, wrong and unknown shares, and the confusion matrix of ``model`` on ``ds``."""
    if tuple(ds.classes) != tuple(model.classes):
        raise ConfigError("dataset", f"classes {', '.join(ds.classes)} differ from the model's {', '.join(model.classes)}")
    n_cls = len(model.classes)
    conf_m = np.zeros((n_cls, n_cls + 1), dtype=np.int64)
    for start in range(0, len(ds.labels), 4096):
        idx, conf = model.predict(ds.grids[start : start + 4096].astype(np.float32))
        answer = np.where(conf < threshold, n_cls, idx)
        np.add.at(conf_m, (ds.labels[start : start + 4096], answer), 1)
    n = int(conf_m.sum())
    correct = int(np.trace(conf_m[:, :n_cls]))
    unknown = int(conf_m[:, n_cls].sum())
    return EvalReport(correct / max(1, n), (n - correct - unknown) / max(1, n), unknown / max(1, n), conf_m, tuple(model.classes), n)


def format_confusion(confusion: np.ndarray, classes: tuple[str, ...]) -> str:
    """The confusion matrix as a Markdown table (rows = truth, columns = answer)."""
    head = "| truth \\ answer | " + " | ".join(classes) + " | unknown |"
    sep = "|---" * (len(classes) + 2) + "|"
    rows = [f"| {name} | " + " | ".join(str(int(v)) for v in confusion[i]) + " |" for i, name in enumerate(classes)]
    return "\n".join([head, sep, *rows])
