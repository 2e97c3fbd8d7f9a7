"""NIR detections: parsing and checking one JSON object from the NIR camera.

A detection: `{"id", "encoder", "class": "gangue"|"coal", "x_m", "y_m", "a_m", "b_m"}` —
the piece's box in belt coordinates at the capture's encoder count: centre `x_m` along the
belt (downstream of the NIR view line), `y_m` across (from the belt's left edge), sides
`a_m` along and `b_m` across. Instead of `y_m` a `lane` may be given (the lane's centre is
used); instead of the four box numbers a `"box_m": [x_min, y_min, x_max, y_max]`.
An object with an `encoder` and no `class` is a heartbeat: it only tells that the NIR
camera has seen the belt up to that count. `id` is optional (then `n<line>` is used).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from foundation.config import Config

CLASSES = ("gangue", "coal")


class NirError(ValueError):
    """A NIR line that cannot be used; the message names the field."""


@dataclass(frozen=True)
class NirDetection:
    id: Any
    encoder: int  # as given (raw count)
    cls: str
    x_m: float
    y_m: float
    a_m: float
    b_m: float
    lane: int | None = None  # as given, if any


@dataclass(frozen=True)
class NirHeartbeat:
    encoder: int


def _number(obj: dict, name: str) -> float:
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise NirError(f"{name}: must be a number (got {v!r})")
    v = float(v)
    if not math.isfinite(v):
        raise NirError(f"{name}: must be finite (got {v!r})")
    return v


def _integer(obj: dict, name: str) -> int:
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not v.is_integer()):
        raise NirError(f"{name}: must be an integer (got {v!r})")
    return int(v)


class NirParser:
    """Checks NIR objects against the line configuration (lanes, sizes)."""

    def __init__(self, cfg: Config) -> None:
        self.lanes = cfg.belt.lanes
        self.lane_width_m = cfg.belt.lane_width_m
        self.max_size_m = cfg.material.max_size_m
        self.count = 0

    def parse_line(self, text: str | bytes) -> NirDetection | NirHeartbeat | None:
        """One line of JSON (None for a blank line); NirError when it is unusable."""
        if not text.strip():
            return None
        try:
            obj = json.loads(text)
        except ValueError as e:
            self.count += 1
            raise NirError(f"not valid JSON: {e}") from None
        return self.parse(obj)

    def parse(self, obj: object) -> NirDetection | NirHeartbeat:
        self.count += 1
        if not isinstance(obj, dict):
            raise NirError("not a JSON object")
        if "encoder" not in obj:
            raise NirError("missing field 'encoder'")
        encoder = _integer(obj, "encoder")
        if not -2 ** 63 <= encoder < 2 ** 63:
            raise NirError(f"encoder: {encoder} is outside the 64-bit range")
        if "class" not in obj:
            if any(k in obj for k in ("x_m", "a_m", "b_m", "box_m")):
                raise NirError("missing field 'class'")
            return NirHeartbeat(encoder)
        cls = obj["class"]
        if cls not in CLASSES:
            raise NirError(f"class: unknown class {cls!r} (expected 'gangue' or 'coal')")
        ident = obj["id"] if "id" in obj else f"n{self.count}"
        lane = None
        if "lane" in obj:
            lane = _integer(obj, "lane")
            if not 0 <= lane < self.lanes:
                raise NirError(f"lane: {lane} is outside the configured lanes 0..{self.lanes - 1}")
        if "box_m" in obj:
            box = obj["box_m"]
            if not isinstance(box, list) or len(box) != 4:
                raise NirError("box_m: must be [x_min, y_min, x_max, y_max]")
            vals = [_number({"box_m": v}, "box_m") for v in box]
            x0, y0, x1, y1 = vals
            x, y, a, b = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
        else:
            missing = [f for f in ("x_m", "a_m", "b_m") if f not in obj]
            if missing:
                raise NirError("missing field" + ("s " if len(missing) > 1 else " ")
                               + ", ".join(repr(f) for f in missing))
            x, a, b = _number(obj, "x_m"), _number(obj, "a_m"), _number(obj, "b_m")
            if "y_m" in obj:
                y = _number(obj, "y_m")
            elif lane is not None:
                y = (lane + 0.5) * self.lane_width_m
            else:
                raise NirError("missing field 'y_m' (or 'lane')")
        for name, v in (("a_m", a), ("b_m", b)):
            if not 0 < v <= self.max_size_m:
                raise NirError(f"{name}: {v} m is outside (0, {self.max_size_m}] (material.max_size_m)")
        return NirDetection(ident, encoder, cls, x, y, a, b, lane)
