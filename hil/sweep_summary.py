"""summary.csv and envelope.csv from the rows of sweep.csv.

summary: per cell (a point of the grid), over its seeds, the mean of every numeric column and, for
the figures that have a good direction, the worst (the lowest performance or accuracy, the highest
error, late or missed count; the bias furthest from zero).

envelope: for each value of the first axis (and each combination of the axes after the second),
walking the second axis up from its smallest value: the first value at which the worst performance
and accuracy over the seeds are at or above their thresholds and the worst coal ejected (a fraction
of the coal: landed in the gangue chute) at or below its (`_min`), the largest value up to which
they stay there (`_max`), the value after it and the figures that fell short there (what limits the
line). With one axis, the same walk along it.
"""
from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import fmean
from typing import Any

from hil.sweep_spec import Axis, Sweep
from hil.sweep_store import SEED_COLUMN

PERFORMANCE, ACCURACY, COAL = "sorting_performance", "sorting_accuracy", "coal_ejected_fraction"
LIMITS = (PERFORMANCE, ACCURACY, COAL)  # what the envelope holds to its thresholds
HIGHER_BETTER = (PERFORMANCE, ACCURACY)
LOWER_BETTER = ("coal_ejected", "late_plans", "missed_plans", "gangue_not_planned", "blow_onset_error_mm",
                "watchdog_trips", "clamped", "rejected", "network_lost", "air_nl")
ZERO_BETTER = ("blow_onset_bias_mm",)
Point = tuple[str, ...]  # a cell's axis values


def _number(text: str) -> float | None:
    try:
        return float(text) if text != "" else None
    except ValueError:
        return None


def numeric_columns(rows: Sequence[dict[str, str]], skip: Sequence[str]) -> list[str]:
    """Columns every non-empty value of which is a number (in the order of sweep.csv)."""
    if not rows:
        return []
    out = []
    for c in rows[0]:
        if c in skip:
            continue
        vals = [r.get(c, "") for r in rows]
        if any(v != "" for v in vals) and all(v == "" or _number(v) is not None for v in vals):
            out.append(c)
    return out


def worst(column: str, values: list[float]) -> float | None:
    """The worst of a figure over the seeds, or None when the figure has no good direction."""
    if column.startswith(HIGHER_BETTER):
        return min(values)
    if column.startswith(LOWER_BETTER):
        return max(values)
    if column.startswith(ZERO_BETTER):
        return max(values, key=abs)
    return None


def has_direction(column: str) -> bool:
    return column.startswith(HIGHER_BETTER + LOWER_BETTER + ZERO_BETTER)


@dataclass
class CellStats:
    """One point of the grid over its finished seeds."""

    point: Point
    seeds: int
    mean: dict[str, float]
    worst: dict[str, float]


