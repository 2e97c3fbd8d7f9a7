"""The checks of the common detection lines, a column at a time (README "### `flexsort plan`").

A plain line is a coal or gangue object whose every used value is of the expected type and
range, read alike by orjson and by json: ids that are strings or integers, integer lane and
encoder, sizes and x_m that are numbers. Every other line is left to the careful one-by-one
checks (host.detection_checks), which word its error; the answers are the same either way."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from itertools import compress
from typing import Any

import numpy as np

from host.detection_checks import INT64, Gangue, Validator
from host.json_lines import BLANK
from host.json_text import coal_lines

_ID_TYPES: set[type] = {str, int}  # ids orjson and json read alike and write fast
_INT: set[type] = {int}
_NUMBER: set[type] = {int, float}
_MISSING = object()
_GANGUE_FIELDS = ("id", "encoder", "lane", "x_m", "a_m", "b_m", "h_m")  # as Rows after its slot


@dataclass
class Rows:
    """Gangue detections to plan, column by column; `slot` is the index of the row's out line."""

    slot: list[int] = field(default_factory=list)
    ident: list[Any] = field(default_factory=list)
    enc: list[int] = field(default_factory=list)
    lane: list[int] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    a: list[float] = field(default_factory=list)
    b: list[float] = field(default_factory=list)
    h: list[float] = field(default_factory=list)

    def add(self, slot: int, ident: Any, gangue: Gangue) -> None:
        """One row, checked the careful way."""
        self.slot.append(slot)
        self.ident.append(ident)
        columns: tuple[list[Any], ...] = (self.enc, self.lane, self.x, self.a, self.b, self.h)
        for column, value in zip(columns, gangue):
            column.append(value)

    def extend(self, other: Rows) -> None:
        """The rows of `other` after these."""
        for f in fields(self):
            getattr(self, f.name).extend(getattr(other, f.name))

    def select(self, keep: Sequence[bool]) -> Rows:
        """The rows where `keep` is true."""
        return Rows(*(list(compress(getattr(self, f.name), keep)) for f in fields(self)))

    def __len__(self) -> int:
        return len(self.slot)


def _column(objs: list[dict[str, Any]], name: str, missing: Any = None) -> list[Any]:
    """objs[k].get(name, missing) for every k."""
    return [o.get(name, missing) for o in objs]


def _typed(values: list[Any], types: set[type]) -> np.ndarray | None:
    """Where values are of `types` (None: all of them are)."""
    if set(map(type, values)) <= types:
        return None
    return np.fromiter((type(v) in types for v in values), dtype=bool, count=len(values))


@dataclass(frozen=True)
class BulkChecks:
    """Sorts decoded lines and checks the plain ones against the line configuration."""

    validator: Validator

    def sort(self, objs: list[Any]) -> tuple[list[int], list[int], list[int]]:
        """The indices of the gangue objects, of the coal objects and of every other non-blank
        line (not an object, no or an unknown class, or one orjson did not read)."""
        if set(map(type, objs)) == {dict}:
            classes = _column(objs, "class")
        else:
            classes = [o.get("class") if type(o) is dict else o if o is BLANK else None for o in objs]
        gangue = [k for k, c in enumerate(classes) if c == "gangue"]
        coal = [k for k, c in enumerate(classes) if c == "coal"]
        other = []
        if len(gangue) + len(coal) < len(objs):
            other = [k for k, c in enumerate(classes) if c != "gangue" and c != "coal" and c is not BLANK]
        return gangue, coal, other

    def coal(self, objs: list[Any], coal: list[int]) -> tuple[dict[int, str], list[int]]:
        """The answers to the plain coal lines by index; the indices of the others."""
        dicts = [objs[k] for k in coal]
        ids, lanes = _column(dicts, "id", _MISSING), _column(dicts, "lane")
        n = self.validator.lanes
        plain = [type(i) in _ID_TYPES and type(lane) is int and 0 <= lane < n
                 for i, lane in zip(ids, lanes)]
        if not all(plain):
            ids, lanes = list(compress(ids, plain)), list(compress(lanes, plain))
        answers = dict(zip(compress(coal, plain), coal_lines(ids, lanes)))
        return answers, list(compress(coal, (not p for p in plain)))

    def gangue(self, objs: list[Any], gangue: list[int]) -> tuple[Rows, list[int]]:
        """The rows of the plain gangue lines; the indices of the others."""
        dicts = [objs[k] for k in gangue]
        rows = Rows(gangue, *(_column(dicts, name, _MISSING) for name in _GANGUE_FIELDS))
        typed = [_typed(rows.ident, _ID_TYPES), _typed(rows.enc, _INT), _typed(rows.lane, _INT),
                 *(_typed(c, _NUMBER) for c in (rows.x, rows.a, rows.b, rows.h))]
        masks = [m for m in typed if m is not None]
        if masks:
            rows = rows.select(np.logical_and.reduce(masks).tolist())
        fine = self._in_range(rows)
        if fine is not None:
            rows = rows.select(fine.tolist())
        if len(rows) == len(gangue):
            return rows, []
        kept = set(rows.slot)
        return rows, [k for k in gangue if k not in kept]

    def _in_range(self, rows: Rows) -> np.ndarray | None:
        """Where the rows' well-typed values are in range (None: everywhere)."""
        if not len(rows):
            return None
        top = self.validator.max_size_m
        x, a, b, h = (np.array(c, dtype=float) for c in (rows.x, rows.a, rows.b, rows.h))
        fine = np.isfinite(x) & (a > 0) & (a <= top) & (b > 0) & (b <= top) & (h > 0) & (h <= top)
        for values, low, high in ((rows.enc, -INT64, INT64), (rows.lane, 0, self.validator.lanes)):
            if not low <= min(values) <= max(values) < high:  # Python ints of any size
                fine &= np.fromiter((low <= v < high for v in values), dtype=bool, count=len(values))
        return None if fine.all() else fine
