"""The exploration record of the combined planner (seed Text S5, Figure S3).

Every attempt gets an id in the seed's style: ``TP<k>`` is the k-th task plan (from the present
state), ``GR<k>.<j>`` and ``MP<k>.<j>`` the grasp reasoning and motion planning of step ``j`` of
task plan ``k``. Outcomes: a TP is ``solved``/``infeasible``/``timeout``/``invalid``; GR and MP are
``success`` or ``failed``. An arrow of Figure S3 is a step: blue when GR and MP succeeded, orange
when GR succeeded but MP failed, red when GR failed. :func:`draw_exploration` draws that figure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

__all__ = ["Attempt", "ExplorationRecord", "draw_exploration", "step_colour"]

_KINDS = ("TP", "GR", "MP")


@dataclass(frozen=True)
class Attempt:
    """One TP, GR or MP attempt.

    Attributes:
        attempt_id: ``TP3``, ``GR3.1``, ``MP3.1``.
        kind: ``TP``, ``GR`` or ``MP``.
        tp: the task-plan number k (from 1).
        step: the step j within the task plan (from 0), -1 for a TP.
        outcome: see the module docstring.
        time_s: wall time [s].
        move: the logical move, e.g. ``2: main[0,3] -> main[4,9]`` ('' for a TP).
        detail: plain-JSON details (arms, candidate counts, pairs tried, reasons).
    """

    attempt_id: str
    kind: str
    tp: int
    step: int
    outcome: str
    time_s: float
    move: str = ""
    detail: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {
            "id": self.attempt_id,
            "kind": self.kind,
            "tp": self.tp,
            "step": self.step,
            "outcome": self.outcome,
            "time_s": round(self.time_s, 4),
            "move": self.move,
            "detail": dict(self.detail),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Attempt":
        """Inverse of :meth:`to_dict`."""
        return cls(str(d["id"]), str(d["kind"]), int(d["tp"]), int(d["step"]), str(d["outcome"]),
                   float(d["time_s"]), str(d.get("move", "")), dict(d.get("detail", {})))


class ExplorationRecord:
    """Append-only list of attempts, with ids assigned in the seed's style."""

    def __init__(self) -> None:
        self._attempts: list[Attempt] = []
        self._tp = 0

    def task_plan(self, outcome: str, time_s: float, **detail: Any) -> Attempt:
        """Record a new task plan TP<k> (k counts from 1)."""
        self._tp += 1
        a = Attempt(f"TP{self._tp}", "TP", self._tp, -1, outcome, time_s, "", detail)
        self._attempts.append(a)
        return a

    def step(self, kind: str, step: int, outcome: str, time_s: float, move: str, **detail: Any) -> Attempt:
        """Record GR<k>.<j> or MP<k>.<j> for step j of the current task plan."""
        if kind not in ("GR", "MP"):
            raise ValueError(f"kind {kind!r} is not GR or MP")
        if self._tp == 0:
            raise ValueError("a GR or MP needs a TP first")
        a = Attempt(f"{kind}{self._tp}.{step}", kind, self._tp, step, outcome, time_s, move, detail)
        self._attempts.append(a)
        return a

    @property
    def attempts(self) -> tuple[Attempt, ...]:
        """Every attempt, in order."""
        return tuple(self._attempts)

    @property
    def n_task_plans(self) -> int:
        """Number of TP attempts."""
        return self._tp

    @property
    def n_reexplorations(self) -> int:
        """Re-explorations: task plans after the first (each follows a GR or MP failure)."""
        return max(0, self._tp - 1)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form: ``{"attempts": [...], "task_plans": n, "reexplorations": n}``."""
        return {
            "attempts": [a.to_dict() for a in self._attempts],
            "task_plans": self._tp,
            "reexplorations": self.n_reexplorations,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ExplorationRecord":
        """Inverse of :meth:`to_dict`."""
        rec = cls()
        for a in d.get("attempts", []):
            att = Attempt.from_dict(a)
            rec._attempts.append(att)
            rec._tp = max(rec._tp, att.tp)
        return rec


def step_colour(gr: Attempt | None, mp: Attempt | None) -> str:
    """Figure S3's arrow colour for a step: ``blue``, ``orange`` (MP failed) or ``red`` (GR failed)."""
    if gr is None or gr.outcome != "success":
        return "red"
    if mp is None or mp.outcome != "success":
        return "orange"
    return "blue"