def per_cell(sweep: Sweep, rows: Sequence[dict[str, str]]) -> dict[Point, CellStats]:
    keys = [a.key for a in sweep.axes]
    cols = numeric_columns(rows, [*keys, SEED_COLUMN])
    groups: dict[Point, list[dict[str, str]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = {}
    for point, rs in groups.items():
        mean, bad = {}, {}
        for c in cols:
            vals = [v for v in (_number(r.get(c, "")) for r in rs) if v is not None]
            if not vals:
                continue
            mean[c] = round(fmean(vals), 6)
            w = worst(c, vals)
            if w is not None:
                bad[c] = w
        out[point] = CellStats(point, len(rs), mean, bad)
    return out


def summary_rows(sweep: Sweep, stats: dict[Point, CellStats], grid: list[Point]) -> tuple[list[str], list[dict]]:
    """summary.csv: one row per point of the grid that has a finished seed, in grid order."""
    cols: list[str] = []
    for s in stats.values():
        cols += [c for c in s.mean if c not in cols]
    header = [a.key for a in sweep.axes] + ["seeds"]
    for c in cols:
        header += [f"{c}_mean"] + ([f"{c}_worst"] if has_direction(c) else [])
    out = []
    for p in grid:
        if p not in stats:
            continue
        s = stats[p]
        row: dict[str, Any] = dict(zip(header, p))
        row["seeds"] = s.seeds
        for c in cols:
            row[f"{c}_mean"] = s.mean.get(c)
            if has_direction(c):
                row[f"{c}_worst"] = s.worst.get(c)
        out.append(row)
    return header, out


def ordered(axis: Axis) -> list[str]:
    """An axis's values from the smallest up (numbers), or as given (names)."""
    nums = axis.numeric()
    if nums is None:
        return list(axis.values)
    return [v for _, v in sorted(zip(nums, axis.values))]


def passes(s: CellStats | None, sweep: Sweep) -> tuple[bool, list[str]]:
    """Whether a point keeps the thresholds over all its seeds (performance and accuracy at or
    above theirs, the coal ejected at or below its), and the figures that fall short."""
    if s is None:
        return False, ["no result"]
    short = []
    for c, lim in ((PERFORMANCE, sweep.performance_min), (ACCURACY, sweep.accuracy_min)):
        v = s.worst.get(c)
        if v is None or v < lim:
            short.append(c)
    coal = s.worst.get(COAL)
    if coal is not None and coal > sweep.coal_ejected_max:
        short.append(COAL)
    return not short, short


def envelope_rows(sweep: Sweep, stats: dict[Point, CellStats]) -> tuple[list[str], list[dict]]:
    """envelope.csv (see the module's docstring)."""
    axes = sweep.axes
    scan = axes[1] if len(axes) > 1 else axes[0]
    lead = [axes[0]] if len(axes) > 1 else []
    rest = axes[2:]
    header = [a.key for a in [*rest, *lead]] + [
        f"{scan.key}_min", f"{scan.key}_max", *(f"{c}_worst" for c in LIMITS),
        f"{scan.key}_first_failing", "limited_by", *(f"{c}_worst_at_failing" for c in LIMITS), "note"]
    out = []
    for extra in itertools.product(*(a.values for a in rest)):
        for first in (ordered(lead[0]) if lead else [None]):
            row: dict[str, Any] = dict(zip([a.key for a in rest], extra))
            if first is not None:
                row[lead[0].key] = first
            out.append(_walk(sweep, scan, [stats.get(_point(axes, first, v, extra)) for v in ordered(scan)],
                             row))
    return header, out


def _walk(sweep: Sweep, scan: Axis, cells: list[CellStats | None],
          row: dict[str, Any]) -> dict[str, Any]:
    """Up the scanned axis: the first passing value, the last of the passing run from it, the value
    after it and what fell short there."""
    vals = ordered(scan)
    verdicts = [passes(s, sweep) for s in cells]
    lo = next((i for i, (ok, _) in enumerate(verdicts) if ok), None)
    fail: int | None
    if lo is None:
        fail = 0
        row["note"] = f"fails at every {scan.key} of the sweep"
    else:
        hi = lo
        while hi + 1 < len(vals) and verdicts[hi + 1][0]:
            hi += 1
        s = cells[hi]
        row[f"{scan.key}_min"], row[f"{scan.key}_max"] = vals[lo], vals[hi]
        for c in LIMITS:
            row[f"{c}_worst"] = s.worst.get(c) if s else None
        notes = []
        if lo > 0:
            notes.append(f"fails below {vals[lo]} ({', '.join(verdicts[lo - 1][1])} at {vals[lo - 1]})")
        again = [vals[i] for i in range(hi + 1, len(vals)) if verdicts[i][0]]
        if again:
            notes.append(f"passes again at {', '.join(again)}: more seeds would tell")
        if hi + 1 == len(vals):
            notes.append(f"passes up to the largest {scan.key} of the sweep: the limit lies beyond it")
        row["note"] = "; ".join(notes)
        fail = hi + 1 if hi + 1 < len(vals) else None
    if fail is not None:
        s = cells[fail]
        row[f"{scan.key}_first_failing"] = vals[fail]
        row["limited_by"] = ", ".join(verdicts[fail][1])
        for c in LIMITS:
            row[f"{c}_worst_at_failing"] = s.worst.get(c) if s else None
    return row


def _point(axes: list[Axis], first: str | None, scanned: str, extra: tuple[str, ...]) -> Point:
    return ((first, scanned) if first is not None else (scanned,)) + tuple(extra)
