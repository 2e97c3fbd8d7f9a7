"""JSON lines of detections → JSON lines of plans (README "### `flexsort plan`").

One out line per non-blank in line, in order. A line that cannot be planned gets
`{"id" (when known), "line": N, "error": "..."}` and the stream goes on.

A batch is planned a column at a time: the lines are decoded by orjson, the plain lines (a coal
or gangue object whose values are of the expected types and ranges, as orjson and json read
alike) are checked in bulk, and every other line is decoded again by json.loads and checked on
its own, which words its error. The output is the same either way (`fast=False` takes every
line the careful way; tests/test_plan_stream.py compares the two).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from itertools import compress
from typing import IO, Any, Iterator, Sequence

import numpy as np

from host.detection_checks import INT64, BadLine, Gangue, Validator
from host.json_lines import BLANK, NotJSON, loads, quick_loads
from host.json_text import coal_line, coal_lines, error_line
from host.plan_text import plan_texts
from host.planner import Planner

_BATCH = 4096  # lines planned as one batch at most: a few thousand stay in the CPU's caches
_ID_TYPES = {str, int}  # ids orjson and json read alike and write fast
_INT = {int}
_NUMBER = {int, float}
_MISSING = object()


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
        for column, value in zip((self.enc, self.lane, self.x, self.a, self.b, self.h), gangue):
            column.append(value)

    def extend(self, other: Rows) -> None:
        for name in self.__dataclass_fields__:
            getattr(self, name).extend(getattr(other, name))

    def select(self, keep: Sequence[bool]) -> Rows:
        """The rows where `keep` is true."""
        return Rows(*(list(compress(getattr(self, name), keep)) for name in self.__dataclass_fields__))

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


@dataclass
class LinePlanner:
    """Plans batches of raw detection lines; keeps the line count across batches."""

    planner: Planner
    line_no: int = 0
    fast: bool = True
    validator: Validator = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.planner.cfg
        self.validator = Validator(cfg.belt.lanes, cfg.material.max_size_m)

    def plan_lines(self, lines: Sequence[bytes | str]) -> list[str]:
        """The output lines (JSON, no newline) for `lines`, in order; blank lines are skipped."""
        out: list[str] = []
        for k in range(0, len(lines), _BATCH):
            out += self._plan_batch(lines[k:k + _BATCH])
        return out

    def _plan_batch(self, lines: Sequence[bytes | str]) -> list[str]:
        first, self.line_no = self.line_no + 1, self.line_no + len(lines)
        out: list[str | None] = [None] * len(lines)  # None: a blank line, or a row to plan
        if self.fast:
            objs = quick_loads(lines)
            gangue, careful = self._sort(objs, out)
            rows, rejected = self._plain_gangue(objs, gangue)
            careful += rejected
        else:
            rows, careful = Rows(), [k for k, line in enumerate(lines) if line.strip()]
        rows.extend(self._careful(lines, careful, first, out))
        if len(rows):
            for slot, text in zip(rows.slot, self._plan_rows(rows, first)):
                out[slot] = text
        return [text for text in out if text is not None]

    def _sort(self, objs: list[Any], out: list[str | None]) -> tuple[list[int], list[int]]:
        """Answers the plain coal lines in `out`; the indices of the gangue lines and of the lines
        to check the careful way."""
        if set(map(type, objs)) == {dict}:
            classes = _column(objs, "class")
        else:
            classes = [o.get("class") if type(o) is dict else o if o is BLANK else None for o in objs]
        gangue = [k for k, c in enumerate(classes) if c == "gangue"]
        coal = [k for k, c in enumerate(classes) if c == "coal"]
        careful = self._answer_coal(objs, coal, out)
        if len(gangue) + len(coal) < len(objs):
            careful += [k for k, c in enumerate(classes)
                        if c != "gangue" and c != "coal" and c is not BLANK]
        return gangue, careful

    def _answer_coal(self, objs: list[Any], coal: list[int], out: list[str | None]) -> list[int]:
        """Answers the plain coal lines; the others, to check the careful way."""
        dicts = [objs[k] for k in coal]
        ids, lanes = _column(dicts, "id", _MISSING), _column(dicts, "lane")
        n = self.validator.lanes
        plain = [type(i) in _ID_TYPES and type(lane) is int and 0 <= lane < n
                 for i, lane in zip(ids, lanes)]
        if not all(plain):
            ids, lanes = list(compress(ids, plain)), list(compress(lanes, plain))
        for k, text in zip(compress(coal, plain), coal_lines(ids, lanes)):
            out[k] = text
        return list(compress(coal, (not p for p in plain)))

    def _plain_gangue(self, objs: list[Any], gangue: list[int]) -> tuple[Rows, list[int]]:
        """The gangue lines whose values pass the checks, checked in bulk; the others."""
        dicts = [objs[k] for k in gangue]
        rows = Rows(gangue, *(_column(dicts, name, _MISSING if name == "id" else None)
                              for name in ("id", "encoder", "lane", "x_m", "a_m", "b_m", "h_m")))
        typed = [_typed(rows.ident, _ID_TYPES), _typed(rows.enc, _INT), _typed(rows.lane, _INT),
                 *(_typed(c, _NUMBER) for c in (rows.x, rows.a, rows.b, rows.h))]
        masks = [m for m in typed if m is not None]
        if masks:
            rows = rows.select(np.logical_and.reduce(masks).tolist())
        fine = self._in_range(rows)
        if fine is not None:
            rows = rows.select(fine.tolist())
        kept = set(rows.slot)
        return rows, [k for k in gangue if k not in kept] if len(rows) < len(gangue) else []

    def _in_range(self, rows: Rows) -> np.ndarray | None:
        """Where the rows' (well-typed) values are in range (None: everywhere)."""
        if not len(rows):
            return None
        top = self.validator.max_size_m
        x, a, b, h = (np.array(c, dtype=float) for c in (rows.x, rows.a, rows.b, rows.h))
        with np.errstate(invalid="ignore"):
            fine = ((np.abs(x) < 2.0 ** 63) & (a > 0) & (a <= top) & (b > 0) & (b <= top)
                    & (h > 0) & (h <= top))
        for values, low, high in ((rows.enc, -INT64, INT64), (rows.lane, 0, self.validator.lanes)):
            if not low <= min(values) <= max(values) < high:  # Python ints of any size
                fine &= np.fromiter((low <= v < high for v in values), dtype=bool, count=len(values))
        return None if fine.all() else fine

    def _careful(self, lines: Sequence[bytes | str], careful: list[int], first: int,
                 out: list[str | None]) -> Rows:
        """Each of the `careful` lines decoded by json.loads and checked on its own: its answer
        in `out`, or a row to plan."""
        rows = Rows()
        for k in careful:
            answer = self._check(lines[k], first + k)
            if isinstance(answer, str):
                out[k] = answer
            else:
                rows.add(k, *answer)
        return rows

    def _check(self, line: bytes | str, line_no: int) -> str | tuple[Any, Gangue]:
        """The answer to one line, or its (id, gangue) to plan."""
        obj = loads(line)
        if isinstance(obj, NotJSON):
            return error_line(line_no, f"not valid JSON: {obj.message}")
        if not isinstance(obj, dict):
            return error_line(line_no, "not a JSON object")
        try:
            if self.validator.kind(obj) == "coal":
                return coal_line(obj["id"], self.validator.lane(obj))
            return obj["id"], self.validator.gangue(obj)
        except BadLine as e:
            return error_line(line_no, str(e), obj.get("id"), "id" in obj)

    def _plan_rows(self, rows: Rows, first: int) -> list[str]:
        """The out lines of the rows, planned as one batch."""
        plans = self.planner.plan(np.array(rows.a, dtype=float), np.array(rows.b, dtype=float),
                                  np.array(rows.h, dtype=float), np.array(rows.x, dtype=float),
                                  np.array(rows.enc, dtype=np.int64))
        return plan_texts(plans, rows.ident, rows.lane, [first + k for k in rows.slot])


def read_batches(stream: IO[bytes], chunk: int = 1 << 20) -> Iterator[list[bytes]]:
    """Complete lines as they become available: each batch is what one read returned, so a
    lone line on a pipe is handed on at once and a file is read in large batches."""
    fd = stream.fileno()
    pending = b""
    while True:
        data = os.read(fd, chunk)
        if not data:
            break
        pending += data
        *lines, pending = pending.split(b"\n")
        if lines:
            yield lines
    if pending:
        yield [pending]
