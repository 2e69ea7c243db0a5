"""The weight map (seed Text S4): records of failed moves that later searches avoid.

When grasp reasoning or motion planning fails for a move the task planner proposed, the
combined planner records the failure here and re-plans from the present state. Each record
is keyed by the hole (or the pair of holes) and the local 3x3 neighbourhood pattern around
it, so a failure recorded in one state also applies to every other state with the same
local pattern at that hole: the geometry that made the grasp or the motion fail is the same.

Keys (patterns are 3 rows of 3 characters joined by ``/``; ``#`` is off the rack):

- pick failure: (source hole, pattern around the source in the state before the move);
  the centre character is the tube's type.
- place failure: (destination hole, pattern around the destination with the picked tube
  already out, tube type or None for any type).
- pair failure: (source hole, source pattern, destination hole, destination pattern).
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from tube_common.errors import StateError
from tube_common.plan import HoleRef
from tube_common.problem import TYPE_CHARS
from tube_planner_daemon.task.state import TaskMove, TaskState

__all__ = ["WeightMap"]

_PATTERN_CHARS = frozenset(".#/" + TYPE_CHARS)
PickKey = tuple[HoleRef, str]
PlaceKey = tuple[HoleRef, str, "str | None"]
PairKey = tuple[HoleRef, str, HoleRef, str]


def _without(state: TaskState, hole: HoleRef) -> bytes:
    cells = bytearray(state.cells)
    cells[state.layout.index(hole)] = ord(".")
    return bytes(cells)


class WeightMap:
    """Records of failed picks, places and pick-place pairs, each with a failure count.

    Not thread-safe; copy it (:meth:`copy`) to hand it to another search.
    """

    def __init__(self) -> None:
        self._pick: dict[PickKey, int] = {}
        self._place: dict[PlaceKey, int] = {}
        self._pair: dict[PairKey, int] = {}

    # ----- recording -------------------------------------------------------------------------
    def record_pick_failure(self, state: TaskState, hole: HoleRef) -> None:
        """Record that the tube in ``hole`` could not be picked in ``state``.

        Raises:
            StateError: ``hole`` is empty or not a hole of the state's racks.
        """
        if state.tube_at(hole) is None:
            raise StateError(f"weight map: cannot record a pick failure at empty hole {hole}")
        key = (hole, state.layout.neighbourhood(state.cells, state.layout.index(hole)))
        self._pick[key] = self._pick.get(key, 0) + 1

    def record_place_failure(
        self, state: TaskState, hole: HoleRef, *, src: HoleRef | None = None, tube_type: str | None = None
    ) -> None:
        """Record that a tube could not be placed into ``hole``.

        Args:
            state: the state before the move.
            hole: the destination hole (empty in ``state``).
            src: where the tube came from; it is taken out before the pattern is read, and
                its type keys the record (unless ``tube_type`` is given).
            tube_type: the tube's type; None (and no ``src``) means the failure applies to
                every type.

        Raises:
            StateError: ``hole`` is not empty, or ``src`` is empty.
        """
        if state.tube_at(hole) is not None:
            raise StateError(f"weight map: cannot record a place failure at occupied hole {hole}")
        cells = state.cells
        if src is not None:
            src_type = state.tube_at(src)
            if src_type is None:
                raise StateError(f"weight map: source hole {src} of the failed place is empty")
            tube_type = tube_type or src_type
            cells = _without(state, src)
        key = (hole, state.layout.neighbourhood(cells, state.layout.index(hole)), tube_type)
        self._place[key] = self._place.get(key, 0) + 1

    def record_pair_failure(self, state: TaskState, src: HoleRef, dst: HoleRef) -> None:
        """Record that moving the tube from ``src`` to ``dst`` failed in ``state`` (before the move).

        Raises:
            StateError: ``src`` is empty or ``dst`` is occupied.
        """
        if state.tube_at(src) is None or state.tube_at(dst) is not None:
            raise StateError(f"weight map: pair {src} -> {dst} needs a tube at {src} and an empty {dst}")
        lay = state.layout
        key = (
            src,
            lay.neighbourhood(state.cells, lay.index(src)),
            dst,
            lay.neighbourhood(_without(state, src), lay.index(dst)),
        )
        self._pair[key] = self._pair.get(key, 0) + 1

    def record_move_failure(self, state: TaskState, move: TaskMove, stage: str) -> None:
        """Record a failed ``move`` by stage: ``pick``, ``place`` or ``pair``.

        Raises:
            StateError: an unknown stage, or a move that does not fit ``state``.
        """
        if stage == "pick":
            self.record_pick_failure(state, move.src)
        elif stage == "place":
            self.record_place_failure(state, move.dst, src=move.src)
        elif stage == "pair":
            self.record_pair_failure(state, move.src, move.dst)
        else:
            raise StateError(f"weight map: unknown failure stage {stage!r}; expected pick, place or pair")

    # ----- queries -----------------------------------------------------------------------------
    def allows(self, state: TaskState, move: TaskMove) -> bool:
        """False if a record forbids ``move`` in ``state`` (the filters are not checked here)."""
        lay = state.layout
        s, d = lay.index(move.src), lay.index(move.dst)
        if self._pick and (move.src, lay.neighbourhood(state.cells, s)) in self._pick:
            return False
        if not (self._place or self._pair):
            return True
        cells = bytearray(state.cells)
        cells[s] = ord(".")
        after = bytes(cells)
        dst_pattern = lay.neighbourhood(after, d)
        if (move.dst, dst_pattern, move.tube_type) in self._place or (move.dst, dst_pattern, None) in self._place:
            return False
        if self._pair:
            return (move.src, lay.neighbourhood(state.cells, s), move.dst, dst_pattern) not in self._pair
        return True

    def compiled(self, state: TaskState) -> _Compiled:
        """Records converted to padded indices of ``state``'s layout, for the search's inner loop."""
        return _Compiled(self, state)

    def __len__(self) -> int:
        return len(self._pick) + len(self._place) + len(self._pair)

    def __bool__(self) -> bool:
        return len(self) > 0

    def copy(self) -> WeightMap:
        """An independent copy."""
        out = WeightMap()
        out._pick, out._place, out._pair = dict(self._pick), dict(self._place), dict(self._pair)
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WeightMap):
            return NotImplemented
        return (self._pick, self._place, self._pair) == (other._pick, other._place, other._pair)

    __hash__ = None  # type: ignore[assignment]  # mutable

    def __repr__(self) -> str:
        return f"WeightMap(pick={len(self._pick)}, place={len(self._place)}, pair={len(self._pair)})"

    # ----- plain dict (travels over ROS as YAML/JSON) ------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """``{"pick": [...], "place": [...], "pair": [...]}`` of plain values."""

        def hole(h: HoleRef, pattern: str) -> dict[str, Any]:
            return {"rack": h.rack, "row": h.row, "col": h.col, "pattern": pattern}

        return {
            "pick": [dict(hole(h, p), count=n) for (h, p), n in self._pick.items()],
            "place": [dict(hole(h, p), type=t, count=n) for (h, p, t), n in self._place.items()],
            "pair": [
                {"from": hole(a, pa), "to": hole(b, pb), "count": n} for (a, pa, b, pb), n in self._pair.items()
            ],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> WeightMap:
        """Inverse of :meth:`to_dict`; None or ``{}`` is an empty map. Malformed input raises StateError."""
        out = cls()
        if not d:
            return out
        if not isinstance(d, Mapping):
            raise StateError(f"weight map: expected a mapping with pick, place, pair; got {type(d).__name__}")
        unknown = set(d) - {"pick", "place", "pair"}
        if unknown:
            raise StateError(f"weight map: unknown keys {sorted(unknown)}; expected pick, place, pair")

        def hole(e: Any, where: str) -> tuple[HoleRef, str]:
            try:
                h = HoleRef(str(e["rack"]), int(e["row"]), int(e["col"]))
                pattern = str(e["pattern"])
            except (KeyError, TypeError, ValueError):
                raise StateError(f"weight map {where}: expected rack, row, col, pattern; got {e!r}") from None
            rows = pattern.split("/")
            if len(rows) != 3 or any(len(r) != 3 for r in rows) or not set(pattern) <= _PATTERN_CHARS:
                raise StateError(f"weight map {where}: pattern {pattern!r} is not 3 rows of 3 of '.#1-9'")
            return h, pattern

        def count(e: Any, where: str) -> int:
            n = e.get("count", 1) if isinstance(e, Mapping) else 1
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise StateError(f"weight map {where}: count {n!r} is not a positive whole number")
            return n

        for i, e in enumerate(_entries(d, "pick")):
            out._pick[hole(e, f"pick[{i}]")] = count(e, f"pick[{i}]")
        for i, e in enumerate(_entries(d, "place")):
            h, p = hole(e, f"place[{i}]")
            t = e.get("type")
            if t is not None and (not isinstance(t, str) or t not in TYPE_CHARS or len(t) != 1):
                raise StateError(f"weight map place[{i}]: type {t!r} is not a type character 1-9 or null")
            out._place[(h, p, t)] = count(e, f"place[{i}]")
        for i, e in enumerate(_entries(d, "pair")):
            if not isinstance(e, Mapping):
                raise StateError(f"weight map pair[{i}]: expected a mapping with from and to")
            a, pa = hole(e.get("from"), f"pair[{i}].from")
            b, pb = hole(e.get("to"), f"pair[{i}].to")
            out._pair[(a, pa, b, pb)] = count(e, f"pair[{i}]")
        return out


def _entries(d: Mapping[str, Any], key: str) -> Iterable[Any]:
    value = d.get(key)
    if value is None:
        return []
    if not isinstance(value, list):
        raise StateError(f"weight map {key}: expected a list, got {type(value).__name__}")
    return value


def _mask_of(indices: Iterable[int]) -> int:
    """Bitboard with the bits of ``indices`` set (each once, however often it occurs)."""
    mask = 0
    for i in indices:
        mask |= 1 << i
    return mask


class _Compiled:
    """A weight map's records on one layout's padded indices (records of other racks drop out)."""

    def __init__(self, wm: WeightMap, state: TaskState) -> None:
        lay = state.layout
        self.layout = lay

        def idx(h: HoleRef) -> int | None:
            try:
                return lay.index(h)
            except StateError:
                return None

        self.pick: dict[int, set[str]] = {}
        for h, p in wm._pick:
            i = idx(h)
            if i is not None:
                self.pick.setdefault(i, set()).add(p)
        self.place: dict[int, set[tuple[str, str | None]]] = {}
        for h, p, t in wm._place:
            i = idx(h)
            if i is not None:
                self.place.setdefault(i, set()).add((p, t))
        self.pair: dict[tuple[int, int], set[tuple[str, str]]] = {}
        for a, pa, b, pb in wm._pair:
            i, j = idx(a), idx(b)
            if i is not None and j is not None:
                self.pair.setdefault((i, j), set()).add((pa, pb))
        self.empty = not (self.pick or self.place or self.pair)
        # holes whose 3x3 pattern a record reads: a pick at s or place at d needs a check only
        # when s or d is one of these
        # (OR, not sum: several pair records share a source or a destination hole)
        self.pick_mask = _mask_of(self.pick) | _mask_of(i for i, _ in self.pair)
        self.place_mask = _mask_of(self.place) | _mask_of(j for _, j in self.pair)
        self.pick_hole_mask = _mask_of(self.pick)  # holes with pick records (not pairs)
        self.place_hole_mask = _mask_of(self.place)  # holes with place records (not pairs)

    def pick_blocked(self, cells: bytes, s: int) -> bool:
        """True if a pick record forbids picking from ``s`` in ``cells``."""
        pats = self.pick.get(s)
        return bool(pats) and self.layout.neighbourhood(cells, s) in pats  # type: ignore[operator]

    def place_pattern_blocked(self, cells: bytes, d: int, tube_type: int) -> bool:
        """True if a place record forbids a tube of ``tube_type`` (a byte) into ``d`` with the
        pattern ``d`` has in ``cells`` (a source tube already out; pair records not checked)."""
        places = self.place.get(d)
        if not places:
            return False
        pattern = self.layout.neighbourhood(cells, d)
        return (pattern, chr(tube_type)) in places or (pattern, None) in places

    def place_blocked(self, cells: bytes, s: int, d: int) -> bool:
        """True if a place or pair record forbids the move ``s`` -> ``d`` in ``cells`` (before the move)."""
        lay = self.layout
        places = self.place.get(d)
        pairs = self.pair.get((s, d))
        if not places and not pairs:
            return False
        after = bytearray(cells)
        after[s] = ord(".")
        dst_pattern = lay.neighbourhood(bytes(after), d)
        if places and ((dst_pattern, chr(cells[s])) in places or (dst_pattern, None) in places):
            return True
        return bool(pairs) and (lay.neighbourhood(cells, s), dst_pattern) in pairs  # type: ignore[operator]
