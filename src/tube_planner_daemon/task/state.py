"""Rack states, moves and the six simple filters (``spec/problem-format.md``), ROS-free.

Representation: every rack of a problem is laid out on one padded grid. Each rack gets a
border of one always-empty padding hole on every side, all racks share one row stride
``S = max(cols) + 2`` and are stacked one below the other, so a hole's neighbour
``(dr, dc)`` is the cell ``i + dr * S + dc`` for every rack alike, and holes outside a rack
(padding) count as empty exactly as the spec wants. A state is an immutable ``bytes`` over
that padded grid (``.`` empty or padding, ``1``-``9`` a tube); its occupancy is an int
bitboard, and the filters of all holes are evaluated at once with a few shifts and ANDs
(:func:`accessible_mask`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator, Mapping

from tube_common.errors import ProblemFormatError, StateError
from tube_common.plan import HoleRef
from tube_common.problem import ANY, EMPTY, TYPE_CHARS, Problem, RackProblem

__all__ = [
    "PATTERNS",
    "RackLayout",
    "TaskMove",
    "TaskState",
    "access_levels",
    "accessible_mask",
    "is_legal",
    "occupancy_and_right",
    "open_patterns",
    "pattern_masks",
    "replay_cells",
]

#: The six neighbour patterns of the simple filters, as (row offset, column offset) of the
#: holes that must be empty. A tube can be picked from / placed into a hole if at least one
#: pattern is entirely empty (holes outside the rack count as empty).
PATTERNS: Mapping[str, tuple[tuple[int, int], ...]] = {
    "vertical": ((-1, 0), (1, 0)),
    "horizontal": ((0, -1), (0, 1)),
    "upper-left L": ((-1, -1), (-1, 0), (-1, 1), (0, -1), (1, -1)),
    "upper-right L": ((-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1)),
    "lower-left L": ((-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)),
    "lower-right L": ((-1, 1), (0, 1), (1, -1), (1, 0), (1, 1)),
}

_EMPTY_B = ord(EMPTY)
_TYPE_BYTES = frozenset(TYPE_CHARS.encode())


@dataclass(frozen=True)
class RackLayout:
    """Geometry and goal of all racks of one problem, on the padded grid.

    Build with :meth:`from_problem`. Equality compares the rack names, shapes and goals only.

    Attributes:
        names: rack names in problem order.
        shapes: (rows, cols) of each rack.
        goals: goal rows of each rack (characters ``.1-9*``).
    """

    names: tuple[str, ...]
    shapes: tuple[tuple[int, int], ...]
    goals: tuple[tuple[str, ...], ...]
    stride: int = field(init=False, compare=False, repr=False)
    size: int = field(init=False, compare=False, repr=False)
    bases: tuple[int, ...] = field(init=False, compare=False, repr=False)
    real_mask: int = field(init=False, compare=False, repr=False)
    admit: Mapping[int, int] = field(init=False, compare=False, repr=False)
    holes: tuple[HoleRef | None, ...] = field(init=False, compare=False, repr=False)
    rack_of: tuple[int, ...] = field(init=False, compare=False, repr=False)
    #: per real hole, the positions in its :meth:`neighbourhood` string that lie off the rack
    _off_rack: Mapping[int, tuple[int, ...]] = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.names:
            raise ProblemFormatError("no racks")
        stride = max(cols for _, cols in self.shapes) + 2
        bases, holes, rack_of = [], [], []
        base = 0
        for k, (rows, cols) in enumerate(self.shapes):
            bases.append(base)
            for pr in range(rows + 2):
                for pc in range(stride):
                    real = 1 <= pr <= rows and 1 <= pc <= cols
                    holes.append(HoleRef(self.names[k], pr - 1, pc - 1) if real else None)
                    rack_of.append(k if real else -1)
            base += (rows + 2) * stride
        real_mask = 0
        admit = {b: 0 for b in _TYPE_BYTES}
        for i, hole in enumerate(holes):
            if hole is None:
                continue
            real_mask |= 1 << i
            g = self.goals[rack_of[i]][hole.row][hole.col]
            for b in _TYPE_BYTES:
                if g == ANY or ord(g) == b:
                    admit[b] |= 1 << i
        set_ = object.__setattr__
        set_(self, "stride", stride)
        set_(self, "size", base)
        set_(self, "bases", tuple(bases))
        set_(self, "real_mask", real_mask)
        set_(self, "admit", admit)
        set_(self, "holes", tuple(holes))
        set_(self, "rack_of", tuple(rack_of))
        off_rack = {}
        for i, hole in enumerate(holes):
            if hole is not None:
                off_rack[i] = tuple(4 * (dr + 1) + dc + 1 for dr in (-1, 0, 1) for dc in (-1, 0, 1)
                                    if holes[i + dr * stride + dc] is None)
        set_(self, "_off_rack", off_rack)

    @classmethod
    def from_problem(cls, problem: Problem | tuple[RackProblem, ...]) -> RackLayout:
        """Layout of a problem's racks; a rack without a goal raises ProblemFormatError."""
        racks = problem.racks if isinstance(problem, Problem) else tuple(problem)
        for rack in racks:
            if rack.goal is None:
                raise ProblemFormatError(f"rack {rack.name!r}: missing 'goal'")
        return cls(
            names=tuple(r.name for r in racks),
            shapes=tuple((r.rows, r.cols) for r in racks),
            goals=tuple(tuple(r.goal) for r in racks),  # type: ignore[arg-type]
        )

    def index(self, hole: HoleRef) -> int:
        """Padded-grid index of a hole; an unknown rack or a hole off the grid raises StateError."""
        try:
            k = self.names.index(hole.rack)
        except ValueError:
            raise StateError(f"no rack {hole.rack!r}; racks: {', '.join(self.names)}") from None
        rows, cols = self.shapes[k]
        if not (0 <= hole.row < rows and 0 <= hole.col < cols):
            raise StateError(f"hole {hole} is outside the {rows}x{cols} rack {hole.rack!r}")
        return self.bases[k] + (hole.row + 1) * self.stride + hole.col + 1

    def goal_at(self, i: int) -> str:
        """Goal character of the hole with padded index ``i``."""
        hole = self.holes[i]
        assert hole is not None
        return self.goals[self.rack_of[i]][hole.row][hole.col]

    def admits(self, i: int, tube_type: str) -> bool:
        """True if the goal of hole ``i`` admits a tube of ``tube_type`` (``1``-``9``)."""
        return bool(self.admit[ord(tube_type)] >> i & 1)

    def neighbourhood(self, cells: bytes, i: int) -> str:
        """The 3x3 pattern around hole ``i``: three rows of three, ``/``-separated, ``#`` off the rack."""
        off = self._off_rack.get(i)
        if off is not None:
            # a real hole: its three rows are slices of the padded cells (the weight map asks often)
            s = self.stride
            key = cells[i - s - 1 : i - s + 2] + b"/" + cells[i - 1 : i + 2] + b"/" + cells[i + s - 1 : i + s + 2]
            if off:
                b = bytearray(key)
                for p in off:
                    b[p] = 35  # '#'
                key = bytes(b)
            return key.decode("ascii")
        out = []
        for dr in (-1, 0, 1):
            row = []
            for dc in (-1, 0, 1):
                j = i + dr * self.stride + dc
                row.append(chr(cells[j]) if self.holes[j] is not None else "#")
            out.append("".join(row))
        return "/".join(out)


