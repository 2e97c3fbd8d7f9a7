"""Eq. (28)'s coefficients at the line's operating point: the scalars `model.k1`, `model.k2`,
`model.b1` (and `model.x0_offset_m`), or a table `[[model.compensation]]` of (speed_mps, k1, k2,
b1, optionally x0_offset_m) fitted at several belt speeds, interpolated linearly in speed and held
at its end rows. A table with rows overrides the scalars. The corrected pre-blow throw
k1·x0 + x0_offset_m both enters eq. (28) and sets the fire pulse.

The config loader keeps no knowledge of the table: its key declares `parse_table` as its parser
(TOML value or `--set model.compensation=[{speed_mps = 2.0, k1 = ..., k2 = ..., b1 = ...}, ...]`).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from foundation.errors import ConfigError

FIELDS = ("speed_mps", "k1", "k2", "b1")
OPTIONAL = {"x0_offset_m": 0.0}  # beyond the paper: x0's correction k1·x0 + x0_offset_m
Table = tuple[dict[str, float], ...]


def parse_table(value: Any) -> Table:
    """The rows of `model.compensation` checked and sorted by speed; ConfigError naming the row."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"model.compensation: must be an array of tables [[model.compensation]] "
                          f"with {', '.join(FIELDS)} (got {value!r})")
    rows = []
    for k, row in enumerate(value):
        where = f"model.compensation[{k}]"
        if not isinstance(row, dict):
            raise ConfigError(f"{where}: must be a table with {', '.join(FIELDS)} (got {row!r})")
        extra = sorted(set(row) - set(FIELDS) - set(OPTIONAL))
        if extra:
            raise ConfigError(f"{where}: unknown key {extra[0]!r} (the keys are {', '.join(FIELDS)})")
        out = {}
        for f in FIELDS + tuple(OPTIONAL):
            if f not in row:
                if f in OPTIONAL:
                    out[f] = OPTIONAL[f]
                    continue
                raise ConfigError(f"{where}: missing {f}")
            v = row[f]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{where}.{f}: must be a finite number (got {v!r})")
            if f in ("speed_mps", "k1", "k2") and v <= 0:
                raise ConfigError(f"{where}.{f}: must be > 0 (got {v!r})")
            out[f] = float(v)
        rows.append(out)
    rows.sort(key=lambda r: r["speed_mps"])
    for r0, r1 in zip(rows, rows[1:]):
        if r0["speed_mps"] == r1["speed_mps"]:
            raise ConfigError(f"model.compensation: two rows at speed_mps = {r0['speed_mps']}")
    return tuple(rows)


def coefficients_at(model_cfg: Any, v0: float) -> tuple[float, float, float, float]:
    """(k1, k2, b1, x0_offset_m) at belt speed v0 from a `[model]` section: its table when it
    has rows (linear in speed, held at the ends), else its scalars."""
    table = getattr(model_cfg, "compensation", ())
    if not table:
        return model_cfg.k1, model_cfg.k2, model_cfg.b1, model_cfg.x0_offset_m
    speed = np.array([r["speed_mps"] for r in table])
    k1, k2, b1, b0 = (float(np.interp(v0, speed, [r[f] for r in table])) for f in ("k1", "k2", "b1", "x0_offset_m"))
    return k1, k2, b1, b0
