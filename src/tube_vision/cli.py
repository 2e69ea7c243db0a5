"""``tube-vision``: registration, training, evaluation and one-off scans from the command line.

Commands::

    tube-vision register --scans 150 --seed 1 --out runs/vision/registration.npz
    tube-vision train --data runs/vision/registration.npz --out models/tube_classifier.pt --seed 0
    tube-vision eval --data runs/vision/heldout.npz [--model models/tube_classifier.pt]
    tube-vision scan [--scene config/scenes/default.yaml | --cloud scan.npz] [--save scan.npz] [--goal main]

Exit codes: 0 success, 1 recognition failed (no rack, several racks, poor fit) or the evaluation
is below ``--min-accuracy``, 2 bad input or configuration (one line on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from tube_common.errors import TubeError

__all__ = ["main"]


def _configs(args: argparse.Namespace):
    from tube_vision.config import load_vision_config
    from tube_vision.sensor import load_sensor_config

    cfg = load_vision_config(Path(args.config) if args.config else None)
    sensor = load_sensor_config(Path(args.sensor) if args.sensor else None)
    return cfg, sensor


def _patterns(path: str | None) -> list[tuple[str, ...]]:
    if not path:
        return []
    from tube_common.problem import load_problem

    problem = load_problem(path, require_goal=False)
    return [rack.state for rack in problem.racks]


def _cmd_register(args: argparse.Namespace) -> int:
    from tube_vision.registration import CELL_FACTORIES, register, save_dataset

    cfg, sensor = _configs(args)
    t0 = time.perf_counter()

    def progress(i: int, n: int) -> None:
        if not args.quiet and (i % 10 == 0 or i == n):
            print(f"register: scan {i}/{n} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)

    ds = register(args.scans, args.seed, cfg, sensor, CELL_FACTORIES[args.world], patterns=_patterns(args.patterns), progress=progress)
    save_dataset(Path(args.out), ds)
    counts = np.bincount(ds.labels, minlength=len(ds.classes))
    summary = ", ".join(f"{c}: {int(n)}" for c, n in zip(ds.classes, counts))
    print(f"wrote {args.out}: {len(ds.labels)} holes from {args.scans - int(ds.meta['skipped'])} of {args.scans} scans ({summary})")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from tube_vision.registration import Dataset, load_dataset
    from tube_vision.training import train

    cfg, _ = _configs(args)
    parts = [load_dataset(Path(p)) for p in args.data]
    if len({d.classes for d in parts}) != 1:
        raise TubeError("train: the datasets have different classes")
    offset, grids, labels, scans = 0, [], [], []
    for d in parts:
        grids.append(d.grids)
        labels.append(d.labels)
        scans.append(d.scan_index + offset)
        offset += int(d.scan_index.max()) + 1
    ds = Dataset(np.concatenate(grids), np.concatenate(labels), np.concatenate(scans), parts[0].classes, parts[0].grid, dict(parts[0].meta))

    def progress(epoch: int, loss: float, acc: float) -> None:
        if not args.quiet:
            print(f"train: epoch {epoch}/{args.epochs} loss {loss:.4f} held-out accuracy {acc:.4f}", file=sys.stderr)

    model, report = train(ds, cfg, seed=args.seed, epochs=args.epochs, progress=progress)
    model.save(Path(args.out))
    final = report.val_accuracy[-1] if report.val_accuracy else float("nan")
    print(f"wrote {args.out}: {report.n_train} training holes, {report.n_val} held out, held-out accuracy {final:.4f}")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from tube_vision.classifier import load_classifier
    from tube_vision.registration import load_dataset
    from tube_vision.training import evaluate, format_confusion

    cfg, _ = _configs(args)
    model = load_classifier(Path(args.model) if args.model else cfg.model_path, cfg)
    ds = load_dataset(Path(args.data))
    rep = evaluate(model, ds, cfg.confidence_threshold)
    print(f"holes: {rep.n}  accuracy: {rep.accuracy * 100:.2f} %  wrong: {rep.wrong * 100:.2f} %  unknown: {rep.unknown * 100:.2f} %")
    print(format_confusion(rep.confusion, rep.classes))
    return 0 if rep.accuracy >= args.min_accuracy else 1


def _cmd_scan(args: argparse.Namespace) -> int:
    from tube_vision.classifier import load_classifier
    from tube_vision.recognise import RecognitionStatus, goal_from_recognition, recognise
    from yumi_sim.phoxi import load_scan, save_scan

    cfg, sensor = _configs(args)
    model = load_classifier(Path(args.model) if args.model else cfg.model_path, cfg)
    if args.cloud:
        scan = load_scan(Path(args.cloud))
    else:
        scan = _render_scene(args, cfg, sensor)
    if args.save:
        save_scan(Path(args.save), scan)
        print(f"# saved the scan to {args.save}", file=sys.stderr)
    rec = recognise(scan.points_sensor, scan.T_world_sensor, cfg, model)
    if not rec.ok:
        print(f"tube-vision: {rec.status.value}: {rec.reason}", file=sys.stderr)
        return 2 if rec.status is RecognitionStatus.BAD_INPUT else 1
    if rec.reason:
        print(f"# {rec.reason}", file=sys.stderr)
    if args.goal:
        rows, why = goal_from_recognition(rec, args.goal)
        if rows is None:
            print(f"tube-vision: {why}", file=sys.stderr)
            return 1
        print("\n".join(" ".join(r) for r in rows))
        return 0
    sys.stdout.write(rec.to_state_yaml())
    return 0


def _render_scene(args: argparse.Namespace, cfg, sensor):
    from tube_vision.synthetic import RackPlacement, SyntheticCell
    from yumi_sim.phoxi import PhoxiSim
    from yumi_sim.scene import default_scene_path, load_scene

    scene = load_scene(Path(args.scene) if args.scene else default_scene_path())
    rng = np.random.default_rng(args.seed)
    if args.world == "sim":
        from yumi_sim.world import SimWorld

        with SimWorld(scene) as world:
            return PhoxiSim(world, sensor).acquire(rng)
    placements = [RackPlacement(r.name, r.rack_type, r.T_world_rack(), r.state) for r in scene.racks]
    with SyntheticCell(placements, scene.tube_types) as cell:
        return PhoxiSim(cell, sensor).acquire(rng)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tube-vision", description="Rack and tube recognition: register, train, eval, scan.")
    p.add_argument("--config", help="vision configuration (default config/vision.yaml)")
    p.add_argument("--sensor", help="sensor configuration (default config/sensor.yaml)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("register", help="scan racks in known patterns into a labelled dataset")
    r.add_argument("--scans", type=int, default=150, help="number of registration scans")
    r.add_argument("--seed", type=int, default=1, help="seed of poses, contents and noise")
    r.add_argument("--out", required=True, help="dataset file (.npz)")
    r.add_argument("--world", choices=("sim", "synthetic"), default="sim", help="the full simulator or the light synthetic cell")
    r.add_argument("--patterns", help="a problem/scene file whose rack states are the ground-truth patterns (default: random)")
    t = sub.add_parser("train", help="train the classifier on registration datasets")
    t.add_argument("--data", nargs="+", required=True, help="dataset file(s)")
    t.add_argument("--out", required=True, help="model file to write")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--epochs", type=int, default=12)
    e = sub.add_parser("eval", help="per-hole accuracy and confusion matrix of a model on a dataset")
    e.add_argument("--data", required=True)
    e.add_argument("--model", help="model file (default: vision.classifier.model)")
    e.add_argument("--min-accuracy", type=float, default=0.0, help="exit 1 below this accuracy")
    s = sub.add_parser("scan", help="scan a scene (or read a saved cloud) and print what is seen")
    src = s.add_mutually_exclusive_group()
    src.add_argument("--scene", help="scene file (default config/scenes/default.yaml)")
    src.add_argument("--cloud", help="a saved scan (.npz from --save)")
    s.add_argument("--world", choices=("sim", "synthetic"), default="sim")
    s.add_argument("--seed", type=int, default=0, help="noise seed")
    s.add_argument("--save", help="also write the scan (.npz or .ply)")
    s.add_argument("--model", help="model file (default: vision.classifier.model)")
    s.add_argument("--goal", metavar="RACK", help="print the goal pattern read from this rack instead")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tube-vision``; returns the exit code."""
    args = _parser().parse_args(argv)
    from tube_vision.classifier import use_one_thread

    use_one_thread()
    handlers = {"register": _cmd_register, "train": _cmd_train, "eval": _cmd_eval, "scan": _cmd_scan}
    try:
        return handlers[args.command](args)
    except TubeError as exc:
        print(f"tube-vision: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tube-vision: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