def pattern_masks(layout: RackLayout, i: int) -> tuple[int, ...]:
    """Per simple-filter pattern (in :data:`PATTERNS` order), the bitboard of its holes around
    padded index ``i`` (holes off the rack left out: they count as empty)."""
    out = []
    for offsets in PATTERNS.values():
        mask = 0
        for dr, dc in offsets:
            j = i + dr * layout.stride + dc
            if layout.holes[j] is not None:
                mask |= 1 << j
        out.append(mask)
    return tuple(out)


def occupancy_and_right(layout: RackLayout, cells: bytes) -> tuple[int, int]:
    """(bitboard of occupied holes, bitboard of the tubes standing where their goal admits them)."""
    admit = layout.admit
    occ = right = 0
    for i, b in enumerate(cells):
        if b != _EMPTY_B:
            bit = 1 << i
            occ |= bit
            if admit[b] & bit:
                right |= bit
    return occ, right


def accessible_mask(layout: RackLayout, occ: int) -> int:
    """Bitboard of the holes where at least one of the six filter patterns is entirely empty.

    Args:
        layout: the racks.
        occ: occupancy bitboard (bit ``i`` set if padded cell ``i`` holds a tube).

    Returns:
        Bitboard over real holes (occupied or not) that pass the simple filter.
    """
    s = layout.stride
    empty = ~occ & ((1 << (layout.size + 2 * s + 2)) - 1)
    # bit i of n_x is set iff the neighbour of i in direction x is empty
    u = empty << s
    d = empty >> s
    left = empty << 1
    right = empty >> 1
    ul = empty << (s + 1)
    ur = empty << (s - 1)
    dl = empty >> (s - 1)
    dr = empty >> (s + 1)
    top = ul & u & ur
    bottom = dl & d & dr
    acc = (u & d) | (left & right) | (top & ((left & dl) | (right & dr))) | (bottom & ((left & ul) | (right & ur)))
    return acc & layout.real_mask


