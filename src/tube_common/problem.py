"""Parser and writer of the arrangement problem format (``spec/problem-format.md``), ROS-free.

A problem file holds one or more racks, each with what it holds now (``state``) and what
it should hold (``goal``), plus an optional ``tube_types`` map from type character to tube
type name. Parsing validates everything once; every malformed input raises
:class:`~tube_common.errors.ProblemFormatError` with one line naming the rack, the row and
the problem, e.g. ``rack 'main' state row 3: 11 holes, expected 10``.

Scene files are problems whose racks carry extra keys (``pose``) and whose goal is
optional: parse them with ``require_goal=False`` and read the extra keys from
:attr:`RackProblem.raw` and :attr:`Problem.extra`. Vision writes states with ``?`` for a
hole it could not classify; such states parse only with ``allow_unknown=True``.

Example:
    >>> p = parse_problem("racks:\\n- name: main\\n  state: '1 .'\\n  goal: '. 1'\\n")
    >>> p.racks[0].state, p.racks[0].goal
    (('1.',), ('.1',))
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Iterable, Mapping

import yaml

from tube_common.config import load_rack_types, load_tube_types
from tube_common.errors import ProblemFormatError

__all__ = [
    "EMPTY",
    "ANY",
    "UNKNOWN",
    "TYPE_CHARS",
    "RackProblem",
    "Problem",
    "parse_problem",
    "load_problem",
    "format_grid",
    "problem_to_yaml",
]

EMPTY = "."  #: an empty hole (state) / no tube may end here (goal)
ANY = "*"  #: goal only: any tube may end here
UNKNOWN = "?"  #: state only, with ``allow_unknown``: vision could not tell
TYPE_CHARS = "123456789"  #: the tube type characters

_NAME_RE = re.compile(r"^[a-z0-9_]+$")
_STATE_CHARS = EMPTY + TYPE_CHARS
_GOAL_CHARS = EMPTY + TYPE_CHARS + ANY
_RACK_KEYS_WRITTEN = ("name", "rack_type", "state", "goal")


def _frozen(mapping: Mapping[str, Any]) -> Mapping[str, Any]:
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True)
class RackProblem:
    """One rack of a problem.

    Attributes:
        name: unique rack name, ``[a-z0-9_]+``.
        rack_type: name of the rack geometry in ``config/racks.yaml``, or None.
        state: one string per rack row (row 0 first), spaces removed, characters ``.1-9``
            (and ``?`` when parsed with ``allow_unknown=True``).
        goal: same shape as ``state``, characters ``.1-9*``; None when the file has none
            (only with ``require_goal=False``).
        raw: the rack's mapping as read from the file (read-only), for extra keys like ``pose``.
    """

    name: str
    rack_type: str | None
    state: tuple[str, ...]
    goal: tuple[str, ...] | None
    raw: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def rows(self) -> int:
        """Number of rows of the rack's grid."""
        return len(self.state)

    @property
    def cols(self) -> int:
        """Number of holes per row."""
        return len(self.state[0])


@dataclass(frozen=True)
class Problem:
    """A parsed problem file.

    Attributes:
        racks: the racks in file order (at least one, unique names).
        tube_types: type character -> tube type name (may be empty).
        extra: the raw top-level mapping (read-only), for scene keys beyond the problem format.
    """

    racks: tuple[RackProblem, ...]
    tube_types: Mapping[str, str] = field(default_factory=dict, hash=False)
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def rack(self, name: str) -> RackProblem:
        """Return the rack called ``name``; an unknown name raises ProblemFormatError listing the names."""
        for rack in self.racks:
            if rack.name == name:
                return rack
        names = ", ".join(r.name for r in self.racks)
        raise ProblemFormatError(f"no rack {name!r}; racks: {names}")


def _rows_of(value: Any, where: str) -> list[str]:
    """Split a grid value (block text or a list of row strings) into rows with spaces removed."""
    if isinstance(value, str):
        lines = value.split("\n")
        while lines and not lines[0].strip():
            lines.pop(0)
        while lines and not lines[-1].strip():
            lines.pop()
    elif isinstance(value, list):
        lines = []
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise ProblemFormatError(
                    f"{where} row {i}: expected a string of hole characters, got {item!r} (quote it)"
                )
            lines.append(item)
    else:
        raise ProblemFormatError(
            f"{where}: expected rows of hole characters (a text block or a list of strings), "
            f"got {type(value).__name__} {value!r}"
        )
    if not lines:
        raise ProblemFormatError(f"{where}: no rows")
    return ["".join(line.split()) for line in lines]


