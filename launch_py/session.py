"""A whole cell as one object: bring-up on a private master and ports, calls, ground truth, stop.

Used by ``make demo``, the end-to-end tests and ``bench/end_to_end.py``::

    with CellSession(scene_path) as cell:
        res = cell.rosservice("/tube_exec/arrange", "{goal_pattern: small}")
        truth = cell.ground_truth()

Each session gets its own ROS master on a free port (or the given one), its own copy of the
configuration with free EGM/CAN ports (:mod:`launch_py.cellconfig`), its own log folder and tube
log, and stops every process it started when it ends.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from launch_py.bringup import stop_group
from launch_py.cellconfig import REPO, free_port, make_cell_config

__all__ = ["CellSession", "stop_group", "tubes_accounted", "rows_of", "goal_met_rows"]


def rows_of(state: Any) -> list[str]:
    """Grid rows of a problem-format ``state`` / ``goal`` value, spaces removed."""
    return ["".join(r.split()) for r in str(state).splitlines() if r.strip()]


def goal_met_rows(rows: list[str], goal: list[str]) -> bool:
    """Every tube stands where the goal admits it (the spec's definition)."""
    return all(ch == "." or g in ("*", ch) for row, grow in zip(rows, goal) for ch, g in zip(row, grow))


def tubes_accounted(truth: dict) -> int:
    """Tubes in holes plus tubes seen anywhere else (held, on the table...)."""
    in_holes = sum(ch != "." for rack in truth["racks"] for row in rows_of(rack["state"]) for ch in row)
    return in_holes + len(truth.get("loose_tubes") or [])


class CellSession:
    """Bring the cell up on construction (or ``with``); :meth:`close` stops it.

    Args:
        scene: scene file.
        home: folder for logs, configuration copy and tube log (default: a new temporary one).
        env: environment to start from (default ``os.environ``); ``ROS_MASTER_URI`` is replaced
            unless ``master_uri`` is given.
        extra_args: more ``tube-bringup`` arguments (``--rviz``, ``--cell-only``).
        startup_timeout_s: how long the cell may take to come up [s].
        config: changes to the configuration copy, ``{file: {section: {key: value}}}``, e.g.
            ``{"arrange.yaml": {"arrange": {"plan_ahead": False}}}`` (validated at start-up as usual).
    """

    def __init__(self, scene: Path, *, home: Path | None = None, env: dict[str, str] | None = None,
                 master_uri: str | None = None, extra_args: tuple[str, ...] = (),
                 startup_timeout_s: float = 240.0,
                 config: dict[str, dict[str, dict[str, object]]] | None = None) -> None:
        self.home = Path(home) if home is not None else Path(tempfile.mkdtemp(prefix="tube_cell_"))
        self.home.mkdir(parents=True, exist_ok=True)
        self.config_dir = make_cell_config(self.home / "cell" / "config", config)
        self.tube_log = self.config_dir.parent / "tube_log.jsonl"
        env = dict(os.environ if env is None else env)
        env.update(ROS_MASTER_URI=master_uri or f"http://127.0.0.1:{free_port()}", ROS_IP="127.0.0.1",
                   ROS_HOME=str(self.home), ROS_LOG_DIR=str(self.home / "log"), PYTHONUNBUFFERED="1",
                   TUBE_CONFIG_DIR=str(self.config_dir), ROS_PACKAGE_PATH=f"{REPO}:/usr/share")
        env.pop("ROS_HOSTNAME", None)
        self.env = env
        self.log = self.home / "bringup.log"
        t0 = time.monotonic()
        with open(self.log, "wb") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "launch_py.bringup", "--scene", str(Path(scene).resolve()), *extra_args],
                env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            deadline = time.monotonic() + startup_timeout_s
            while "cell up" not in self.log.read_text(errors="replace"):
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the cell did not come up:\n{self.tail()}")
                time.sleep(0.2)
        except BaseException:
            self.close()
            raise
        self.startup_s = time.monotonic() - t0

    def tail(self, n: int = 8) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def rosservice(self, service: str, args: str = "", timeout_s: float = 900.0) -> dict:
        """``rosservice call SERVICE ARGS`` as an operator types it; the response as a dict."""
        argv = [str(REPO / ".venv" / "bin" / "rosservice"), "call", service] + ([args] if args else [])
        out = subprocess.run(argv, env=self.env, capture_output=True, text=True, timeout=timeout_s)
        if out.returncode != 0:
            raise RuntimeError(f"rosservice call {service} failed: {out.stderr.strip() or out.stdout.strip()}\n"
                               f"{self.diagnosis()}")
        return yaml.safe_load(out.stdout) or {}

    def diagnosis(self, n: int = 12) -> str:
        """The last ``n`` lines of the bring-up log and of every node's log (for failure messages:
        the session's folder may be gone when the failure is read)."""
        parts = [f"--- bringup.log ({'running' if self.proc.poll() is None else f'exited {self.proc.returncode}'}):",
                 self.tail(n)]
        for log in sorted((self.home / "log" / "tube_bringup").glob("*.log")):
            try:
                lines = log.read_text(errors="replace").splitlines()[-n:]
            except OSError:
                continue
            parts += [f"--- {log.name}:", *lines]
        return "\n".join(parts)

    def ground_truth(self) -> dict:
        """The simulator's ground truth (racks with state and pose, loose tubes)."""
        return yaml.safe_load(self.rosservice("/yumi_sim/get_ground_truth")["state_yaml"])

    def close(self) -> int:
        return stop_group(self.proc, 30.0)

    def __enter__(self) -> "CellSession":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