_COLOURS = {"blue": "#1f5fbf", "orange": "#f08c00", "red": "#d62728"}


def draw_exploration(record: ExplorationRecord, path: str | Path, title: str = "") -> Path:
    """Draw the record like Figure S3: one row per task plan, one arrow per step, dashed re-explorations.

    Args:
        record: the exploration record.
        path: image file to write (format from the suffix, e.g. ``.png``, ``.svg``).
        title: optional title.

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    by_tp: dict[int, dict[int, dict[str, Attempt]]] = {}
    tps: dict[int, Attempt] = {}
    for a in record.attempts:
        if a.kind == "TP":
            tps[a.tp] = a
        else:
            by_tp.setdefault(a.tp, {}).setdefault(a.step, {})[a.kind] = a
    # Layout first: a re-planned TP starts from the present state, i.e. where the last one failed.
    layout: list[tuple[int, float, list[tuple[int, str, Attempt | None, Attempt | None]]]] = []
    x = 0.0
    for k in sorted(tps):
        steps = by_tp.get(k, {})
        drawn = []
        for j in sorted(steps):
            gr, mp = steps[j].get("GR"), steps[j].get("MP")
            colour = step_colour(gr, mp)
            drawn.append((j, colour, gr, mp))
            if colour != "blue":
                break
        layout.append((k, x, drawn))
        x += sum(1.0 for d in drawn if d[1] == "blue")
    max_x = max([start + len(drawn) for _, start, drawn in layout] + [1.0])
    n_rows = max(1, len(tps))
    fig, ax = plt.subplots(figsize=(2.5 + 1.1 * max_x, 1.4 + 0.75 * n_rows))
    ax.set_xlim(-1.3, max_x + 0.4)
    ax.set_ylim(-n_rows + 0.3, 0.8)
    ax.axis("off")
    prev_fail: tuple[float, float] | None = None
    for row, (k, start, drawn) in enumerate(layout):
        y = -row
        tp = tps[k]
        ax.text(-1.25, y, f"{tp.attempt_id}\n{tp.outcome}", va="center", ha="left", fontsize=8, weight="bold")
        x = start
        if prev_fail is not None:
            ax.annotate("", xy=(x, y + 0.12), xytext=prev_fail,
                        arrowprops=dict(arrowstyle="->", linestyle="--", color=_COLOURS["blue"], lw=1.2))
        ax.plot([x], [y], "o", color="black", ms=4)
        prev_fail = None
        for j, colour, gr, mp in drawn:
            ax.annotate("", xy=(x + 0.9, y), xytext=(x, y),
                        arrowprops=dict(arrowstyle="-|>", color=_COLOURS[colour], lw=2.0))
            label = (gr.attempt_id if gr else f"GR{k}.{j}") + ("\n" + mp.attempt_id if mp else "")
            ax.text(x + 0.45, y + 0.1, label, ha="center", va="bottom", fontsize=6.5)
            ax.plot([x + 1.0], [y], "o", color="black", ms=4)
            if colour == "blue":
                x += 1.0
            else:
                prev_fail = (x + 0.5, y - 0.05)
    ax.legend(handles=[Line2D([0], [0], color=_COLOURS["blue"], lw=2, label="GR and MP succeeded"),
                       Line2D([0], [0], color=_COLOURS["orange"], lw=2, label="GR succeeded, MP failed"),
                       Line2D([0], [0], color=_COLOURS["red"], lw=2, label="GR failed"),
                       Line2D([0], [0], color=_COLOURS["blue"], lw=1.2, ls="--", label="re-exploration")],
              loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=4, fontsize=7, frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