def _parse_grid(value: Any, where: str, allowed: str, allowed_text: str) -> tuple[str, ...]:
    rows = _rows_of(value, where)
    cols = len(rows[0])
    for r, row in enumerate(rows):
        if not row:
            raise ProblemFormatError(f"{where} row {r}: empty row")
        for c, ch in enumerate(row):
            if ch not in allowed:
                raise ProblemFormatError(
                    f"{where} row {r} col {c}: unknown character {ch!r} (allowed: {allowed_text})"
                )
        if len(row) != cols:
            raise ProblemFormatError(f"{where} row {r}: {len(row)} holes, expected {cols}")
    return tuple(rows)


def _parse_rack(
    index: int,
    table: Any,
    seen: dict[str, int],
    *,
    require_goal: bool,
    allow_unknown: bool,
) -> RackProblem:
    if not isinstance(table, dict):
        raise ProblemFormatError(
            f"racks[{index}]: expected a mapping with name, state and goal, got {type(table).__name__}"
        )
    if "name" not in table:
        raise ProblemFormatError(f"racks[{index}]: missing 'name'")
    name = table["name"]
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ProblemFormatError(f"racks[{index}]: name {name!r} must match [a-z0-9_]+")
    if name in seen:
        raise ProblemFormatError(f"rack {name!r}: duplicate rack name (racks[{seen[name]}] and racks[{index}])")
    seen[name] = index
    where = f"rack {name!r}"

    for key in ("state",) + (("goal",) if require_goal else ()):
        if key not in table or table[key] is None:
            raise ProblemFormatError(f"{where}: missing '{key}'")
    if allow_unknown:
        state = _parse_grid(table["state"], f"{where} state", _STATE_CHARS + UNKNOWN, ". 1-9 ?")
    else:
        state = _parse_grid(table["state"], f"{where} state", _STATE_CHARS, ". 1-9")
    goal: tuple[str, ...] | None = None
    if table.get("goal") is not None:
        goal = _parse_grid(table["goal"], f"{where} goal", _GOAL_CHARS, ". 1-9 *")
        if len(goal) != len(state):
            raise ProblemFormatError(f"{where} goal: {len(goal)} rows, state has {len(state)}")
        if len(goal[0]) != len(state[0]):
            raise ProblemFormatError(
                f"{where} goal row 0: {len(goal[0])} holes, state has {len(state[0])}"
            )

    rack_type = table.get("rack_type")
    if rack_type is not None:
        if not isinstance(rack_type, str):
            raise ProblemFormatError(f"{where} rack_type: expected a name, got {rack_type!r}")
        types = load_rack_types()
        if rack_type not in types:
            raise ProblemFormatError(
                f"{where} rack_type: unknown rack type {rack_type!r}; known: {', '.join(sorted(types))}"
            )
        geometry = types[rack_type]
        if (geometry.rows, geometry.cols) != (len(state), len(state[0])):
            raise ProblemFormatError(
                f"{where} state: {len(state)}x{len(state[0])} holes, rack type {rack_type!r} "
                f"has {geometry.rows}x{geometry.cols}"
            )
    return RackProblem(name=name, rack_type=rack_type, state=state, goal=goal, raw=_frozen(table))


def _parse_tube_types(value: Any) -> Mapping[str, str]:
    if value is None:
        return _frozen({})
    if not isinstance(value, dict):
        raise ProblemFormatError(
            f"tube_types: expected a mapping from type character to tube type name, got {type(value).__name__}"
        )
    known = load_tube_types()
    out: dict[str, str] = {}
    for key, name in value.items():
        char = str(key)
        if len(char) != 1 or char not in TYPE_CHARS:
            raise ProblemFormatError(f"tube_types: key {key!r} is not a type character 1-9")
        if not isinstance(name, str):
            raise ProblemFormatError(f"tube_types '{char}': expected a tube type name, got {name!r}")
        if name not in known:
            raise ProblemFormatError(
                f"tube_types '{char}': unknown tube type {name!r}; known: {', '.join(sorted(known))}"
            )
        out[char] = name
    return _frozen(out)


