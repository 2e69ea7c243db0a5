"""The hill-climbing guide of many child states at once: their bitboards side by side in one int.

A Python big-int operation costs about the same for one 84-bit rack bitboard as for a
hundred of them packed into one int, so the access levels (:func:`.state.access_levels`'
``a0`` and the holes ``a1`` whose filter patterns hold only pickable tubes) of all the
children of a state are computed with one sequence of shifts on the packed occupancies,
and the per-child counts come out of numpy views of the packed results.

Each board takes a slot of ``nbytes`` whole bytes (at least the layout's padded size).
Shifts by at most ``stride + 1`` cannot carry a tube into another slot's holes: every real
hole is more than ``stride`` bits from both ends of its board (the padding ring), and
results are masked with the replicated real holes. The filter is written on occupancy
(a pattern is blocked if one of its holes is occupied), so the zeros shifted in are empty
holes, as holes off the rack are. :class:`tube_planner_daemon.task.search._Expander` uses
this for states with many children and is tested to give the same guides as its one-child
code (``tests/task/test_task_batch.py``).
"""

from __future__ import annotations

from typing import Mapping, NamedTuple, Sequence

import numpy as np

from tube_planner_daemon.task.state import RackLayout

__all__ = ["BoardBatch", "HolePatterns"]

_POP = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)  #: set bits per byte


class HolePatterns(NamedTuple):
    """The filter patterns of every real hole as a matrix (for :meth:`BoardBatch.dig_guides`)."""

    holes: np.ndarray  #: bit index of each real hole, ascending (H)
    matrix: np.ndarray  #: (H, 6 H) float32: 1 where hole j lies in pattern p of hole h (column 6 h + p)
    column_of: Mapping[int, int]  #: bit index -> its position in ``holes``


