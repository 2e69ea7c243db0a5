"""A private copy of the cell's configuration with free loopback ports (demo and tests).

Several cells on one machine (a demo beside a test run, parallel CI jobs) must not share the
EGM UDP ports or the CAN endpoint. :func:`make_cell_config` copies ``config/`` and gives the copy
free ports and its own tube log; point ``TUBE_CONFIG_DIR`` at it for every process of one cell.
"""

from __future__ import annotations

import shutil
import socket
from pathlib import Path

import yaml

__all__ = ["REPO", "free_port", "make_cell_config"]

REPO = Path(__file__).resolve().parents[1]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (TCP by default, UDP with SOCK_DGRAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_cell_config(dst: Path, overrides: dict[str, dict[str, dict[str, object]]] | None = None) -> Path:
    """Copy ``config/`` to ``dst`` with free EGM and CAN ports and the tube log beside it.

    Beside ``dst``, ``urdf/`` and ``models/`` link to the repository's (paths some configuration
    gives relative to the folder that holds ``config/``). ``overrides`` changes the copy,
    ``{file: {section: {key: value}}}``. Returns ``dst``.
    """
    dst = Path(dst)
    shutil.copytree(REPO / "config", dst, dirs_exist_ok=True)
    for folder in ("urdf", "models"):
        link = dst.parent / folder
        if not link.exists():
            link.symlink_to(REPO / folder, target_is_directory=True)
    egm = yaml.safe_load((dst / "egm.yaml").read_text())
    egm["sensor_ports"] = {"left": free_port(socket.SOCK_DGRAM), "right": free_port(socket.SOCK_DGRAM)}
    (dst / "egm.yaml").write_text(yaml.safe_dump(egm, sort_keys=False))
    grip = yaml.safe_load((dst / "gripper.yaml").read_text())
    grip["bus"]["port"] = free_port()
    (dst / "gripper.yaml").write_text(yaml.safe_dump(grip, sort_keys=False))
    arrange = yaml.safe_load((dst / "arrange.yaml").read_text())
    arrange["arrange"]["tube_log"] = str(dst.parent / "tube_log.jsonl")
    arrange["arrange"]["captured_goals"] = str(dst.parent / "captured_goals.yaml")
    (dst / "arrange.yaml").write_text(yaml.safe_dump(arrange, sort_keys=False))
    for name, sections in (overrides or {}).items():
        raw = yaml.safe_load((dst / name).read_text()) or {}
        for section, values in sections.items():
            raw.setdefault(section, {}).update(values)
        (dst / name).write_text(yaml.safe_dump(raw, sort_keys=False))
    return dst
