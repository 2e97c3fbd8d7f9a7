"""sweep.csv: one row per finished cell × seed, appended and flushed the moment it finishes, so a
killed sweep loses at most the cells that were running; `--resume` reads it back (dropping a
half-written last line) and skips what is there. When the sweep completes the file is rewritten in
grid order, so it is the same file whatever ran the cells and in whatever order they finished.

The wall-clock figures of a run (`wall_seconds`, `real_time_factor`) are not results of the line:
they go to timing.csv with the worker that ran the cell, and sweep.csv depends on the inputs alone.
"""
from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import IO, Any

WALL_KEYS = ("wall_seconds", "real_time_factor")
SEED_COLUMN = "seed"
RowKey = tuple[str, ...]  # the axis values, then the seed


def flatten(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Every scalar of a `hil run --json` object; a nested object's keys join with '_'
    (blow_onset_error_mm -> blow_onset_error_mm_p50, ...); lists are not scalars."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}_"))
        elif v is None or isinstance(v, (str, int, float, bool)):
            out[f"{prefix}{k}"] = v
    return out


def cell_text(v: Any) -> str:
    """A value as sweep.csv writes it: repr of a float (exact round trip), '' for None."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def write_rows(path: Path, header: list[str], rows: list[dict[str, str]]) -> None:
    """Write a whole CSV atomically (a temporary file renamed over it)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class RowLog:
    """A CSV that grows by one flushed line per finished cell (sweep.csv, timing.csv)."""

    def __init__(self, path: Path, key_columns: list[str]) -> None:
        self.path = path
        self.key_columns = key_columns
        self.header: list[str] | None = None
        self.rows: dict[RowKey, dict[str, str]] = {}
        self.dropped = 0  # half-written or malformed lines found on resume
        self._f: IO[str] | None = None

    def key(self, row: dict[str, str]) -> RowKey:
        return tuple(row.get(c, "") for c in self.key_columns)

    def load(self) -> None:
        """Read what a previous (maybe killed) run left, keep its whole rows, rewrite it clean."""
        if not self.path.exists():
            return
        text = self.path.read_text(encoding="utf-8", errors="replace")
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]  # the line being written when it was killed
            self.dropped += 1
        reader = csv.reader(io.StringIO(text))
        header = next(reader, None)
        if not header:
            return
        if header[: len(self.key_columns)] != self.key_columns:
            from foundation.errors import UsageError

            raise UsageError(f"hil sweep: {self.path} has the columns {', '.join(header[:len(self.key_columns)])}, "
                             f"not this sweep's {', '.join(self.key_columns)}: another --out, or no --resume")
        self.header = header
        for fields in reader:
            if len(fields) != len(header):
                self.dropped += 1
                continue
            row = dict(zip(header, fields))
            self.rows[self.key(row)] = row
        write_rows(self.path, header, list(self.rows.values()))

    def add(self, values: dict[str, Any]) -> None:
        """Append one row now (the header comes from the first row, or from the file)."""
        row = {k: cell_text(v) for k, v in values.items()}
        if self._f is None:
            new = self.header is None
            self.header = list(row) if self.header is None else self.header
            self._f = open(self.path, "a" if not new else "w", encoding="utf-8", newline="")
            if new:
                self._f.write(_line(self.header))
        assert self.header is not None
        self._f.write(_line([row.get(c, "") for c in self.header]))
        self._f.flush()
        self.rows[self.key(row)] = row

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def rewrite(self, order: list[RowKey]) -> None:
        """The rows in grid order (rows of cells outside this grid, from an earlier sweep, after)."""
        self.close()
        if self.header is None:
            return
        rank = {k: i for i, k in enumerate(order)}
        rows = sorted(self.rows.items(), key=lambda kv: rank.get(kv[0], len(rank)))
        write_rows(self.path, self.header, [r for _, r in rows])


def _line(fields: list[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(fields)
    return buf.getvalue()
