"""Recognition: one cloud in the sensor frame -> racks with poses and per-hole contents.

This is the API the arrange flow calls (ROS-free)::

    cfg = load_vision_config()
    model = load_classifier(cfg.model_path, cfg)
    rec = recognise(points_sensor, T_world_sensor, cfg, model)
    if rec.ok:
        text = rec.to_state_yaml()          # problem format, with pose and confidences
        rec.loose_tubes                     # tubes outside the holes (also top-level in the YAML)

Expected failures come back as a :class:`Recognition` whose ``status`` says what went wrong
(``bad_input``, ``no_rack``, ``several_racks``, ``poor_fit``) and whose ``reason`` is one line.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Mapping

import numpy as np

from tube_common.problem import UNKNOWN, Problem, RackProblem, parse_problem, problem_to_yaml
from tube_vision.classifier import EMPTY_CLASS, TubeClassifier
from tube_vision.config import VisionConfig
from tube_vision.features import hole_grids
from tube_vision.geometry import matrix_to_rpy, transform_points
from tube_vision.loose import LooseTube, UnexpectedObject, find_loose_objects
from tube_vision.rack_detect import DetectStatus, detect_racks

__all__ = [
    "RecognitionStatus",
    "RackRecognition",
    "Recognition",
    "recognise",
    "goal_from_recognition",
    "rack_names",
    "EMPTY_CLOUD",
    "NON_FINITE",
    "BAD_SHAPE",
]

EMPTY_CLOUD = "empty point cloud: the sensor returned no points"
NON_FINITE = "point cloud has {n} non-finite (NaN or inf) points out of {total}; vision.non_finite_points is 'reject'"
BAD_SHAPE = "point cloud must be an (N, 3) array of numbers, got shape {shape}"
BAD_POSE = "T_world_sensor must be a finite rigid (4, 4) transform"


class RecognitionStatus(str, Enum):
    """Outcome of :func:`recognise`."""

    OK = "ok"
    BAD_INPUT = "bad_input"
    NO_RACK = "no_rack"
    SEVERAL_RACKS = "several_racks"
    POOR_FIT = "poor_fit"
    AMBIGUOUS_NAMES = "ambiguous_names"


@dataclass(frozen=True)
class RackRecognition:
    """One recognised rack.

    Attributes:
        name: rack name (``vision.rack.names``: the naming nearest the anchors for the number of racks seen).
        rack_type: key of ``config/racks.yaml``.
        T_world_rack: (4, 4) pose [m], read-only.
        fit_score: ICP fitness in [0, 1]; fit_rmse_m: ICP inlier RMSE [m].
        yaw_by_fit: False when the 180 deg symmetry was resolved by the reference yaw.
        rows: one string per rack row: ``.`` empty, ``1``-``9`` tube type, ``?`` unknown.
        confidence: per hole (row-major nested tuples) the classifier's probability of its answer.
        labels: per hole the class name (``empty`` or a tube type name), also for unknown holes
            (what the classifier would have guessed).
    """

    name: str
    rack_type: str
    T_world_rack: np.ndarray
    fit_score: float
    fit_rmse_m: float
    yaw_by_fit: bool
    rows: tuple[str, ...]
    confidence: tuple[tuple[float, ...], ...]
    labels: tuple[tuple[str, ...], ...]

    @property
    def unknown_holes(self) -> list[tuple[int, int]]:
        """(row, col) of the holes that are ``?``."""
        return [(r, c) for r, row in enumerate(self.rows) for c, ch in enumerate(row) if ch == UNKNOWN]

    def pose_dict(self) -> dict[str, list[float]]:
        """``{"xyz": [x, y, z], "rpy": [roll, pitch, yaw]}`` of ``T_world_rack`` [m, rad]."""
        return {
            "xyz": [round(float(v), 6) for v in self.T_world_rack[:3, 3]],
            "rpy": [round(float(v), 6) for v in matrix_to_rpy(self.T_world_rack)],
        }


@dataclass(frozen=True)
class Recognition:
    """Result of :func:`recognise`.

    Attributes:
        status, reason: the outcome and one line (also on OK: unknown holes, loose tubes, unexpected objects).
        racks: the recognised racks.
        tube_types: type character -> tube type name.
        timings_s: per phase [s].
        loose_tubes: tubes seen outside the holes (lying on the table or across a rack top).
        unexpected_objects: clusters above the table that are neither rack, standing nor lying tube.
    """

    status: RecognitionStatus
    reason: str
    racks: tuple[RackRecognition, ...] = ()
    tube_types: Mapping[str, str] = field(default_factory=dict)
    timings_s: Mapping[str, float] = field(default_factory=dict)
    loose_tubes: tuple[LooseTube, ...] = ()
    unexpected_objects: tuple[UnexpectedObject, ...] = ()

    @property
    def ok(self) -> bool:
        return self.status is RecognitionStatus.OK

    def rack(self, name: str) -> RackRecognition:
        """The rack called ``name``; ``KeyError`` listing the names otherwise."""
        for r in self.racks:
            if r.name == name:
                return r
        raise KeyError(f"no rack {name!r}; seen: {', '.join(r.name for r in self.racks) or 'none'}")

    def to_problem(self) -> Problem:
        """The racks as a :class:`tube_common.problem.Problem` (no goal; ``pose`` and confidences as extra keys).

        The top-level extra key ``loose_tubes`` lists the tubes seen outside the holes (an empty
        list when there are none): ``{xyz [m], yaw_rad, length_m, type ("1".. or None), on}``;
        ``unexpected_objects`` the other clusters: ``{xyz [m], size_m, yaw_rad, on, hole, what}``.
        """
        racks = tuple(
            RackProblem(
                name=r.name,
                rack_type=r.rack_type,
                state=r.rows,
                goal=None,
                raw={
                    "pose": r.pose_dict(),
                    "fit_score": round(r.fit_score, 4),
                    "fit_rmse_m": round(r.fit_rmse_m, 6),
                    "confidence": [" ".join(f"{c:.2f}" for c in row) for row in r.confidence],
                },
            )
            for r in self.racks
        )
        return Problem(racks=racks, tube_types=dict(self.tube_types),
                       extra={"loose_tubes": [t.to_dict() for t in self.loose_tubes],
                              "unexpected_objects": [u.to_dict() for u in self.unexpected_objects]})

    def to_state_yaml(self) -> str:
        """The problem format (``spec/problem-format.md``) of what was seen.

        Each rack carries ``pose`` (``T_world_rack`` as xyz [m] and rpy [rad]), ``fit_score``,
        ``fit_rmse_m`` and ``confidence`` (one line per row, one probability per hole); unknown
        holes are ``?``. The top-level ``loose_tubes`` lists tubes outside the holes (see
        :meth:`to_problem`). Empty string when nothing was recognised.
        """
        if not self.racks:
            return ""
        return problem_to_yaml(self.to_problem())


def _physically_consistent(grids: np.ndarray, idx: np.ndarray, model: TubeClassifier, rack, cfg: VisionConfig) -> np.ndarray:
    """Per hole: does the classifier's answer agree with what the column's points show?

    The network is never trusted alone on inputs unlike its training data (an arm hiding part
    of a hole, a cap half in shadow). A hole is left unknown when:

    * its column holds fewer than ``min_points_per_hole`` points (not seen);
    * the answer is ``empty`` but ``empty_max_points_above_top`` or more points lie over the
      rack top (something stands there);
    * the answer is a tube type but the highest well-populated layer of the column (3 points or
      more) is not the layer of that type's cap top (+-1 layer).
    """
    g = cfg.grid
    counts = np.expm1(2.0 * grids[:, 0].astype(np.float64)).sum(axis=(2, 3))  # (holes, z_cells) points per layer
    dz = g.z_max_m / g.z_cells
    ok = counts.sum(axis=1) >= cfg.min_points_per_hole - 0.5
    above_top = counts[:, int(np.ceil((rack.height_m + 0.005) / dz)) :].sum(axis=1)
    populated = counts >= 2.5
    top_layer = np.where(populated.any(axis=1), g.z_cells - 1 - np.argmax(populated[:, ::-1], axis=1), -1)
    by_name = {t.name: t for t in cfg.tube_types.values()}
    for k, ci in enumerate(idx):
        label = model.classes[int(ci)]
        if label == EMPTY_CLASS:
            ok[k] &= above_top[k] < cfg.empty_max_points_above_top - 0.5
        else:
            cap_top_m = rack.base_m + by_name[label].height_m
            ok[k] &= abs(int(top_layer[k]) - int(cap_top_m / dz)) <= 1
    return ok


def rack_names(fits, cfg: VisionConfig) -> tuple[list[str] | None, str]:
    """Names of the fitted racks, or (None, why) when the naming is ambiguous.

    With n racks seen, the names of ``rack.names[n]`` are given so that the sum of the distances
    between each rack's centre and its name's anchor is smallest. Another naming within
    ``rack.name_margin_m`` of that sum makes it ambiguous: a rack standing about halfway between
    two anchors could take either name, and a wrong name sends tubes to the wrong rack, so
    recognition refuses instead of guessing.
    """
    anchors = cfg.rack.names[len(fits)]
    names = list(anchors)
    xy = [(float(f.T_world_rack[0, 3]), float(f.T_world_rack[1, 3])) for f in fits]
    scored = sorted(
        (sum(math.hypot(xy[i][0] - anchors[n][0], xy[i][1] - anchors[n][1]) for i, n in enumerate(perm)), perm)
        for perm in itertools.permutations(names)
    )
    best_cost, best = scored[0]
    if len(scored) > 1 and scored[1][0] - best_cost < cfg.rack.name_margin_m:
        where = ", ".join(f"({x:.3f}, {y:.3f})" for x, y in xy)
        marks = ", ".join(f"{n} at ({a[0]:.3f}, {a[1]:.3f})" for n, a in anchors.items())
        return None, (f"ambiguous rack names: racks at {where} m are about as near to the anchors {marks} m "
                      f"one way as the other (within {cfg.rack.name_margin_m:.3f} m); place the racks at their "
                      "anchors (config/vision.yaml rack.names)")
    return list(best), ""


def _bad(reason: str, cfg: VisionConfig) -> Recognition:
    return Recognition(RecognitionStatus.BAD_INPUT, reason, tube_types={c: t.name for c, t in cfg.tube_types.items()})


def recognise(points_sensor: np.ndarray, T_world_sensor: np.ndarray, cfg: VisionConfig, model: TubeClassifier) -> Recognition:
    """Recognise racks and tubes in one scan.

    Args:
        points_sensor: cloud (N, 3) [m] in the sensor frame (any float dtype).
        T_world_sensor: (4, 4) sensor calibration.
        cfg: vision configuration.
        model: a classifier that fits ``cfg`` (``load_classifier(path, cfg)``).

    Returns:
        A :class:`Recognition`; ``ok`` when every rack fits well. Holes whose classifier
        confidence is below ``cfg.confidence_threshold`` are ``?``.
    """
    t0 = time.perf_counter()
    chars = {c: t.name for c, t in cfg.tube_types.items()}
    pts = np.asarray(points_sensor)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.issubdtype(pts.dtype, np.number):
        return _bad(BAD_SHAPE.format(shape=tuple(pts.shape)), cfg)
    if len(pts) == 0:
        return _bad(EMPTY_CLOUD, cfg)
    T = np.asarray(T_world_sensor, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
        return _bad(BAD_POSE, cfg)
    finite = np.all(np.isfinite(pts), axis=1)
    n_bad = int(len(pts) - finite.sum())
    if n_bad:
        if cfg.non_finite_points == "reject":
            return _bad(NON_FINITE.format(n=n_bad, total=len(pts)), cfg)
        pts = pts[finite]
        if len(pts) == 0:
            return _bad(EMPTY_CLOUD, cfg)
    points_world = transform_points(T, pts)
    t1 = time.perf_counter()
    det = detect_racks(points_world, cfg)
    t2 = time.perf_counter()
    if not det.ok:
        status = {
            DetectStatus.NO_RACK: RecognitionStatus.NO_RACK,
            DetectStatus.SEVERAL_RACKS: RecognitionStatus.SEVERAL_RACKS,
            DetectStatus.POOR_FIT: RecognitionStatus.POOR_FIT,
        }[det.status]
        return Recognition(status, det.reason, tube_types=chars, timings_s={"detect": t2 - t1})
    char_of = cfg.char_of_type
    names, why = rack_names(det.racks, cfg)
    if names is None:
        return Recognition(RecognitionStatus.AMBIGUOUS_NAMES, why, tube_types=chars, timings_s={"detect": t2 - t1})
    racks = []
    for name, fit in zip(names, det.racks):
        rt = fit.rack_type
        grids = hole_grids(det.points_world, fit.T_world_rack, rt, cfg.grid)
        idx, conf = model.predict(grids)
        conf = np.where(_physically_consistent(grids, idx, model, rt, cfg), conf, 0.0)
        rows, confs, labels = [], [], []
        for r in range(rt.rows):
            row_chars, row_conf, row_lab = [], [], []
            for c in range(rt.cols):
                k = r * rt.cols + c
                label = model.classes[int(idx[k])]
                p = float(conf[k])
                if p < cfg.confidence_threshold:
                    ch = UNKNOWN
                elif label == EMPTY_CLASS:
                    ch = "."
                else:
                    ch = char_of[label]
                row_chars.append(ch)
                row_conf.append(round(p, 4))
                row_lab.append(label)
            rows.append("".join(row_chars))
            confs.append(tuple(row_conf))
            labels.append(tuple(row_lab))
        racks.append(
            RackRecognition(
                name=name, rack_type=rt.name, T_world_rack=fit.T_world_rack, fit_score=fit.fitness,
                fit_rmse_m=fit.rmse_m, yaw_by_fit=fit.yaw_by_fit, rows=tuple(rows), confidence=tuple(confs),
                labels=tuple(labels),
            )
        )
    t3 = time.perf_counter()
    loose = find_loose_objects(det.points_world, det.table_z_world_m, [(f.rack_type, f.T_world_rack) for f in det.racks],
                               cfg, rack_labels=names)
    t4 = time.perf_counter()
    timings = {"prepare": t1 - t0, "detect": t2 - t1, "classify": t3 - t2, "loose": t4 - t3, "total": t4 - t0}
    n_unknown = sum(len(r.unknown_holes) for r in racks)
    parts = []
    if n_unknown:
        parts.append(f"{n_unknown} hole(s) unknown (unseen, or confidence below {cfg.confidence_threshold:.2f})")
    if loose.tubes:
        parts.append(f"{len(loose.tubes)} tube(s) outside the holes: " + "; ".join(t.describe() for t in loose.tubes))
    if loose.unexpected:
        parts.append(f"{len(loose.unexpected)} unexpected object(s), neither rack nor tube: "
                     + "; ".join(u.describe() for u in loose.unexpected))
    return Recognition(RecognitionStatus.OK, "; ".join(parts), tuple(racks), chars, timings, loose.tubes, loose.unexpected)


def goal_from_recognition(rec: Recognition, rack_name: str) -> tuple[tuple[str, ...] | None, str]:
    """The goal pattern of a rack arranged as the goal and scanned (seed Text S1 item 2).

    Each tube type seen in a hole means "only this type may end here"; an empty hole means
    "no tube may end here".

    Returns:
        (rows, "") or (None, reason) when the scan failed, the rack is missing, or some holes
        are unknown (a goal is never guessed).
    """
    if not rec.ok:
        return None, f"no goal: recognition failed: {rec.reason}"
    try:
        rack = rec.rack(rack_name)
    except KeyError as exc:
        return None, f"no goal: {exc.args[0]}"
    unknown = rack.unknown_holes
    if unknown:
        holes = ", ".join(f"({r}, {c})" for r, c in unknown[:8])
        return None, f"no goal: {len(unknown)} hole(s) of rack {rack_name!r} unknown: {holes}; rescan or type the goal"
    if all(set(row) == {"."} for row in rack.rows):
        return None, f"no goal: rack {rack_name!r} is empty"
    # the goal must parse as a goal of the problem format
    text = "racks:\n- name: g\n  state: |\n" + "".join(f"    {row}\n" for row in rack.rows) + "  goal: |\n" + "".join(f"    {row}\n" for row in rack.rows)
    parse_problem(text, "<scanned goal>")
    return rack.rows, ""
