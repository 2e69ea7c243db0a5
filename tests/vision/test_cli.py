"""tube-vision: the commands end to end, and one clear line (no traceback) for each bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from tube_vision.cli import main
from yumi_sim.phoxi import load_scan

REPO = Path(__file__).resolve().parents[2]


def _child(*args):
    """The real console entry in a child process: (exit code, stdout, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "tube_vision.cli", "--quiet", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    return proc.returncode, proc.stdout, proc.stderr


@pytest.fixture
def run(capsys):
    """The same entry in this process (fast): (exit code, stdout, stderr)."""

    def _run(*args):
        capsys.readouterr()
        code = main(["--quiet", *args])
        cap = capsys.readouterr()
        return code, cap.out, cap.err

    return _run


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_register_train_eval_through_the_cli(tmp_path, capsys):
    data = tmp_path / "reg.npz"
    model = tmp_path / "m.pt"
    assert main(["--quiet", "register", "--scans", "1", "--seed", "5", "--out", str(data), "--world", "synthetic"]) == 0
    assert "50 holes from 1 of 1 scans" in capsys.readouterr().out
    assert main(["--quiet", "train", "--data", str(data), "--out", str(model), "--epochs", "1"]) == 0
    assert model.is_file()
    assert main(["--quiet", "eval", "--data", str(data), "--model", str(model)]) == 0
    out = capsys.readouterr().out
    assert "accuracy:" in out and "| truth \\ answer |" in out
    assert main(["--quiet", "eval", "--data", str(data), "--model", str(model), "--min-accuracy", "1.01"]) == 1


def test_scan_prints_the_state_and_saves_the_cloud(tmp_path, run):
    saved = tmp_path / "scan.npz"
    code, out, err = run("scan", "--world", "synthetic", "--save", str(saved))
    assert code == 0, err
    doc = yaml.safe_load(out)
    assert doc["racks"][0]["name"] == "main" and "pose" in doc["racks"][0]
    code2, out2, _ = run("scan", "--cloud", str(saved))
    assert code2 == 0 and yaml.safe_load(out2)["racks"][0]["state"] == doc["racks"][0]["state"]
    code3, out3, err3 = run("scan", "--cloud", str(saved), "--goal", "main")
    # the default scene is mixed: as a goal it reads type by type, or refuses on unknown holes
    assert (code3 == 0 and len(out3.splitlines()) == 5) or (code3 == 1 and "unknown" in err3)


def test_bad_inputs_give_one_line(tmp_path, run):
    scan_file = tmp_path / "nan.npz"
    T = np.eye(4)
    np.savez(scan_file, points_sensor=np.full((10, 3), np.nan, np.float32), intensity=np.ones(10, np.float32),
             T_world_sensor=T, frame_id=np.array("phoxi_optical"))
    code, _, err = run("scan", "--cloud", str(scan_file))
    assert code == 2 and "non-finite" in _one_line(err)
    empty = tmp_path / "empty.npz"
    np.savez(empty, points_sensor=np.zeros((0, 3), np.float32), intensity=np.zeros(0, np.float32), T_world_sensor=T,
             frame_id=np.array("phoxi_optical"))
    code, _, err = run("scan", "--cloud", str(empty))
    assert code == 2 and "empty point cloud" in _one_line(err)
    code, _, err = run("eval", "--data", str(tmp_path / "missing.npz"))
    assert code == 2 and "cannot read" in _one_line(err)
    code, _, err = run("scan", "--model", str(tmp_path / "none.pt"))
    assert code == 2 and "no such file" in _one_line(err)
    bad_cfg = tmp_path / "vision.yaml"
    raw = yaml.safe_load((REPO / "config" / "vision.yaml").read_text())
    raw["tube_types"]["4"] = "green_cap"
    bad_cfg.write_text(yaml.safe_dump(raw))
    code, _, err = run("--config", str(bad_cfg), "scan")
    assert code == 2 and "unknown tube type 'green_cap'" in _one_line(err)


def test_model_not_matching_the_tube_types_is_one_line(tmp_path):
    raw = yaml.safe_load((REPO / "config" / "vision.yaml").read_text())
    del raw["tube_types"]["3"]
    raw["classifier"]["model"] = str(REPO / "models" / "tube_classifier.pt")
    cfg = tmp_path / "vision.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    code, _, err = _child("--config", str(cfg), "scan", "--world", "synthetic")
    assert code == 2
    assert "do not match the configured tube types" in _one_line(err)


def test_no_rack_exits_1(tmp_path, run):
    scene = tmp_path / "far.npz"
    pts = np.random.default_rng(0).uniform([0.3, -0.2, 0.0], [0.5, 0.2, 0.0005], size=(5000, 3)).astype(np.float32)
    np.savez(scene, points_sensor=pts, intensity=np.ones(len(pts), np.float32), T_world_sensor=np.eye(4),
             frame_id=np.array("world"))
    code, _, err = run("scan", "--cloud", str(scene))
    assert code == 1 and _one_line(err).startswith("tube-vision: no_rack:")
    assert load_scan(scene).points_sensor.shape == (5000, 3)


def test_scan_of_a_cloud_with_a_lying_tube_prints_it(tmp_path, run, vision_cfg, sensor_cfg):
    from conftest import placement
    from tube_vision.synthetic import LooseTubePlacement, SyntheticCell, lying_tube_pose
    from yumi_sim.phoxi import PhoxiSim, save_scan

    tube = LooseTubePlacement("2", lying_tube_pose((0.30, 0.15), 0.3, vision_cfg.tube_types["2"].diameter_m / 2.0))
    with SyntheticCell([placement(vision_cfg)], dict(vision_cfg.tube_types), loose_tubes=[tube]) as cell:
        scan = PhoxiSim(cell, sensor_cfg).acquire(np.random.default_rng(61))
    saved = tmp_path / "lying.npz"
    save_scan(saved, scan)
    code, out, err = run("scan", "--cloud", str(saved))
    assert code == 0, err
    (entry,) = yaml.safe_load(out)["loose_tubes"]
    assert entry["type"] == "2" and entry["on"] == "table"
    assert "# 1 tube(s) outside the holes: type 2 (" in err and "mm) on the table at (0.33" in err
