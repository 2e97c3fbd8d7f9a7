"""JSON lines of detections → JSON lines of plans (README "### `flexsort plan`").

One out line per non-blank in line, in order. A line that cannot be planned gets
`{"id" (when known), "line": N, "error": "..."}` and the stream goes on.

A batch is planned a column at a time: the lines are decoded by orjson, the plain lines are
checked in bulk (host.bulk_checks), every other line is checked on its own
(host.detection_checks), which words its error (decoded again by json.loads where orjson refused
it or may have read it otherwise); the gangue are planned as one batch and written a column at a
time (host.plan_text). The output is the same either way
(`fast=False` takes every line the careful way; tests/test_plan_stream.py compares the two).
"""
from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from host.bulk_checks import BulkChecks, Rows
from host.detection_checks import GANGUE_FIELDS, BadLine, Gangue, Validator
from host.json_lines import UNREAD, NotJSON, loads, quick_loads, read_alike
from host.json_text import coal_line, error_line
from host.plan_text import plan_texts
from host.planner import Planner

_BATCH = 4096  # lines planned as one batch at most: a few thousand stay in the CPU's caches
_CHECKED_EXACTLY = ("id", "class", *GANGUE_FIELDS)  # the values the careful checks read


@dataclass
class LinePlanner:
    """Plans batches of raw detection lines; keeps the line count across batches."""

    planner: Planner
    line_no: int = 0
    fast: bool = True
    validator: Validator = field(init=False)
    bulk: BulkChecks = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.planner.cfg
        self.validator = Validator(cfg.belt.lanes, cfg.material.max_size_m)
        self.bulk = BulkChecks(self.validator)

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
            rows, careful = self._bulk(lines, out)
        else:
            rows, careful = Rows(), {k: UNREAD for k, line in enumerate(lines) if line.strip()}
        rows.extend(self._careful(lines, careful, first, out))
        if len(rows):
            for slot, text in zip(rows.slot, self._plan_rows(rows, first)):
                out[slot] = text
        return [text for text in out if text is not None]

    def _bulk(self, lines: Sequence[bytes | str],
              out: list[str | None]) -> tuple[Rows, dict[int, Any]]:
        """The plain lines checked in bulk: coal answered in `out`, gangue as rows to plan; the
        lines to check the careful way, by index, each with its orjson object where json would
        read the same (else UNREAD)."""
        objs = quick_loads(lines)
        gangue, coal, careful = self.bulk.sort(objs)
        answers, odd_coal = self.bulk.coal(objs, coal)
        for k, text in answers.items():
            out[k] = text
        rows, odd_gangue = self.bulk.gangue(objs, gangue)
        return rows, {k: objs[k] if read_alike(objs[k], _CHECKED_EXACTLY) else UNREAD
                      for k in careful + odd_coal + odd_gangue}

    def _careful(self, lines: Sequence[bytes | str], careful: dict[int, Any], first: int,
                 out: list[str | None]) -> Rows:
        """Each of the `careful` lines checked on its own: its answer in `out`, or a row to plan."""
        rows = Rows()
        for k, obj in careful.items():
            answer = self._check(lines[k], first + k, obj)
            if isinstance(answer, str):
                out[k] = answer
            else:
                rows.add(k, *answer)
        return rows

    def _check(self, line: bytes | str, line_no: int, obj: Any = UNREAD) -> str | tuple[Any, Gangue]:
        """The answer to one line (decoded as `obj`, or by json.loads), or its (id, gangue) to plan."""
        if obj is UNREAD:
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
