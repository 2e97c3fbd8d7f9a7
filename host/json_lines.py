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


def loads(line: bytes | str) -> Any:
    """json.loads(line), or NotJSON saying what is wrong with it."""
    try:
        return json.loads(line)
    except ValueError as e:  # JSONDecodeError, or UnicodeDecodeError on bytes
        return NotJSON(str(e))
    except RecursionError:
        return NotJSON("nested too deeply")
