"""The gripper's footprint over a rack: which neighbouring tubes block which grasps.

The simple filters of the task planner (seed Text S3) look at the 3x3 neighbourhood of a hole,
but the YuMi's servo gripper is larger than that: its body (75 x 40 mm) sits 27 mm above the
fingertips, so a tube 25 mm taller than the grasped one collides with it up to two holes away,
and the finger pads' corners sweep into diagonal neighbours while closing. Grasp reasoning finds
such collisions exactly, but one logical move at a time and at a cost of IK per candidate; the
task planner keeps proposing moves that fail for this reason.

A :class:`GripperFootprint` tabulates, once per rack type, for every tube type and every
candidate grasp, which neighbour *offsets* and neighbour *types* collide with the gripper alone
(open at the approach width with the tube in its hole, and closed on the tube with the tube out
of the world -- the two checks of :func:`grasp_reasoning.check_pose`). Those collisions depend
only on the relative geometry, so the table holds for every hole of every rack of that type,
whatever its pose. A :class:`FootprintFilter` then answers, on the task planner's padded cells,
in microseconds: is there any grasp of this tube at this hole that no neighbour blocks, and is
there a common one (same ring) at the pick and at the place? This is a *necessary* condition for
grasp reasoning to succeed (the arm, IK and the table are not considered), so pruning with it
never removes a move grasp reasoning would accept.

Built in a private pybullet DIRECT client with a gripper-only model cut out of the robot's URDF
(the TCP as its root link), so the geometry is exactly the planning world's.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from tube_common.config import RackType, TubeType
from tube_common.errors import ConfigError
from tube_planner_daemon.grasp_reasoning import grip_width_m
from tube_planner_daemon.grasps import GraspCandidate, T_tube_tcp
from tube_planner_daemon.kinematics import urdf_origin
from tube_planner_daemon.task.grasp_filter import GraspFilter, frozen_tubes
from tube_planner_daemon.task.weights import WeightMap
from tube_planner_daemon.transforms import matrix_to_quaternion_xyzw, matrix_to_rpy, translation

__all__ = ["GripperFootprint", "FootprintFilter", "FootprintWeightMap", "footprint_for", "frozen_tubes", "gripper_urdf",
           "packing_limit", "WINDOW"]

#: Offsets (rows, columns) examined around a hole: -WINDOW .. WINDOW each way.
WINDOW = 3
_EMPTY = ord(".")


def gripper_urdf(urdf_path: Path, side: str = "r") -> str:
    """A URDF of one servo gripper alone, rooted at its TCP, cut out of the robot's description.

    Args:
        urdf_path: the robot description (``urdf/yumi.urdf``).
        side: ``r`` or ``l``.

    Returns:
        URDF text: root link ``tcp`` (the TCP frame), the gripper base fixed to it, the two
        prismatic fingers as in the robot.

    Raises:
        ConfigError: the description lacks the gripper's links or joints.
    """
    root = ET.parse(urdf_path).getroot()
    links = {el.get("name"): el for el in root.findall("link")}
    joints = {el.get("name"): el for el in root.findall("joint")}
    base, flange, tcp = f"gripper_{side}_base", f"yumi_link_7_{side}", f"yumi_tcp_{side}"

    def joint_to(child: str) -> ET.Element:
        for j in joints.values():
            c = j.find("child")
            if c is not None and c.get("link") == child:
                return j
        raise ConfigError(f"urdf.{child}", "no joint leads to this link")

    j_base, j_tcp = joint_to(base), joint_to(tcp)
    for j in (j_base, j_tcp):
        parent = j.find("parent")
        if parent is None or parent.get("link") != flange:
            raise ConfigError(f"urdf.{j.get('name')}", f"expected parent {flange}")
    T_tcp_base = np.linalg.inv(urdf_origin(j_tcp.find("origin"))) @ urdf_origin(j_base.find("origin"))
    finger_joints = [j for j in joints.values() if j.find("parent") is not None
                     and j.find("parent").get("link") == base and j.get("type") == "prismatic"]
    if len(finger_joints) != 2 or base not in links:
        raise ConfigError(f"urdf.{base}", "expected the gripper base with two prismatic fingers")
    rpy = matrix_to_rpy(T_tcp_base[:3, :3])
    parts = ['<?xml version="1.0"?>', '<robot name="servo_gripper">',
             '  <link name="tcp"><inertial><origin xyz="0 0 0"/><mass value="0.01"/>'
             '<inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>',
             f'  <joint name="tcp_to_base" type="fixed"><parent link="tcp"/><child link="{base}"/>'
             f'<origin xyz="{" ".join(repr(float(v)) for v in T_tcp_base[:3, 3])}" '
             f'rpy="{" ".join(repr(float(v)) for v in rpy)}"/></joint>',
             ET.tostring(links[base], encoding="unicode")]
    for j in finger_joints:
        child = j.find("child").get("link")
        j = ET.fromstring(ET.tostring(j))
        mimic = j.find("mimic")
        if mimic is not None:
            j.remove(mimic)  # set explicitly, as the planning world does
        parts.append(ET.tostring(j, encoding="unicode"))
        parts.append(ET.tostring(links[child], encoding="unicode"))
    parts.append("</robot>")
    return "\n".join(parts)


@dataclass(frozen=True)
class _TypeTable:
    """Blocked grasps of one tube type (bit i = candidate i).

    Attributes:
        valid: grasps free of the rack with no neighbour at all.
        ring_masks: per ring, the candidates of that ring.
        blocked: (dr, dc) -> neighbour type character -> grasps that neighbour blocks.
    """

    valid: int
    ring_masks: tuple[int, ...]
    blocked: Mapping[tuple[int, int], Mapping[str, int]]


class GripperFootprint:
    """Blocked-grasp tables of one rack type for a set of tube types.

    Args:
        urdf_path: the robot description.
        rack_type: the rack.
        tube_types: type character -> tube type.
        candidates: type character -> the type's candidate grasps.
        tolerance_m: contacts shallower than this are not collisions (the planning world's).
    """

    def __init__(self, urdf_path: Path, rack_type: RackType, tube_types: Mapping[str, TubeType],
                 candidates: Mapping[str, Sequence[GraspCandidate]], tolerance_m: float) -> None:
        self.rack_type = rack_type
        self.tables: dict[str, _TypeTable] = {}
        import pybullet as pb

        cid = pb.connect(pb.DIRECT)
        try:
            self._build(pb, cid, urdf_path, rack_type, tube_types, candidates, tolerance_m)
        finally:
            pb.disconnect(physicsClientId=cid)

    def _build(self, pb, cid: int, urdf_path: Path, rack_type: RackType, tube_types: Mapping[str, TubeType],
               candidates: Mapping[str, Sequence[GraspCandidate]], tol: float) -> None:
        import tempfile

        with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as f:
            f.write(gripper_urdf(urdf_path))
            path = f.name
        try:
            grip = pb.loadURDF(path, useFixedBase=True, physicsClientId=cid)
        finally:
            Path(path).unlink(missing_ok=True)
        fingers = [i for i in range(pb.getNumJoints(grip, physicsClientId=cid))
                   if pb.getJointInfo(grip, i, physicsClientId=cid)[2] == pb.JOINT_PRISMATIC]
        # A rack big enough for the whole window around its centre hole.
        n = 2 * WINDOW + 1
        big = replace(rack_type, rows=n, cols=n)
        rack = _rack_body(pb, cid, big)
        centre = (WINDOW, WINDOW)
        T_hole = {(r, c): translation(big.hole_center_in_rack(r, c)) for r in range(n) for c in range(n)}
        offsets = [(dr, dc) for dr in range(-WINDOW, WINDOW + 1) for dc in range(-WINDOW, WINDOW + 1)
                   if (dr, dc) != (0, 0)]
        shapes = {}
        for ch, tube in tube_types.items():
            radius = max(tube.diameter_m, tube.cap_diameter_m) / 2
            shapes[ch] = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=tube.height_m,
                                                 physicsClientId=cid)
        # One body per (type, offset), parked until used; bodies never collide with each other
        # (filter groups: gripper 2, environment 1).
        pb.setCollisionFilterGroupMask(rack, -1, 1, 2, physicsClientId=cid)
        for link in range(-1, pb.getNumJoints(grip, physicsClientId=cid)):
            pb.setCollisionFilterGroupMask(grip, link, 2, 1, physicsClientId=cid)
        park = [0.0, 0.0, -50.0]
        bodies: dict[tuple[str, tuple[int, int]], int] = {}
        for ch, tube in tube_types.items():
            for off in [(0, 0)] + offsets:
                b = pb.createMultiBody(0.0, shapes[ch], basePosition=park, physicsClientId=cid)
                pb.setCollisionFilterGroupMask(b, -1, 1, 2, physicsClientId=cid)
                bodies[(ch, off)] = b
        hole_of = {b: off for (ch, off), b in bodies.items()}

        def put(ch: str, off: tuple[int, int], on: bool) -> None:
            b = bodies[(ch, off)]
            if not on:
                pb.resetBasePositionAndOrientation(b, park, [0, 0, 0, 1], physicsClientId=cid)
                return
            r, c = centre[0] + off[0], centre[1] + off[1]
            T = T_hole[(r, c)] @ translation((0.0, 0.0, tube_types[ch].height_m / 2))
            pb.resetBasePositionAndOrientation(b, T[:3, 3].tolist(), [0, 0, 0, 1], physicsClientId=cid)

        def hits() -> set:
            pb.performCollisionDetection(physicsClientId=cid)
            out = set()
            for pt in pb.getContactPoints(bodyA=grip, physicsClientId=cid):
                if pt[8] < -tol:
                    out.add(pt[2])
            return out

        for ch, tube in tube_types.items():
            cands = candidates[ch]
            valid = 0
            blocked: dict[tuple[int, int], dict[str, int]] = {off: {} for off in offsets}
            ring_masks: dict[int, int] = {}
            for i, cand in enumerate(cands):
                ring_masks[cand.ring] = ring_masks.get(cand.ring, 0) | (1 << i)
                T = T_hole[centre] @ T_tube_tcp(cand.spec)
                pb.resetBasePositionAndOrientation(grip, T[:3, 3].tolist(), matrix_to_quaternion_xyzw(T[:3, :3]),
                                                   physicsClientId=cid)
                free = True
                for width, with_self in ((cand.spec.width_m, True), (grip_width_m(tube), False)):
                    for j in fingers:
                        pb.resetJointState(grip, j, min(max(width / 2.0, 0.0), 0.025), physicsClientId=cid)
                    put(ch, (0, 0), with_self)
                    h = hits()
                    put(ch, (0, 0), False)
                    if h:  # the rack (or the tube itself while open)
                        free = False
                        break
                    for other in tube_types:
                        for off in offsets:
                            put(other, off, True)
                        for b in hits():
                            off = hole_of[b]
                            blocked[off][other] = blocked[off].get(other, 0) | (1 << i)
                        for off in offsets:
                            put(other, off, False)
                if free:
                    valid |= 1 << i
            self.tables[ch] = _TypeTable(
                valid=valid,
                ring_masks=tuple(ring_masks[k] for k in sorted(ring_masks)),
                blocked={off: dict(m) for off, m in blocked.items() if m},
            )

def _rack_body(pb, cid: int, rt: RackType) -> int:
    """The rack as the planning world builds it (floor, walls between and around the holes)."""
    from tube_planner_daemon.planning_world import rack_boxes

    boxes = rack_boxes(rt)
    shape = pb.createCollisionShapeArray(shapeTypes=[pb.GEOM_BOX] * len(boxes), halfExtents=[b[0] for b in boxes],
                                         collisionFramePositions=[b[1] for b in boxes], physicsClientId=cid)
    return pb.createMultiBody(0.0, shape, basePosition=[0, 0, 0], physicsClientId=cid)


class FootprintFilter(GraspFilter):
    """The footprint test on the task planner's padded cells (one layout).

    Args:
        layout: the task state's :class:`~tube_planner_daemon.task.state.RackLayout`.
        footprints: rack name -> that rack's footprint tables (racks without one are not filtered).
    """

    description = "the gripper's footprint"

    def __init__(self, layout, footprints: Mapping[str, GripperFootprint]) -> None:
        super().__init__(layout)
        index = {h: i for i, h in enumerate(layout.holes) if h is not None}
        for i, h in enumerate(layout.holes):
            if h is None or h.rack not in footprints:
                continue
            fp = footprints[h.rack]
            byk: dict[int, list[tuple[int, dict[int, int]]]] = {}
            near = []
            for dr in range(-WINDOW, WINDOW + 1):
                for dc in range(-WINDOW, WINDOW + 1):
                    if (dr, dc) == (0, 0):
                        continue
                    j = index.get(type(h)(h.rack, h.row + dr, h.col + dc))
                    if j is None:
                        continue
                    blocks = False
                    for ch, t in fp.tables.items():
                        m = {ord(o): v for o, v in t.blocked.get((dr, dc), {}).items()}
                        if m:
                            byk.setdefault(ord(ch), []).append((j, m))
                            blocks = True
                    if blocks:
                        near.append(j)
            self._near[i] = tuple(near)
            self._nbk[i] = {k: tuple(v) for k, v in byk.items()}
            self._tab[i] = {ord(ch): (t.valid, t.ring_masks) for ch, t in fp.tables.items()}



_CACHE: dict[tuple, GripperFootprint] = {}


def footprint_for(urdf_path: Path, rack_type: RackType, tube_types: Mapping[str, TubeType],
                  candidates: Mapping[str, Sequence[GraspCandidate]], tolerance_m: float) -> GripperFootprint:
    """A :class:`GripperFootprint`, built once per process for the same inputs (about 2 s each)."""
    path = Path(urdf_path)
    key = (str(path.resolve()), path.stat().st_mtime_ns, rack_type, tuple(sorted(tube_types.items())),
           tuple(sorted((ch, tuple(c)) for ch, c in candidates.items() if ch in tube_types)), float(tolerance_m))
    fp = _CACHE.get(key)
    if fp is None:
        fp = GripperFootprint(path, rack_type, tube_types, {ch: candidates[ch] for ch in tube_types}, tolerance_m)
        _CACHE[key] = fp
    return fp



def packing_limit(filt: FootprintFilter, state, max_states: int = 20000) -> tuple[str, int, int, int] | None:
    """Proof that the goal cannot be built: more tubes of a type than the gripper can put in its holes.

    For each type, the holes its goal admits are filled one tube at a time, each placement needing
    a grasp free of the tubes already there (tubes of other types and the arm are ignored, so
    this is optimistic). If no order reaches as many tubes as there are of the type, no plan can
    exist: the last tubes would have to go between neighbours that block every grasp.

    Args:
        filt: the footprint filter of the state's layout.
        state: the task state.
        max_states: at most this many sets of filled holes are examined per type.

    Returns:
        (type character, tubes of the type, holes admitting it, most tubes placeable) for the first
        type that cannot be placed, or None when every type fits (or the search was cut short, or
        the goal has ``*`` holes).
    """
    lay = state.layout
    if any("*" in row for rows in lay.goals for row in rows):
        return None
    counts: dict[int, int] = {}
    for b in state.cells:
        if b != _EMPTY:
            counts[b] = counts.get(b, 0) + 1
    empty_cells = bytes([_EMPTY]) * len(state.cells)
    for k in sorted(counts):
        region = [i for i, h in enumerate(lay.holes) if h is not None and lay.admit[k] >> i & 1]
        n = counts[k]
        if any(i not in filt._tab for i in region):
            continue
        if n > len(region):
            continue  # the task planner reports over-capacity problems itself
        best = 0
        seen: set[int] = set()
        stack = [0]
        cut = False
        found = False
        while stack:
            mask = stack.pop()
            size = mask.bit_count()
            best = max(best, size)
            if size >= n:
                found = True
                break
            if len(seen) >= max_states:
                cut = True
                break
            cells = bytearray(empty_cells)
            for bit, i in enumerate(region):
                if mask >> bit & 1:
                    cells[i] = k
            frozen = bytes(cells)
            for bit, i in enumerate(region):
                if mask >> bit & 1:
                    continue
                child = mask | (1 << bit)
                if child in seen:
                    continue
                if filt.free(frozen, i, k) != 0:
                    seen.add(child)
                    stack.append(child)
        if not found and not cut:
            return (chr(k), n, len(region), best)
    return None


class FootprintWeightMap(WeightMap):
    """A weight map that also rules out the moves the gripper's footprint forbids.

    The task planner consults a weight map for every pick and place it expands (through
    :meth:`WeightMap.compiled`); this one answers for the recorded failures *and* for the
    footprint, so the task planner plans around tubes that block the gripper (moves a tall
    neighbour away before it picks the short tube between them) instead of proposing moves that
    grasp reasoning would reject one by one. Records, copies and the plain-dict form are those of
    the plain weight map (the footprint is geometry, not a record).

    Args:
        footprints: rack name -> footprint tables.
        records: recorded failures to start from (copied).
    """

    def __init__(self, footprints: Mapping[str, GripperFootprint], records: WeightMap | None = None) -> None:
        super().__init__()
        self.footprints = dict(footprints)
        if records is not None:
            self._pick, self._place, self._pair = dict(records._pick), dict(records._place), dict(records._pair)
        self._filters: dict[int, FootprintFilter] = {}

    def filter_for(self, state) -> FootprintFilter:
        """The footprint filter of ``state``'s layout (cached per layout)."""
        key = id(state.layout)
        f = self._filters.get(key)
        if f is None or f.layout is not state.layout:
            f = FootprintFilter(state.layout, self.footprints)
            self._filters[key] = f
        return f

    def allows(self, state, move) -> bool:
        """False if a record or the footprint forbids ``move`` in ``state``."""
        if not super().allows(state, move):
            return False
        lay = state.layout
        return self.filter_for(state).move_ok(state.cells, lay.index(move.src), lay.index(move.dst))

    def compiled(self, state):
        """The records on ``state``'s layout, with the footprint test added to every pick and place."""
        return _FootprintCompiled(super().compiled(state), self.filter_for(state))

    def copy(self) -> "FootprintWeightMap":
        """An independent copy (same footprints)."""
        return FootprintWeightMap(self.footprints, self)

    def records(self) -> WeightMap:
        """The recorded failures alone, as a plain weight map."""
        out = WeightMap()
        out._pick, out._place, out._pair = dict(self._pick), dict(self._place), dict(self._pair)
        return out


class _FootprintCompiled:
    """The search's view of a :class:`FootprintWeightMap` (same interface as the plain one's)."""

    def __init__(self, base, filt: FootprintFilter) -> None:
        self.base = base
        self.filt = filt
        self.layout = base.layout
        self.empty = False
        # every hole needs the check (the search's guide, too, asks these for misplaced tubes)
        self.pick_mask = self.pick_hole_mask = -1
        self.place_mask = self.place_hole_mask = -1

    def __getattr__(self, name: str):
        # anything else the search may ask of the records is the records' answer
        return getattr(self.base, name)

    def place_pattern_blocked(self, cells: bytes, d: int, tube_type: int) -> bool:
        """True if a place record or the footprint forbids a ``tube_type`` (byte) tube into ``d``
        (``cells`` with the source tube already out)."""
        b = self.base
        if not b.empty and b.place_hole_mask >> d & 1 and b.place_pattern_blocked(cells, d, tube_type):
            return True
        return self.filt.free(cells, d, tube_type) == 0

    def pick_blocked(self, cells: bytes, s: int) -> bool:
        """True if a record or the footprint forbids picking from ``s``."""
        b = self.base
        if not b.empty and b.pick_mask >> s & 1 and b.pick_blocked(cells, s):
            return True
        return not self.filt.pick_ok(cells, s)

    def place_blocked(self, cells: bytes, s: int, d: int) -> bool:
        """True if a record or the footprint forbids the move ``s`` -> ``d``."""
        b = self.base
        if not b.empty and b.place_mask >> d & 1 and b.place_blocked(cells, s, d):
            return True
        return not self.filt.move_ok(cells, s, d)
