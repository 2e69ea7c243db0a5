"""Grasp filters on the task planner's padded cells: which neighbours block which grasps.

A *grasp filter* answers, for a tube of type ``k`` at padded index ``i``: which of its grasps
(a bit mask) no neighbouring tube blocks, and whether a move ``s -> d`` keeps a grasp that works
at both ends (a common *ring*: the tube may turn about its axis between pick and place). The
focused task search (:mod:`.focused`) plans against any grasp filter. Two exist:

- :class:`SimpleFilter` -- the seed's six simple filters (``spec/problem-format.md``, Text S3)
  as six "grasps", one per neighbour pattern, all in one ring: a pick needs one pattern empty,
  a place one pattern empty with the picked tube already out. Exactly :func:`.state.is_legal`.
- :class:`tube_planner_daemon.footprint.FootprintFilter` -- the gripper's real footprint,
  tabulated in pybullet (neighbours up to three holes away, tube heights, grasp rings).

Both fill the same tables; :class:`GraspFilter` holds the queries. Pure: no ROS, no pybullet.
"""

from __future__ import annotations

from typing import Mapping

from tube_planner_daemon.task.frozen import frozen_mask
from tube_planner_daemon.task.state import (PATTERNS, RackLayout, _TYPE_BYTES, _bits, accessible_mask,
                                           occupancy_and_right, pattern_masks)

__all__ = ["GraspFilter", "SimpleFilter", "frozen_tubes"]

_EMPTY = ord(".")
_OCC_MEMO = 8192  #: states whose occupancy bitboard SimpleFilter keeps (cleared when full)