def access_levels(layout: RackLayout, occ: int) -> tuple[int, int]:
    """Bitboards ``(a0, a1)``: holes where some filter pattern has no occupied hole (``a0``, the
    same as :func:`accessible_mask`) and where some pattern has at most one (``a1``).

    ``a1`` minus ``a0`` are the holes that one move of one blocking tube could open up.
    """
    s = layout.stride
    full = (1 << (layout.size + 2 * s + 2)) - 1
    occ &= full
    empty = ~occ & full
    # o_x: the neighbour in direction x is occupied; e_x: it is empty
    ou, od, ol, orr = occ << s, occ >> s, occ << 1, occ >> 1
    oul, our, odl, odr = occ << (s + 1), occ << (s - 1), occ >> (s - 1), occ >> (s + 1)
    u, d, left, right = empty << s, empty >> s, empty << 1, empty >> 1
    ul, ur, dl, dr = empty << (s + 1), empty << (s - 1), empty >> (s - 1), empty >> (s + 1)
    top = ul & u & ur
    bottom = dl & d & dr
    a0 = (u & d) | (left & right) | (top & ((left & dl) | (right & dr))) | (bottom & ((left & ul) | (right & ur)))
    # "at least two occupied" per L pattern, from a running one/two count
    a1 = ~(ou & od) | ~(ol & orr)
    for cells in (
        (oul, ou, our, ol, odl),
        (oul, ou, our, orr, odr),
        (oul, ol, odl, od, odr),
        (our, orr, odl, od, odr),
    ):
        one = two = 0
        for o in cells:
            two |= one & o
            one |= o
        a1 |= ~two
    real = layout.real_mask
    return a0 & real, (a1 | a0) & real


def open_patterns(layout: RackLayout, cells: bytes, i: int) -> tuple[str, ...]:
    """Names of the filter patterns that are entirely empty around hole ``i`` (for explanations)."""
    s = layout.stride
    out = []
    for name, offsets in PATTERNS.items():
        if all(cells[i + dr * s + dc] == _EMPTY_B for dr, dc in offsets):
            out.append(name)
    return tuple(out)


