"""The append-only tube log: one JSON object per line for every tube moved, and one per job.

Every line carries ``record`` (``move`` or ``job``) and ``job_id``. A move line says which tube type
went from which hole to which hole, when, with what outcome and which fault, if any. The file is
opened in append mode for every write and flushed and fsync'ed, so that a crash loses at most the
line being written and never rewrites history.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from tube_common.plan import HoleRef

__all__ = ["TubeLog", "MoveRecord", "read_log"]

#: Outcomes a move line may have.
MOVE_OUTCOMES = ("placed", "failed_before_pick", "dropped", "failed_holding", "unverified")


def _hole(h: HoleRef | None) -> dict[str, Any] | None:
    return None if h is None else {"rack": h.rack, "row": h.row, "col": h.col}


@dataclass(frozen=True)
class MoveRecord:
    """One tube moved (or attempted). Times are UNIX seconds."""

    job_id: str
    move_index: int
    tube_type: str
    from_hole: HoleRef
    to_hole: HoleRef
    arm: str
    start_s: float
    end_s: float
    outcome: str
    fault: str = ""
    cause: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "record": "move",
            "job_id": self.job_id,
            "move_index": self.move_index,
            "tube_type": self.tube_type,
            "from": _hole(self.from_hole),
            "to": _hole(self.to_hole),
            "arm": self.arm,
            "start_s": round(self.start_s, 3),
            "end_s": round(self.end_s, 3),
            "outcome": self.outcome,
            "fault": self.fault,
            "cause": self.cause,
        }


class TubeLog:
    """Appends move and job records to a JSON-lines file (thread-safe)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    def _append(self, obj: Mapping[str, Any]) -> None:
        line = json.dumps(obj, sort_keys=True) + "\n"
        with self._lock:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(line)
                f.flush()
                os.fsync(f.fileno())

    def move(self, record: MoveRecord) -> None:
        """Append one move line."""
        if record.outcome not in MOVE_OUTCOMES:
            raise ValueError(f"outcome {record.outcome!r} is not one of {MOVE_OUTCOMES}")
        self._append(record.to_dict())

    def job(self, job_id: str, summary: Mapping[str, Any]) -> None:
        """Append the summary line of a finished job."""
        obj = {"record": "job", "job_id": job_id, "time_s": round(time.time(), 3)}
        obj.update(summary)
        self._append(obj)


def read_log(path: Path) -> list[dict[str, Any]]:
    """All records of a log file, oldest first (a torn last line is skipped)."""
    out = []
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return []
    for line in lines:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
