"""The checks of one decoded detection, each failure worded as the one line the answer carries
(README "### `flexsort plan`": a line that cannot be planned)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

GANGUE_FIELDS = ("encoder", "lane", "x_m", "a_m", "b_m", "h_m")
SIZE_FIELDS = ("a_m", "b_m", "h_m")
INT64 = 2 ** 63  # encoder counts are signed 64-bit

Gangue = tuple[int, int, float, float, float, float]  # encoder, lane, x_m, a_m, b_m, h_m


class BadLine(ValueError):
    """A detection line that cannot be planned; the message says why."""


def integer(obj: dict[str, Any], name: str) -> int:
    """obj[name] as an int: an integer, or a float with an integral value."""
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadLine(f"{name}: must be an integer (got {v!r})")
    if isinstance(v, float):
        if not v.is_integer():
            raise BadLine(f"{name}: must be an integer (got {v!r})")
        return int(v)
    return v


def number(obj: dict[str, Any], name: str) -> float:
    """obj[name] as a finite float."""
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadLine(f"{name}: must be a number (got {v!r})")
    try:
        f = float(v)
    except OverflowError:  # an integer literal beyond any float
        raise BadLine(f"{name}: must be finite (got an integer of {len(str(abs(v)))} digits)") from None
    if not math.isfinite(f):
        raise BadLine(f"{name}: must be finite (got {f!r})")
    return f


@dataclass(frozen=True)
class Validator:
    """Checks one decoded detection against the line configuration."""

    lanes: int
    max_size_m: float

    def lane(self, obj: dict[str, Any]) -> int:
        """The lane of a detection (coal or gangue)."""
        if "lane" not in obj:
            raise BadLine("missing field 'lane'")
        lane = integer(obj, "lane")
        if not 0 <= lane < self.lanes:
            raise BadLine(f"lane: {lane} is outside the configured lanes 0..{self.lanes - 1}")
        return lane

    def gangue(self, obj: dict[str, Any]) -> Gangue:
        """(encoder, lane, x_m, a_m, b_m, h_m) of a gangue detection, or BadLine."""
        missing = [f for f in GANGUE_FIELDS if f not in obj]
        if missing:
            raise BadLine("missing field" + ("s " if len(missing) > 1 else " ")
                          + ", ".join(repr(f) for f in missing))
        encoder = integer(obj, "encoder")
        if not -INT64 <= encoder < INT64:
            raise BadLine(f"encoder: {encoder} is outside the 64-bit range")
        lane = self.lane(obj)
        x = number(obj, "x_m")
        a, b, h = (self.size(obj, name) for name in SIZE_FIELDS)
        return encoder, lane, x, a, b, h

    def size(self, obj: dict[str, Any], name: str) -> float:
        """A side of the piece's box, in (0, material.max_size_m]."""
        v = number(obj, name)
        if not 0 < v <= self.max_size_m:
            raise BadLine(f"{name}: {v} m is outside (0, {self.max_size_m}] (material.max_size_m)")
        return v

    def kind(self, obj: dict[str, Any]) -> str:
        """"gangue" or "coal": the class of a detection that has an id."""
        if "id" not in obj:
            raise BadLine("missing field 'id'")
        if "class" not in obj:
            raise BadLine("missing field 'class'")
        cls = obj["class"]
        if cls != "coal" and cls != "gangue":
            raise BadLine(f"class: unknown class {cls!r} (expected 'gangue' or 'coal')")
        return str(cls)
