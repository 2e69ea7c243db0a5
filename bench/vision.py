"""Benchmark of recognition on held-out simulated scans; prints a Markdown table.

Each scan: one 5x10 rack at a random pose (+-10 cm in x and y around (0.40, 0) m, +-30 deg about
the vertical around the reference yaw), random contents (a random fill of the three tube types,
sometimes a full or checkerboard rack), the simulated PhoXi with noise on, rendered from the
full simulator (``--world sim``, default) or the light synthetic cell. The scene seed stream
(``--seed``, default 20261213) is not one used for registration (models/README.md: seeds 1 and 1001).

Measured per scan: loose tubes or unexpected objects reported (none are placed: false reports), rack pose error (translation [mm], rotation [deg]) against the ground truth,
per-hole answers against the truth (empty holes included; unknown ``?`` counts as not correct),
recognition latency (``recognise()``: cloud to answer; the scan's rendering is reported apart).

    .venv/bin/python bench/vision.py [--scans 200] [--seed 20261213] [--world sim|synthetic] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from tube_vision.classifier import EMPTY_CLASS, load_classifier, use_one_thread  # noqa: E402
from tube_vision.config import load_vision_config  # noqa: E402
from tube_vision.geometry import pose_error  # noqa: E402
from tube_vision.recognise import recognise  # noqa: E402
from tube_vision.registration import CELL_FACTORIES, iter_scans  # noqa: E402
from tube_vision.sensor import load_sensor_config  # noqa: E402
from tube_vision.training import format_confusion  # noqa: E402


def _pct(values, q):
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=200, help="number of held-out scans (the issue asks for >= 200)")
    ap.add_argument("--seed", type=int, default=20261213)
    ap.add_argument("--world", choices=("sim", "synthetic"), default="sim")
    ap.add_argument("--out", help="also write the report (Markdown) to this file")
    args = ap.parse_args(argv)
    use_one_thread()
    cfg = load_vision_config()
    sensor = load_sensor_config()
    model = load_classifier(cfg.model_path, cfg)
    classes = model.classes
    n_cls = len(classes)
    conf_m = np.zeros((n_cls, n_cls + 1), dtype=np.int64)
    dts, drs, lat, render = [], [], [], []
    failures: dict[str, int] = {}
    false_loose = false_unexpected = scans_false = 0  # issue 7: none are placed in these scenes
    load_start = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    t_prev = time.perf_counter()
    for i, (scene, pts) in enumerate(iter_scans(args.scans, args.seed, cfg, sensor, CELL_FACTORIES[args.world])):
        render.append(time.perf_counter() - t_prev)
        t0 = time.perf_counter()
        rec = recognise(pts, sensor.T_world_sensor, cfg, model)
        lat.append(time.perf_counter() - t0)
        false_loose += len(rec.loose_tubes)
        false_unexpected += len(rec.unexpected_objects)
        scans_false += int(bool(rec.loose_tubes or rec.unexpected_objects))
        truth = "".join(scene.placement.rows)
        truth_idx = [0 if ch == "." else classes.index(cfg.tube_types[ch].name) for ch in truth]
        if not rec.ok or len(rec.racks) != 1:
            key = rec.status.value if not rec.ok else f"{len(rec.racks)} racks"
            failures[key] = failures.get(key, 0) + 1
            for t in truth_idx:
                conf_m[t, n_cls] += 1
        else:
            rack = rec.racks[0]
            dt, dr = pose_error(rack.T_world_rack, scene.placement.T_world_rack)
            dts.append(dt * 1000.0)
            drs.append(math.degrees(dr))
            cols = scene.placement.rack_type.cols
            for k, t in enumerate(truth_idx):
                r, c = divmod(k, cols)
                ch = rack.rows[r][c]
                ans = n_cls if ch == "?" else (0 if ch == "." else classes.index(cfg.tube_types[ch].name))
                conf_m[t, ans] += 1
        if (i + 1) % 20 == 0:
            print(f"bench/vision: {i + 1}/{args.scans} scans", file=sys.stderr)
        t_prev = time.perf_counter()
    n = int(conf_m.sum())
    correct = int(np.trace(conf_m[:, :n_cls]))
    unknown = int(conf_m[:, n_cls].sum())
    wrong = n - correct - unknown
    empty_row = conf_m[classes.index(EMPTY_CLASS)]
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    machine = f"load average at the end {load}; {platform.node()} ({platform.machine()}, {platform.processor() or 'cpu'}, {len(os.sched_getaffinity(0))} cores available, shared), Python {platform.python_version()}"
    lines = [
        f"Vision benchmark, {when}; load average at the start {load_start}, {machine}",
        f"`.venv/bin/python bench/vision.py --scans {args.scans} --seed {args.seed} --world {args.world}`; model `{cfg.model_path.name}` (dataset {model.info.get('dataset', '?')})",
        "",
        "| metric | value | target |",
        "|---|---|---|",
        f"| scans (held out) | {args.scans} ({args.scans - sum(failures.values())} recognised; failures: {failures or 'none'}) | |",
        f"| rack pose error, translation median / p95 [mm] | {_pct(dts, 50):.3f} / {_pct(dts, 95):.3f} (max {max(dts) if dts else float('nan'):.3f}) | <= 1 / <= 2 |",
        f"| rack pose error, rotation median / p95 [deg] | {_pct(drs, 50):.3f} / {_pct(drs, 95):.3f} (max {max(drs) if drs else float('nan'):.3f}) | <= 0.5 / <= 1 |",
        f"| per-hole accuracy (all {n} holes, empty included) [%] | {100.0 * correct / max(1, n):.3f} | >= 99.5 |",
        f"| empty holes correct [%] | {100.0 * empty_row[0] / max(1, empty_row.sum()):.3f} | |",
        f"| holes wrong (confident wrong label) [%] | {100.0 * wrong / max(1, n):.3f} ({wrong}) | |",
        f"| holes unknown `?` [%] | {100.0 * unknown / max(1, n):.3f} ({unknown}) | |",
        f"| false reports outside the holes (none placed): loose tubes / unexpected objects / scans with any | {false_loose} / {false_unexpected} / {scans_false} | 0 |",
        f"| recognition latency median / p95 / max [s] | {_pct(lat, 50):.3f} / {_pct(lat, 95):.3f} / {max(lat):.3f} | <= 1 |",
        f"| scan rendering + noise median [s] (simulated PhoXi, {sensor.width_px}x{sensor.height_px}; includes building the scene) | {_pct(render, 50):.3f} | |",
        "",
        "Confusion matrix (rows: truth, columns: answer):",
        "",
        format_confusion(conf_m, classes),
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
