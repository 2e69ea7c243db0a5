"""Benchmark of loose-tube detection (issue 7) on seeded simulated scans; prints a Markdown table.

Each scene: one 5x10 rack at a random pose (+-8 cm around (0.40, 0) m, +-30 deg about the
reference yaw) with a random fill of standing tubes, plus 0, 1 or 2 tubes of random type lying
on the table in view (not touching the rack or each other) and, in every third scene with
loose tubes, one of them lying across the rack top over two emptied columns instead. Scanned
by the simulated PhoXi (noise on) in the light synthetic cell, recognised by ``recognise()``.

A found tube matches a true one when its centre is within 2 cm; per scene the matching is
greedy by distance. Reported: detection rate (true tubes matched), false positives (found tubes
matching none, and unexpected objects), type answers (right / unknown / wrong), errors of the
matched ones (centre [mm], length [mm], axis yaw [deg]; with the cap end known, the yaw's
direction too), the time of the loose-object step and the racks' contents still right.

With ``--world sim`` the scenes are the full simulator's default scene (robot at home): one or two
tubes are taken from their holes, dropped lying on the table clear of the rack and settled under
physics; the truth (positions, the racks' contents) comes from the physics.

    .venv/bin/python bench/loose_tubes.py [--scenes 60] [--seed 20261214] [--world synthetic|sim] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from tube_vision.classifier import load_classifier, use_one_thread  # noqa: E402
from tube_vision.config import load_vision_config  # noqa: E402
from tube_vision.geometry import invert_transform, make_transform, transform_points, wrap_angle  # noqa: E402
from tube_vision.recognise import recognise  # noqa: E402
from tube_vision.sensor import load_sensor_config  # noqa: E402
from tube_vision.synthetic import LooseTubePlacement, RackPlacement, SyntheticCell, lying_tube_pose  # noqa: E402
from yumi_sim.phoxi import PhoxiSim  # noqa: E402

MATCH_M = 0.02


def _pct(values, q):
    return float(np.percentile(np.asarray(values), q)) if len(values) else float("nan")


def _segment(bottom_xy, yaw, length, n=12):
    t = np.linspace(0.0, length, n)
    return np.stack([bottom_xy[0] + t * math.cos(yaw), bottom_xy[1] + t * math.sin(yaw)], axis=1)


def _clear_of_rack(seg, rack, T_world_rack, margin):
    local = transform_points(invert_transform(T_world_rack), np.c_[seg, np.zeros(len(seg))])
    inside = (np.abs(local[:, 0]) < rack.size_x_m / 2 + margin) & (np.abs(local[:, 1]) < rack.size_y_m / 2 + margin)
    return not inside.any()


def _scene(rng, cfg):
    chars = sorted(cfg.tube_types)
    rack = cfg.rack.rack_types[0]
    fill = rng.uniform(0.2, 1.0)
    grid = [[str(rng.choice(chars)) if rng.random() < fill else "." for _ in range(rack.cols)] for _ in range(rack.rows)]
    xy = (0.40 + rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08))
    T_rack = make_transform((xy[0], xy[1], 0.0), (0.0, 0.0, math.radians(-90.0 + rng.uniform(-30.0, 30.0))))
    n_loose = int(rng.integers(0, 3))
    loose, segs = [], []
    on_rack = n_loose > 0 and rng.random() < 1.0 / 3.0
    if on_rack:  # empty two neighbouring columns and lay a tube across them
        c0 = int(rng.integers(1, rack.cols - 2))
        for row in grid:
            row[c0] = row[c0 + 1] = "."
        ch = str(rng.choice(chars))
        t = cfg.tube_types[ch]
        x_rack = (c0 + 0.5 - (rack.cols - 1) / 2.0) * rack.pitch_x_m + rng.uniform(-0.003, 0.003)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        yaw_rack = sign * math.pi / 2.0 + rng.uniform(-0.12, 0.12)
        start = np.array([x_rack - math.cos(yaw_rack) * t.height_m / 2.0, -math.sin(yaw_rack) * t.height_m / 2.0, 0.0, 1.0])
        b = T_rack @ start
        yaw = wrap_angle(yaw_rack + math.atan2(T_rack[1, 0], T_rack[0, 0]))
        loose.append(LooseTubePlacement(ch, lying_tube_pose(b[:2], yaw, t.diameter_m / 2.0, rack.height_m)))
        segs.append(_segment(b[:2], yaw, t.height_m))
    while len(loose) < n_loose:
        ch = str(rng.choice(chars))
        t = cfg.tube_types[ch]
        for _ in range(200):
            b = (rng.uniform(0.2, 0.58), rng.uniform(-0.3, 0.3))
            yaw = rng.uniform(-math.pi, math.pi)
            seg = _segment(b, yaw, t.height_m)
            if seg[:, 0].min() < 0.2 or seg[:, 0].max() > 0.58 or np.abs(seg[:, 1]).max() > 0.3:
                continue
            if not _clear_of_rack(seg, rack, T_rack, 0.015):
                continue
            if any(np.min(np.linalg.norm(seg[:, None] - s[None], axis=2)) < 0.03 for s in segs):
                continue
            loose.append(LooseTubePlacement(ch, lying_tube_pose(b, yaw, t.diameter_m / 2.0)))
            segs.append(seg)
            break
        else:
            break
    rows = tuple("".join(r) for r in grid)
    return RackPlacement("main", rack, T_rack, rows), loose


def _truth(type_char, T_world_tube, h):
    """(type, centre [m], yaw of bottom->cap [rad], height [m], lies over the rack top)."""
    T = np.asarray(T_world_tube)
    return (type_char, T[:3, 3] + T[:3, 2] * h / 2.0, math.atan2(T[1, 2], T[0, 2]), h, T[2, 3] > 0.03)


def _synthetic_scenes(rng, cfg, sensor, model, args):
    for k in range(args.scenes):
        rack, loose = _scene(rng, cfg)
        with SyntheticCell([rack], dict(cfg.tube_types), loose_tubes=loose) as cell:
            scan = PhoxiSim(cell, sensor).acquire(np.random.default_rng(args.seed + k))
        rec = recognise(scan.points_sensor, scan.T_world_sensor, cfg, model)
        truths = [_truth(lt.type_char, lt.T_world_tube, cfg.tube_types[lt.type_char].height_m) for lt in loose]
        yield rec, truths, rack.rows


def _sim_scenes(rng, cfg, sensor, model, args):
    """The full simulator (robot at home, default scene): 1-2 tubes taken from their holes, dropped
    lying on the table clear of the rack, settled under physics; truth from the physics."""
    import pybullet as pb

    from tube_vision.geometry import quaternion_from_matrix
    from yumi_sim.scene import default_scene_path, load_scene
    from yumi_sim.world import SimWorld

    scene = load_scene(default_scene_path())
    for k in range(args.scenes):
        with SimWorld(scene) as world:
            name = scene.racks[0].name
            rack_type = scene.racks[0].rack_type
            T_rack = world.T_world_rack(name)
            ids = sorted(world.tubes)
            n_loose = int(rng.integers(1, 3))
            segs, moved = [], []
            for tid in rng.choice(ids, size=n_loose, replace=False):
                tube = world.tubes[str(tid)]
                h = tube.tube_type.height_m
                for _ in range(200):
                    b = (rng.uniform(0.2, 0.58), rng.uniform(-0.3, 0.3))
                    yaw = rng.uniform(-math.pi, math.pi)
                    seg = _segment(b, yaw, h)
                    if seg[:, 0].min() < 0.2 or seg[:, 0].max() > 0.58 or np.abs(seg[:, 1]).max() > 0.3:
                        continue
                    if not _clear_of_rack(seg, rack_type, T_rack, 0.015):
                        continue
                    if any(np.min(np.linalg.norm(seg[:, None] - s_[None], axis=2)) < 0.03 for s_ in segs):
                        continue
                    T = lying_tube_pose(b, yaw, tube.tube_type.diameter_m / 2.0 + 0.001)
                    centre = T[:3, 3] + T[:3, 2] * tube.body_height_m / 2.0
                    pb.resetBasePositionAndOrientation(tube.body_id, centre.tolist(), quaternion_from_matrix(T),
                                                       physicsClientId=world.client)
                    pb.resetBaseVelocity(tube.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=world.client)
                    segs.append(seg)
                    moved.append(str(tid))
                    break
            world.step(250)
            truth = world.ground_truth()
            truths = []
            for tid in moved:
                bottom, orn = world.tube_pose_world(tid)
                T = np.eye(4)
                T[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
                T[:3, 3] = bottom
                truths.append(_truth(world.tubes[tid].type_char, T, world.tubes[tid].tube_type.height_m))
            scan = PhoxiSim(world, sensor).acquire(np.random.default_rng(args.seed + k))
        assert len(truth["loose_tubes"]) == len(moved), truth["loose_tubes"]
        rec = recognise(scan.points_sensor, scan.T_world_sensor, cfg, model)
        yield rec, truths, tuple(truth["racks"][0]["state"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=60)
    ap.add_argument("--seed", type=int, default=20261214)
    ap.add_argument("--world", choices=("synthetic", "sim"), default="synthetic",
                    help="synthetic: the light cell (random racks, tubes on the table or across the rack top); "
                         "sim: the full simulator, tubes knocked onto the table under physics")
    ap.add_argument("--out", help="also write the report (Markdown) to this file")
    args = ap.parse_args(argv)
    use_one_thread()
    cfg = load_vision_config()
    sensor = load_sensor_config()
    model = load_classifier(cfg.model_path, cfg)
    rng = np.random.default_rng(args.seed)
    n_true = n_found = n_fp = n_unexp = 0
    n_true_table = n_true_rack = n_found_table = n_found_rack = 0
    types = {"right": 0, "unknown": 0, "wrong": 0}
    pos, length_err, yaw_err, lat = [], [], [], []
    cap_known = cap_right = 0
    n_fp_scenes = 0
    racks_wrong = 0
    not_ok = 0
    scenes = _synthetic_scenes if args.world == "synthetic" else _sim_scenes
    for k, (rec, truths, truth_rows) in enumerate(scenes(rng, cfg, sensor, model, args)):
        if not rec.ok:
            not_ok += 1
            n_true += len(truths)
            continue
        lat.append(rec.timings_s.get("loose", float("nan")))
        n_true += len(truths)
        n_true_rack += sum(1 for t in truths if t[4])
        n_true_table += sum(1 for t in truths if not t[4])
        pairs = sorted(
            ((float(np.linalg.norm(np.asarray(f.xyz_world_m) - t[1])), i, j) for i, f in enumerate(rec.loose_tubes) for j, t in enumerate(truths)),
        )
        used_f, used_t = set(), set()
        for d, i, j in pairs:
            if d > MATCH_M or i in used_f or j in used_t:
                continue
            used_f.add(i)
            used_t.add(j)
            f, (type_char, centre, yaw, h, top) = rec.loose_tubes[i], truths[j]
            n_found += 1
            n_found_rack += int(top)
            n_found_table += int(not top)
            pos.append(d * 1000.0)
            length_err.append(abs(f.length_m - h) * 1000.0)
            yaw_err.append(math.degrees(abs(wrap_angle(2.0 * (f.yaw_rad - yaw))) / 2.0))
            if f.cap_end_known:
                cap_known += 1
                cap_right += int(abs(wrap_angle(f.yaw_rad - yaw)) < math.pi / 2.0)
            key = "unknown" if f.type_char is None else ("right" if f.type_char == type_char else "wrong")
            types[key] += 1
        fp = len(rec.loose_tubes) - len(used_f)
        n_fp += fp
        n_unexp += len(rec.unexpected_objects)
        n_fp_scenes += int(fp > 0 or len(rec.unexpected_objects) > 0)
        got = rec.racks[0].rows
        racks_wrong += sum(1 for r in range(len(got)) for c in range(len(got[r])) if got[r][c] not in ("?", truth_rows[r][c]))
    lines = [
        f"# Loose-tube detection: {args.scenes} scenes (seed {args.seed}), {args.world} world, simulated PhoXi with noise",
        "",
        f"`.venv/bin/python bench/loose_tubes.py --scenes {args.scenes} --seed {args.seed} --world {args.world}`",
        "",
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.processor() or platform.machine()}, python {platform.python_version()}",
        "",
        "| measure | value |",
        "|---|---|",
        f"| true loose tubes (on the table / across the rack top) | {n_true} ({n_true_table} / {n_true_rack}) |",
        f"| detected within {MATCH_M * 100:.0f} cm | {n_found} ({100.0 * n_found / max(1, n_true):.1f} %; table {n_found_table}/{n_true_table}, rack top {n_found_rack}/{n_true_rack}) |",
        f"| false loose tubes | {n_fp} |",
        f"| unexpected objects reported (none placed) | {n_unexp} |",
        f"| scenes with any false report | {n_fp_scenes} of {args.scenes} |",
        f"| recognition not ok | {not_ok} |",
        f"| type right / unknown / wrong | {types['right']} / {types['unknown']} / {types['wrong']} |",
        f"| centre error [mm] mean / p95 / max | {np.mean(pos) if pos else float('nan'):.1f} / {_pct(pos, 95):.1f} / {max(pos) if pos else float('nan'):.1f} |",
        f"| length error [mm] mean / p95 / max | {np.mean(length_err) if pos else float('nan'):.1f} / {_pct(length_err, 95):.1f} / {max(length_err) if pos else float('nan'):.1f} |",
        f"| axis yaw error [deg] mean / p95 / max | {np.mean(yaw_err) if pos else float('nan'):.2f} / {_pct(yaw_err, 95):.2f} / {max(yaw_err) if pos else float('nan'):.2f} |",
        f"| cap end known / of which right | {cap_known} / {cap_right} |",
        f"| rack holes confidently wrong (all scenes) | {racks_wrong} |",
        f"| loose step latency [ms] median / p95 | {_pct(lat, 50) * 1000:.1f} / {_pct(lat, 95) * 1000:.1f} |",
    ]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