def parse_problem(
    text: str,
    source: str = "<string>",
    *,
    require_goal: bool = True,
    allow_unknown: bool = False,
) -> Problem:
    """Parse a problem file's text.

    Args:
        text: YAML (or JSON) text in the problem format.
        source: where the text came from; only used in the message of a YAML syntax error.
        require_goal: every rack must have a ``goal`` (False for scene files).
        allow_unknown: allow ``?`` (unknown hole) in ``state`` (vision output).

    Returns:
        The validated problem.

    Raises:
        ProblemFormatError: one line naming the rack, the row and the problem.
        ConfigError: the rack or tube configuration (used to check ``rack_type`` and
            ``tube_types``) cannot be loaded.
    """
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1} col {mark.column + 1}" if mark is not None else ""
        what = getattr(exc, "problem", None) or "syntax error"
        raise ProblemFormatError(f"{source}: malformed YAML at{where or ' unknown position'}: {what}") from None
    if not isinstance(data, dict):
        raise ProblemFormatError(
            f"{source}: expected a mapping with a 'racks' list, got {type(data).__name__ if data is not None else 'an empty file'}"
        )
    racks_value = data.get("racks")
    if not isinstance(racks_value, list) or not racks_value:
        raise ProblemFormatError(f"{source}: no racks: 'racks' must be a non-empty list of racks")
    seen: dict[str, int] = {}
    racks = tuple(
        _parse_rack(i, table, seen, require_goal=require_goal, allow_unknown=allow_unknown)
        for i, table in enumerate(racks_value)
    )
    return Problem(racks=racks, tube_types=_parse_tube_types(data.get("tube_types")), extra=_frozen(data))


def load_problem(
    path: str | Path, *, require_goal: bool = True, allow_unknown: bool = False
) -> Problem:
    """Read and parse a problem file; an unreadable file raises ProblemFormatError naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ProblemFormatError(f"{path}: cannot read: {why}") from None
    return parse_problem(text, str(path), require_goal=require_goal, allow_unknown=allow_unknown)


def format_grid(rows: Iterable[str]) -> str:
    """Format grid rows in the spaced style of the spec: ``"1 . 2\\n. . ."`` (no trailing newline)."""
    return "\n".join(" ".join(row) for row in rows)


class _Block(str):
    """A string that YAML writes as a literal block (``|``)."""


def _block_representer(dumper: yaml.SafeDumper, value: _Block) -> yaml.Node:
    return dumper.represent_scalar("tag:yaml.org,2002:str", str(value) + "\n", style="|")


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(_Block, _block_representer)


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def problem_to_yaml(problem_or_racks: Problem | Iterable[RackProblem]) -> str:
    """Write a problem (or just racks) in the problem format; :func:`parse_problem` reads it back.

    Extra keys of each rack's ``raw`` mapping (e.g. ``pose``) and of the problem's ``extra``
    mapping are written too, after the format's own keys.
    """
    if isinstance(problem_or_racks, Problem):
        racks: Iterable[RackProblem] = problem_or_racks.racks
        tube_types = dict(problem_or_racks.tube_types)
        extra = {k: v for k, v in problem_or_racks.extra.items() if k not in ("racks", "tube_types")}
    else:
        racks, tube_types, extra = problem_or_racks, {}, {}
    out_racks = []
    for rack in racks:
        entry: dict[str, Any] = {"name": rack.name}
        if rack.rack_type is not None:
            entry["rack_type"] = rack.rack_type
        entry["state"] = _Block(format_grid(rack.state))
        if rack.goal is not None:
            entry["goal"] = _Block(format_grid(rack.goal))
        for key, value in rack.raw.items():
            if key not in _RACK_KEYS_WRITTEN:
                entry[key] = _plain(value)
        out_racks.append(entry)
    doc: dict[str, Any] = {"racks": out_racks}
    if tube_types:
        doc["tube_types"] = {str(k): v for k, v in sorted(tube_types.items())}
    for key, value in extra.items():
        doc[key] = _plain(value)
    return yaml.dump(doc, Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True)