class GraspFilter:
    """Queries over per-hole grasp tables (filled by the subclasses).

    Attributes (per padded index ``i`` of a hole the filter covers):
        _near: the neighbours whose tubes can block grasps at ``i``.
        _tab: type byte -> (grasps valid with no neighbour, per ring the grasps of that ring).
        _nbk: type byte of the grasped tube -> [(neighbour index, {neighbour type byte: grasps it blocks})].
    """

    #: what the filter is, in messages ("no sequence of the focused moves <description> allow ...")
    description = "the grasp filter"

    def __init__(self, layout: RackLayout) -> None:
        self.layout = layout
        self._near: dict[int, tuple[int, ...]] = {}
        self._tab: dict[int, dict[int, tuple[int, tuple[int, ...]]]] = {}
        self._nbk: dict[int, dict[int, tuple[tuple[int, dict[int, int]], ...]]] = {}
        self._last_pick: tuple[int, bytes, int, int] = (-1, b"", 0, 0)  # the search asks for one pick, many places
        self._dcells: bytes = b""
        self._dcache: dict[tuple[int, int], tuple[int, int]] = {}

    def free(self, cells: bytes, i: int, k: int, skip: int = -1) -> int:
        """Unblocked grasps (mask) of a type-byte ``k`` tube at padded index ``i`` in ``cells``
        (the cell ``i`` itself, and ``skip``, count as empty); -1 when the hole is not filtered or
        ``k`` unknown."""
        tab = self._tab.get(i)
        if tab is None or k not in tab:
            return -1
        mask = 0
        for j, per in self._nbk[i].get(k, ()):
            b = cells[j]
            if b != _EMPTY and j != skip:
                mask |= per.get(b, 0)
        return tab[k][0] & ~mask

    def _place_free(self, cells: bytes, d: int, k: int, s: int) -> int:
        """``free(cells, d, k, skip=s)``, from a per-state cache of the unskipped value and of the
        neighbours that blocked anything (the search asks for every pick and place of one state)."""
        if cells is not self._dcells:
            self._dcells = cells
            self._dcache = {}
        hit = self._dcache.get((d, k))
        if hit is None:
            tab = self._tab.get(d)
            if tab is None or k not in tab:
                hit = (-1, 0)
            else:
                mask = 0
                who = 0
                for j, per in self._nbk[d].get(k, ()):
                    b = cells[j]
                    if b != _EMPTY:
                        m = per.get(b, 0)
                        if m:
                            mask |= m
                            who |= 1 << j
                hit = (tab[k][0] & ~mask, who)
            self._dcache[(d, k)] = hit
        full, who = hit
        if full < 0 or not who >> s & 1:
            return full
        return self.free(cells, d, k, skip=s)

    def rings(self, i: int, k: int, free: int) -> int:
        """Bit mask of the rings with at least one grasp in ``free``."""
        out = 0
        for r, rm in enumerate(self._tab[i][k][1]):
            if free & rm:
                out |= 1 << r
        return out

    def neighbours(self, i: int) -> tuple[int, ...]:
        """Padded indices of the holes whose tubes can block grasps at ``i`` (and vice versa)."""
        return self._near.get(i, ())

    def pick_ok(self, cells: bytes, s: int) -> bool:
        """True unless every grasp of the tube at ``s`` is blocked by its neighbours."""
        return self.free(cells, s, cells[s]) != 0

    def move_ok(self, cells: bytes, s: int, d: int) -> bool:
        """True unless no ring has an unblocked grasp both at ``s`` (before) and at ``d`` (after)."""
        k = cells[s]
        last = self._last_pick
        if last[0] == s and last[1] is cells:
            fs, rs = last[2], last[3]
        else:
            fs = self.free(cells, s, k)
            rs = self.rings(s, k, fs) if fs > 0 else 0
            self._last_pick = (s, cells, fs, rs)
        if fs == 0:
            return False
        fd = self._place_free(cells, d, k, s)
        if fd == 0:
            return False
        if fs < 0 or fd < 0:
            return True
        return bool(rs & self.rings(d, k, fd))

    def free_after(self, cells: bytes, i: int, s: int, d: int) -> int:
        """:meth:`free` of the tube at ``i`` (not ``s``) once the tube at ``s`` has moved to ``d``."""
        c = bytearray(cells)
        c[s], c[d] = _EMPTY, c[s]
        return self.free(bytes(c), i, cells[i])

    def place_mask(self, cells: bytes, s: int) -> int:
        """Bitboard of the empty holes ``d`` with :meth:`move_ok` ``(cells, s, d)``."""
        out = 0
        for d, b in enumerate(cells):
            if b == _EMPTY and d != s and self.layout.holes[d] is not None and self.move_ok(cells, s, d):
                out |= 1 << d
        return out

    def frozen(self, cells: bytes) -> list[int]:
        """:func:`frozen_tubes` of ``cells``, peeled with the grasp tables."""
        work = bytearray(cells)
        live = [i for i, b in enumerate(cells) if b != _EMPTY and self.free(cells, i, b) == 0]
        if not live:
            return []
        for i, b in enumerate(cells):
            if b != _EMPTY and i not in live:
                work[i] = _EMPTY
        # the tubes that start free were taken out above; iterate for the rest
        changed = True
        while changed and live:
            changed = False
            frozen = bytes(work)
            keep = []
            for i in live:
                if self.free(frozen, i, work[i]) != 0:
                    work[i] = _EMPTY
                    changed = True
                else:
                    keep.append(i)
            live = keep
        return live

    def blocking(self, i: int, k: int) -> tuple[tuple[int, Mapping[int, int]], ...]:
        """The neighbours that can block grasps of a type-byte ``k`` tube at ``i``: (padded index,
        {neighbour type byte: grasps it blocks})."""
        return self._nbk.get(i, {}).get(k, ())

    def blockers(self, cells: bytes, s: int) -> list[int]:
        """Neighbours of ``s`` that block grasps of its tube, best to move first: those whose removal
        alone frees a grasp, then by the number of grasps each blocks."""
        return self.place_blockers(cells, s, cells[s])

    def place_blockers(self, cells: bytes, s: int, k: int) -> list[int]:
        """Neighbours of ``s`` that block grasps of a type-byte ``k`` tube there, ordered as
        :meth:`blockers`."""
        tab = self._tab.get(s)
        if tab is None or k not in tab:
            return []
        valid = tab[k][0]
        scored = []
        for j, per in self._nbk[s].get(k, ()):
            b = cells[j]
            if b == _EMPTY:
                continue
            own = per.get(b, 0) & valid
            if not own:
                continue
            frees = self.free(cells, s, k, skip=j) != 0
            scored.append((not frees, -bin(own).count("1"), j))
        return [j for _, _, j in sorted(scored)]


