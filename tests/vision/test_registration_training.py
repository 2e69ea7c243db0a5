"""Registration -> train -> eval on a tiny dataset, reproducibility, and dataset files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tube_common.errors import TubeError
from tube_vision.registration import (
    load_dataset,
    random_pattern,
    register,
    sample_scene,
    save_dataset,
    synthetic_cell_factory,
)
from tube_vision.training import evaluate, format_confusion, train


@pytest.fixture(scope="module")
def tiny(vision_cfg, sensor_cfg):
    return register(6, 21, vision_cfg, sensor_cfg, synthetic_cell_factory)


def test_registration_labels_come_from_the_pattern(tiny, vision_cfg):
    rack = vision_cfg.rack.rack_types[0]
    assert tiny.meta["skipped"] == 0
    assert len(tiny.labels) == 6 * rack.rows * rack.cols
    assert tiny.classes[0] == "empty" and set(tiny.classes[1:]) == {t.name for t in vision_cfg.tube_types.values()}
    # replay the scene draws: the labels are the patterns' contents, hole by hole
    rng = np.random.default_rng(21)
    chars = sorted(vision_cfg.tube_types)
    for i in range(6):
        scene = sample_scene(rng, rack, chars, nominal_yaw_rad=vision_cfg.rack.reference_yaw_rad)
        truth = "".join(scene.placement.rows)
        want = [0 if ch == "." else tiny.classes.index(vision_cfg.tube_types[ch].name) for ch in truth]
        assert tiny.labels[tiny.scan_index == i].tolist() == want


def test_register_train_eval(tiny, vision_cfg, sensor_cfg, tmp_path):
    path = tmp_path / "reg.npz"
    save_dataset(path, tiny)
    ds = load_dataset(path)
    assert ds.digest() == tiny.digest()
    model, report = train(ds, vision_cfg, seed=0, epochs=8, batch_size=32)
    assert report.n_train + report.n_val == len(ds.labels)
    held_out = register(2, 977, vision_cfg, sensor_cfg, synthetic_cell_factory)
    ev = evaluate(model, held_out, vision_cfg.confidence_threshold)
    assert ev.n == len(held_out.labels)
    assert ev.confusion.sum() == ev.n
    assert abs(ev.accuracy + ev.wrong + ev.unknown - 1.0) < 1e-9
    assert ev.accuracy > 0.9  # 6 scans are enough: the tube types differ by height
    table = format_confusion(ev.confusion, ev.classes)
    assert table.splitlines()[0].startswith("| truth \\ answer | empty |")


def test_training_is_reproducible(tiny, vision_cfg):
    a, _ = train(tiny, vision_cfg, seed=4, epochs=2)
    b, _ = train(tiny, vision_cfg, seed=4, epochs=2)
    for pa, pb_ in zip(a.net.parameters(), b.net.parameters()):
        assert torch.equal(pa, pb_)


def test_random_patterns_use_only_configured_types(vision_cfg):
    rack = vision_cfg.rack.rack_types[0]
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(50):
        rows = random_pattern(rng, rack, ["1", "2", "3"])
        assert len(rows) == rack.rows and all(len(r) == rack.cols for r in rows)
        seen |= set("".join(rows))
    assert seen == {".", "1", "2", "3"}


def test_bad_dataset_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"nope")
    with pytest.raises(TubeError, match="cannot read"):
        load_dataset(bad)
    with pytest.raises(TubeError, match="cannot read"):
        load_dataset(tmp_path / "missing.npz")


def test_register_needs_a_scan(vision_cfg, sensor_cfg):
    with pytest.raises(TubeError, match="at least 1"):
        register(0, 1, vision_cfg, sensor_cfg, synthetic_cell_factory)


def test_registration_on_the_full_simulator(vision_cfg, sensor_cfg):
    pytest.importorskip("yumi_sim.world")
    from tube_vision.registration import sim_cell_factory

    ds = register(1, 3, vision_cfg, sensor_cfg, sim_cell_factory)
    assert ds.meta["skipped"] == 0 and len(ds.labels) == 50


def test_registration_with_given_patterns(vision_cfg, sensor_cfg, tmp_path, capsys):
    from tube_vision.cli import main

    patterns = tmp_path / "patterns.yaml"
    patterns.write_text(
        "racks:\n"
        "  - name: p1\n    state: |\n" + "".join(f"      {row}\n" for row in ("1" * 10, "2" * 10, "3" * 10, "." * 10, "1.2.3.1.2.")) +
        "  - name: p2\n    state: |\n" + "".join(f"      {row}\n" for row in ("." * 10,) * 5)
    )
    out = tmp_path / "reg.npz"
    assert main(["--quiet", "register", "--scans", "2", "--seed", "8", "--out", str(out), "--world", "synthetic",
                 "--patterns", str(patterns)]) == 0
    ds = load_dataset(out)
    first = ds.labels[ds.scan_index == 0]
    names = [ds.classes[i] for i in first[:30:10]]
    assert names == [vision_cfg.tube_types[c].name for c in "123"]
    assert (ds.labels[ds.scan_index == 1] == 0).all()