@dataclass(frozen=True)
class TaskMove:
    """Move one tube of ``tube_type`` from hole ``src`` to hole ``dst``."""

    tube_type: str
    src: HoleRef
    dst: HoleRef

    def to_dict(self) -> dict[str, Any]:
        """The plan format's move: ``{"type", "from": {rack, row, col}, "to": {...}}``."""
        return {
            "type": self.tube_type,
            "from": {"rack": self.src.rack, "row": self.src.row, "col": self.src.col},
            "to": {"rack": self.dst.rack, "row": self.dst.row, "col": self.dst.col},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TaskMove:
        """Inverse of :meth:`to_dict`; a malformed dict raises StateError."""
        try:
            return cls(
                tube_type=str(d["type"]),
                src=HoleRef(str(d["from"]["rack"]), int(d["from"]["row"]), int(d["from"]["col"])),
                dst=HoleRef(str(d["to"]["rack"]), int(d["to"]["row"]), int(d["to"]["col"])),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"malformed task move {d!r}: {exc}") from None

    def __str__(self) -> str:
        return f"{self.tube_type}: {self.src} -> {self.dst}"


@dataclass(frozen=True)
class TaskState:
    """What every hole of every rack holds; an immutable, hashable value.

    Attributes:
        layout: the racks and their goals.
        cells: one byte per padded cell: ``.`` empty (or padding), ``1``-``9`` a tube.
    """

    layout: RackLayout
    cells: bytes

    @classmethod
    def from_problem(cls, problem: Problem | tuple[RackProblem, ...]) -> TaskState:
        """The state of a parsed problem; ``?`` holes or a missing goal raise ProblemFormatError."""
        racks = problem.racks if isinstance(problem, Problem) else tuple(problem)
        layout = RackLayout.from_problem(racks)
        cells = bytearray(EMPTY.encode() * layout.size)
        for rack in racks:
            for r, row in enumerate(rack.state):
                for c, ch in enumerate(row):
                    if ch not in EMPTY + TYPE_CHARS:
                        raise ProblemFormatError(
                            f"rack {rack.name!r} state row {r} col {c}: {ch!r} is not a known hole; "
                            "only . and 1-9 can be planned"
                        )
                    cells[layout.index(HoleRef(rack.name, r, c))] = ord(ch)
        return cls(layout, bytes(cells))

    @property
    def occupancy(self) -> int:
        """Bitboard of occupied cells."""
        occ = 0
        for i, b in enumerate(self.cells):
            if b != _EMPTY_B:
                occ |= 1 << i
        return occ

    def tube_at(self, hole: HoleRef) -> str | None:
        """The tube type character in ``hole``, or None if it is empty."""
        b = self.cells[self.layout.index(hole)]
        return None if b == _EMPTY_B else chr(b)

    def tubes(self) -> Iterator[tuple[HoleRef, str]]:
        """Every (hole, tube type) of the state, rack by rack, row by row."""
        for i, b in enumerate(self.cells):
            if b != _EMPTY_B:
                hole = self.layout.holes[i]
                assert hole is not None
                yield hole, chr(b)

    def misplaced(self) -> int:
        """Number of tubes standing where their goal does not admit them (the A* heuristic)."""
        admit = self.layout.admit
        return sum(1 for i, b in enumerate(self.cells) if b != _EMPTY_B and not admit[b] >> i & 1)

    def is_solved(self) -> bool:
        """True if every tube stands in a hole whose goal admits its type."""
        return self.misplaced() == 0

    def apply(self, move: TaskMove) -> TaskState:
        """The state after ``move``; raises StateError if ``src`` does not hold it or ``dst`` is taken.

        The simple filters are not checked here (see :func:`is_legal`).
        """
        s, d = self.layout.index(move.src), self.layout.index(move.dst)
        if self.cells[s] != ord(move.tube_type):
            have = chr(self.cells[s])
            raise StateError(f"move {move}: hole {move.src} holds {have!r}, not {move.tube_type!r}")
        if s == d or self.cells[d] != _EMPTY_B:
            raise StateError(f"move {move}: hole {move.dst} is not empty")
        cells = bytearray(self.cells)
        cells[s], cells[d] = _EMPTY_B, cells[s]
        return TaskState(self.layout, bytes(cells))

    def legal_moves(self) -> tuple[TaskMove, ...]:
        """Every move that passes the pick and place filters, in hole order."""
        lay = self.layout
        occ = self.occupancy
        pickable = accessible_mask(lay, occ) & occ
        out = []
        for s in _bits(pickable):
            occ_s = occ & ~(1 << s)
            dsts = accessible_mask(lay, occ_s) & ~occ_s & ~(1 << s)
            for d in _bits(dsts):
                out.append(TaskMove(chr(self.cells[s]), lay.holes[s], lay.holes[d]))  # type: ignore[arg-type]
        return tuple(out)

    def to_rows(self) -> dict[str, tuple[str, ...]]:
        """``{rack name: rows}`` in the problem format's characters."""
        lay = self.layout
        out = {}
        for k, name in enumerate(lay.names):
            rows, cols = lay.shapes[k]
            base = lay.bases[k]
            out[name] = tuple(
                self.cells[base + (r + 1) * lay.stride + 1 : base + (r + 1) * lay.stride + 1 + cols].decode()
                for r in range(rows)
            )
        return out

    def to_problem(self, tube_types: Mapping[str, str] | None = None, rack_types: Mapping[str, str] | None = None) -> Problem:
        """This state with its goals as a :class:`Problem` (e.g. to re-plan later or write to a file)."""
        rows = self.to_rows()
        rack_types = rack_types or {}
        racks = tuple(
            RackProblem(name=n, rack_type=rack_types.get(n), state=rows[n], goal=self.layout.goals[k])
            for k, n in enumerate(self.layout.names)
        )
        return Problem(racks=racks, tube_types=dict(tube_types or {}))

    def __str__(self) -> str:
        return "; ".join(f"{n}: {'/'.join(rows)}" for n, rows in self.to_rows().items())


def replay_cells(start: TaskState, pairs: Iterable[tuple[int, int]]) -> list[bytes]:
    """The cells of every state along a plan of padded ``(source, destination)`` pairs, ``start``
    first (one more entry than moves); the moves are not checked."""
    out = [start.cells]
    c = bytearray(start.cells)
    for s, d in pairs:
        c[d], c[s] = c[s], _EMPTY_B
        out.append(bytes(c))
    return out


def _bits(x: int) -> Iterator[int]:
    while x:
        low = x & -x
        yield low.bit_length() - 1
        x ^= low


def is_legal(state: TaskState, move: TaskMove) -> bool:
    """True if ``move`` passes the simple filters in ``state``.

    The source must hold a tube of the move's type and pass one pick pattern; the destination
    must be empty and pass one place pattern with the picked tube already out. A move naming
    an unknown rack or a hole off the grid raises StateError (misuse).
    """
    lay = state.layout
    s, d = lay.index(move.src), lay.index(move.dst)
    if s == d or state.cells[s] != ord(move.tube_type) or state.cells[d] != _EMPTY_B:
        return False
    occ = state.occupancy
    if not accessible_mask(lay, occ) >> s & 1:
        return False
    return bool(accessible_mask(lay, occ & ~(1 << s)) >> d & 1)
