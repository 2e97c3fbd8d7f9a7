"""JSON lines of detections → JSON lines of plans: validation, batching, output (DESIGN §3).

One out line per non-blank in line, in order. A line that cannot be planned gets
`{"id" (when known), "line": N, "error": "..."}` and the stream goes on.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import IO, Any, Iterator

import numpy as np

from host.planner import Planner

GANGUE_FIELDS = ("encoder", "lane", "x_m", "a_m", "b_m", "h_m")
SIZE_FIELDS = ("a_m", "b_m", "h_m")


class BadLine(ValueError):
    """A detection line that cannot be planned."""


def _integer(obj: dict, name: str) -> int:
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadLine(f"{name}: must be an integer (got {v!r})")
    if isinstance(v, float):
        if not v.is_integer():
            raise BadLine(f"{name}: must be an integer (got {v!r})")
        v = int(v)
    return v


def _number(obj: dict, name: str) -> float:
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadLine(f"{name}: must be a number (got {v!r})")
    v = float(v)
    if not math.isfinite(v):
        raise BadLine(f"{name}: must be finite (got {v!r})")
    return v


@dataclass
class Validator:
    """Checks one decoded detection against the line configuration."""

    lanes: int
    max_size_m: float

    def lane(self, obj: dict) -> int:
        if "lane" not in obj:
            raise BadLine("missing field 'lane'")
        lane = _integer(obj, "lane")
        if not 0 <= lane < self.lanes:
            raise BadLine(f"lane: {lane} is outside the configured lanes 0..{self.lanes - 1}")
        return lane

    def gangue(self, obj: dict) -> tuple[int, int, float, float, float, float]:
        """(encoder, lane, x_m, a_m, b_m, h_m) of a gangue detection, or BadLine."""
        missing = [f for f in GANGUE_FIELDS if f not in obj]
        if missing:
            raise BadLine("missing field" + ("s " if len(missing) > 1 else " ")
                          + ", ".join(repr(f) for f in missing))
        encoder = _integer(obj, "encoder")
        if not -2 ** 63 <= encoder < 2 ** 63:
            raise BadLine(f"encoder: {encoder} is outside the 64-bit range")
        lane = self.lane(obj)
        x = _number(obj, "x_m")
        sizes = []
        for name in SIZE_FIELDS:
            v = _number(obj, name)
            if not 0 < v <= self.max_size_m:
                raise BadLine(f"{name}: {v} m is outside (0, {self.max_size_m}] (material.max_size_m)")
            sizes.append(v)
        return encoder, lane, x, sizes[0], sizes[1], sizes[2]


def error_line(line_no: int, message: str, ident: Any = None, has_id: bool = False) -> str:
    out: dict[str, Any] = {"id": ident} if has_id else {}
    out["line"] = line_no
    out["error"] = message
    return json.dumps(out)


@dataclass
class LinePlanner:
    """Plans batches of raw detection lines; keeps the line count across batches."""

    planner: Planner
    line_no: int = 0
    validator: Validator = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.planner.cfg
        self.validator = Validator(cfg.belt.lanes, cfg.material.max_size_m)

    def plan_lines(self, lines: list[bytes | str]) -> list[str]:
        """The output lines (JSON, no newline) for `lines`, in order; blank lines are skipped."""
        out: list[str | None] = []
        rows: list[tuple[int, Any, int, int, float, float, float, float]] = []
        for raw in lines:
            self.line_no += 1
            if not raw.strip():
                continue
            try:
                obj = json.loads(raw)
            except ValueError as e:
                out.append(error_line(self.line_no, f"not valid JSON: {e}"))
                continue
            except RecursionError:
                out.append(error_line(self.line_no, "not valid JSON: nested too deeply"))
                continue
            if not isinstance(obj, dict):
                out.append(error_line(self.line_no, "not a JSON object"))
                continue
            has_id = "id" in obj
            ident = obj.get("id")
            try:
                if not has_id:
                    raise BadLine("missing field 'id'")
                if "class" not in obj:
                    raise BadLine("missing field 'class'")
                cls = obj["class"]
                if cls == "coal":
                    out.append(json.dumps({"id": ident, "lane": self.validator.lane(obj), "class": "coal"}))
                    continue
                if cls != "gangue":
                    raise BadLine(f"class: unknown class {cls!r} (expected 'gangue' or 'coal')")
                rows.append((len(out), ident, self.line_no) + self.validator.gangue(obj))
                out.append(None)
            except BadLine as e:
                out.append(error_line(self.line_no, str(e), ident, has_id))
        if rows:
            slot, ident, line_no, enc, lane, x, a, b, h = zip(*rows)
            plans = self.planner.plan(np.array(a), np.array(b), np.array(h), np.array(x),
                                      np.array(enc, dtype=np.int64))
            for k in range(len(rows)):
                if plans.error[k] is not None:
                    out[slot[k]] = error_line(line_no[k], plans.error[k], ident[k], True)
                else:
                    rec = {"id": ident[k], "lane": lane[k]}
                    rec.update(plans.record(k))
                    out[slot[k]] = json.dumps(rec)
        return out  # type: ignore[return-value]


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