class SimpleFilter(GraspFilter):
    """The six simple filters as a grasp filter: grasp ``p`` (bit ``p``) of a hole is blocked by
    any tube in a hole of pattern ``p`` (:data:`.state.PATTERNS`, in that order); one ring holds
    all six, so a move needs an open pattern at the pick and one at the place, as the spec says.
    Holes outside a rack are never occupied, so they count as empty.

    Args:
        layout: the task state's layout (every rack is filtered).
    """

    description = "the simple filters"

    def __init__(self, layout: RackLayout) -> None:
        super().__init__(layout)
        self._pmasks: dict[int, tuple[int, ...]] = {}
        index = {h: i for i, h in enumerate(layout.holes) if h is not None}
        every = (1 << len(PATTERNS)) - 1
        tab = {k: (every, (every,)) for k in _TYPE_BYTES}
        for i, h in enumerate(layout.holes):
            if h is None:
                continue
            blocks: dict[int, int] = {}
            for p, offsets in enumerate(PATTERNS.values()):
                for dr, dc in offsets:
                    j = index.get(type(h)(h.rack, h.row + dr, h.col + dc))
                    if j is not None:
                        blocks[j] = blocks.get(j, 0) | 1 << p
            per = tuple((j, dict.fromkeys(_TYPE_BYTES, m)) for j, m in sorted(blocks.items()))
            self._near[i] = tuple(j for j, _ in per)
            self._nbk[i] = dict.fromkeys(_TYPE_BYTES, per)
            self._tab[i] = tab
            self._pmasks[i] = pattern_masks(layout, i)
        self._occ_memo: dict[bytes, int] = {}

    # the queries the search makes most, on occupancy bitboards (the same answers as the tables)
    def _occ(self, cells: bytes) -> int:
        occ = self._occ_memo.get(cells)
        if occ is None:
            if len(self._occ_memo) > _OCC_MEMO:
                self._occ_memo.clear()
            occ = self._occ_memo[cells] = occupancy_and_right(self.layout, cells)[0]
        return occ

    def free(self, cells: bytes, i: int, k: int, skip: int = -1) -> int:
        pm = self._pmasks.get(i)
        if pm is None or k not in _TYPE_BYTES:
            return -1
        occ = self._occ(cells)
        if skip >= 0:
            occ &= ~(1 << skip)
        return _open_patterns(pm, occ)

    def _place_free(self, cells: bytes, d: int, k: int, s: int) -> int:
        return self.free(cells, d, k, skip=s)

    def move_ok(self, cells: bytes, s: int, d: int) -> bool:
        # one ring: a free pattern at the pick and one at the place
        k = cells[s]
        return self.free(cells, s, k) != 0 and self.free(cells, d, k, skip=s) != 0

    def free_after(self, cells: bytes, i: int, s: int, d: int) -> int:
        pm = self._pmasks.get(i)
        if pm is None or cells[i] not in _TYPE_BYTES:
            return -1
        return _open_patterns(pm, (self._occ(cells) & ~(1 << s)) | 1 << d)

    def place_mask(self, cells: bytes, s: int) -> int:
        if self.free(cells, s, cells[s]) == 0:
            return 0
        occ = self._occ(cells) & ~(1 << s)
        return accessible_mask(self.layout, occ) & ~occ & ~(1 << s)

    def frozen(self, cells: bytes) -> list[int]:
        return list(_bits(frozen_mask(self.layout, self._occ(cells))))


def _open_patterns(pmasks: tuple[int, ...], occ: int) -> int:
    """Bit ``p`` set for each pattern ``p`` (bitboard ``pmasks[p]``) that no tube of ``occ`` is in."""
    out = 0
    for p, m in enumerate(pmasks):
        if not occ & m:
            out |= 1 << p
    return out


def frozen_tubes(filt: GraspFilter, cells: bytes) -> list[int]:
    """Tubes that can never be picked: each has every grasp blocked by the others of the set.

    Starting from every tube, a tube that has a free grasp when only the remaining tubes stand
    is taken out (optimistically: it may leave); what is left when none can be taken out is
    frozen -- whatever the other tubes do, no tube of the set is ever picked first. Holes
    the filter does not cover are not examined. :meth:`GraspFilter.frozen` peels with the
    grasp tables; :class:`SimpleFilter` peels occupancy bitboards (``frozen.frozen_mask``).

    Args:
        filt: the grasp filter of the layout.
        cells: the state's padded cells.

    Returns:
        Padded indices of the frozen tubes (empty if none).
    """
    return filt.frozen(cells)