class BoardBatch:
    """Packed-board arithmetic for one layout (immutable after construction, caches aside)."""

    def __init__(self, layout: RackLayout) -> None:
        self.stride = layout.stride
        self.nbytes = (layout.size + 7) // 8  #: bytes per board slot
        self.width = 8 * self.nbytes  #: bits per board slot
        self.real = layout.real_mask
        self._rep: dict[int, int] = {}  # n -> int with bit 0 of each of n slots set

    def pack(self, boards: Sequence[bytes]) -> int:
        """One int of the boards given as ``nbytes`` little-endian bytes each, board 0 lowest."""
        return int.from_bytes(b"".join(boards), "little")

    def replicate(self, mask: int, n: int) -> int:
        """``mask`` in each of ``n`` slots."""
        rep = self._rep.get(n)
        if rep is None:
            rep = ((1 << (n * self.width)) - 1) // ((1 << self.width) - 1)
            if len(self._rep) > 4096:
                self._rep.clear()
            self._rep[n] = rep
        return mask * rep

    def accessible(self, occ: int, real: int) -> int:
        """Per slot, :func:`.state.accessible_mask` of packed occupancies ``occ`` (``real``: the
        replicated real holes)."""
        s = self.stride
        ou, od, ol, orr = occ << s, occ >> s, occ << 1, occ >> 1
        oul, our, odl, odr = occ << (s + 1), occ << (s - 1), occ >> (s - 1), occ >> (s + 1)
        top = oul | ou | our
        bottom = odl | od | odr
        blocked = (ou | od) & (ol | orr) & (top | ((ol | odl) & (orr | odr))) & (bottom | ((ol | oul) & (orr | our)))
        return real & ~blocked

    def slots(self, x: int, n: int) -> np.ndarray:
        """The ``n`` slots of ``x`` as an ``(n, nbytes)`` uint8 array."""
        return np.frombuffer(x.to_bytes(n * self.nbytes, "little"), dtype=np.uint8).reshape(n, self.nbytes)

    def popcounts(self, x: int, n: int) -> np.ndarray:
        """Set bits per slot of ``x``."""
        return _POP[self.slots(x, n)].sum(axis=1)

    def type_rows(self, gone: Sequence[int], types: Sequence[tuple[int, int]]) -> list[tuple[int, int, np.ndarray]]:
        """The ``types`` argument of :meth:`guides` and :meth:`dig_guides`: per ``(type,
        admitting holes)``, those and per child whether it has misplaced tubes of the type
        (``gone``: per child the type whose last misplaced tube it moved home, or -1)."""
        g = np.asarray(gone, dtype=np.int64)
        return [(t, admit, g != t) for t, admit in types]

    def guides(
        self,
        occs: Sequence[bytes],
        misplaced: Sequence[bytes],
        m1: Sequence[int],
        types: Sequence[tuple[int, int, np.ndarray]],
        buried: int,
        open_holes: list[int] | None = None,
    ) -> list[int]:
        """The default guide of :class:`~tube_planner_daemon.task.search._Expander` per child:
        ``m1`` + misplaced tubes not pickable now + ``buried`` x misplaced tubes whose every
        pattern holds a tube not pickable now + per type with misplaced tubes 0 / 1 / 2 for
        its best empty admitting hole (1 also when none is empty).

        Args:
            occs: per child, its occupancy as ``nbytes`` little-endian bytes.
            misplaced: per child, its misplaced tubes, the same way.
            m1: per child, its misplaced count.
            types: per type with misplaced tubes in the parent, ``(type, admitting real holes,
                bool array: the child has misplaced tubes of the type)``.
            buried: weight of a buried misplaced tube.
            open_holes: if given, each child's holes with an empty filter pattern (``a0``) are
                appended to it.
        """
        n = len(occs)
        real = self.replicate(self.real, n)
        occ = self.pack(occs)
        mis = self.pack(misplaced)
        a0 = self.accessible(occ, real)
        a1 = self.accessible(occ & ~a0, real)
        if open_holes is not None:
            raw, nb = a0.to_bytes(n * self.nbytes, "little"), self.nbytes
            open_holes.extend(int.from_bytes(raw[k * nb : (k + 1) * nb], "little") for k in range(n))
        g = np.asarray(m1, dtype=np.int64) + self.popcounts(mis & ~a0, n) + buried * self.popcounts(mis & ~a1, n)
        empty = real & ~occ
        for _, admit, present in types:
            e = empty & self.replicate(admit, n)
            open_now = self.slots(e & a0, n).any(axis=1)
            open_soon = self.slots(e & a1, n).any(axis=1)
            none_empty = ~self.slots(e, n).any(axis=1)
            term = np.where(open_now, 0, np.where(open_soon | none_empty, 1, 2))
            g += np.where(present, term, 0)
        return g.tolist()

    def hole_patterns(self, pattern_masks: Mapping[int, Sequence[int]]) -> HolePatterns:
        """:class:`HolePatterns` from each real hole's six pattern bitboards."""
        holes = np.array(sorted(pattern_masks), dtype=np.int64)
        column_of = {int(b): j for j, b in enumerate(holes)}
        n_pat = len(next(iter(pattern_masks.values()))) if pattern_masks else 6
        matrix = np.zeros((len(holes), n_pat * len(holes)), dtype=np.float32)
        for h, b in enumerate(holes):
            for p, mask in enumerate(pattern_masks[int(b)]):
                while mask:
                    low = mask & -mask
                    mask ^= low
                    matrix[column_of[low.bit_length() - 1], n_pat * h + p] = 1.0
        holes.flags.writeable = False
        matrix.flags.writeable = False
        return HolePatterns(holes, matrix, column_of)

    def bits(self, x: int, n: int, holes: np.ndarray) -> np.ndarray:
        """``(n, H)`` uint8: per slot of ``x``, its bits at the hole indices ``holes``."""
        return np.unpackbits(self.slots(x, n), axis=1, bitorder="little")[:, holes]

    def dig_guides(
        self,
        occs: Sequence[bytes],
        misplaced: Sequence[bytes],
        m1: Sequence[int],
        types: Sequence[tuple[int, int, np.ndarray]],
        patterns: HolePatterns,
    ) -> list[int]:
        """The digging guide of :class:`~tube_planner_daemon.task.search._Expander` per child:
        ``m1`` + per misplaced tube its cheapest filter pattern (a tube in it costs 1, 3 if
        it is not pickable now) + per type in ``types`` (as for :meth:`guides`, the types
        the child has misplaced tubes of) the same cost of its cheapest empty admitting hole,
        at most 2."""
        n = len(occs)
        real = self.replicate(self.real, n)
        occ = self.pack(occs)
        hard = occ & ~self.accessible(occ, real)
        holes = patterns.holes
        weight = self.bits(occ, n, holes) + 2 * self.bits(hard, n, holes)
        n_pat = patterns.matrix.shape[1] // max(1, len(holes))
        cost = (weight.astype(np.float32) @ patterns.matrix).reshape(n, len(holes), n_pat).min(axis=2)
        g = np.asarray(m1, dtype=np.int64) + (cost * self.bits(self.pack(misplaced), n, holes)).sum(axis=1).astype(np.int64)
        empty = real & ~occ
        for _, admit, present in types:
            e = self.bits(empty & self.replicate(admit, n), n, holes).astype(bool)
            best = np.minimum(np.where(e, cost, 2.0).min(axis=1), 2.0).astype(np.int64)
            g += np.where(present, best, 0)
        return g.tolist()
