"""Decoding JSON lines: orjson for speed, `json.loads` for its result or its error wherever
orjson refuses a line (NaN, a byte-order mark, a lone surrogate, bad JSON)."""
from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, NamedTuple

import orjson


class Marker:
    """A placeholder in a list of decoded lines."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return self.name


BLANK = Marker("BLANK")  # a line of whitespace only
UNREAD = Marker("UNREAD")  # orjson refused the line; json.loads decides


class NotJSON(NamedTuple):
    """A line json.loads refuses, and its words for why."""

    message: str


def quick_loads(lines: Sequence[bytes | str]) -> list[Any]:
    """orjson.loads of each line, BLANK for a blank line, UNREAD where orjson refuses one."""
    try:
        return list(map(orjson.loads, lines))
    except orjson.JSONDecodeError:  # then line by line
        return list(map(_quick_load, lines))


def _quick_load(line: bytes | str) -> Any:
    if not line.strip():
        return BLANK
    try:
        return orjson.loads(line)
    except orjson.JSONDecodeError:
        return UNREAD


_BIG = 2.0 ** 63


def read_alike(obj: Any, names: Sequence[str]) -> bool:
    """Whether json.loads gives the same values for `names` as orjson gave in `obj` (an object
    orjson decoded). They differ only where orjson read an integer beyond 64 bits, which it
    reads as a float: a float that large, or a container, may be one."""
    if obj is UNREAD:
        return False
    if type(obj) is not dict:
        return True
    for v in map(obj.get, names):
        if isinstance(v, (list, dict)) or isinstance(v, float) and not -_BIG < v < _BIG:
            return False
    return True


def loads(line: bytes | str) -> Any:
    """json.loads(line), or NotJSON saying what is wrong with it."""
    try:
        return json.loads(line)
    except ValueError as e:  # JSONDecodeError, or UnicodeDecodeError on bytes
        return NotJSON(str(e))
    except RecursionError:
        return NotJSON("nested too deeply")
