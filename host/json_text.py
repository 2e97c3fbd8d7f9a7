"""JSON texts exactly as `json.dumps` writes them, made in bulk (a column of values at a time).

`json.dumps` of one value per call is the slow part of writing many small records; orjson
writes a whole list of numbers in one call, and its numbers are json's where they agree
(checked below, and in tests/test_plan_stream.py)."""
from __future__ import annotations

import json
from typing import Any

import numpy as np
import orjson

# json.dumps(v): the encoder json.dumps uses when called without options, minus its argument checks
dumps = json.JSONEncoder().encode


def _listed(values: list[Any]) -> list[str]:
    """The texts orjson writes for a flat list of numbers: '[t0,t1,...]' (numbers hold no comma)."""
    return orjson.dumps(values).decode()[1:-1].split(",")


def float_texts(values: np.ndarray) -> list[str]:
    """json.dumps of each finite float (float.__repr__). orjson writes the same shortest
    round-trip digits in the same notation for 1e-4 <= |x| < 1e15 and for 0, several times
    faster; values outside that range are written by repr."""
    if not len(values):
        return []
    texts = _listed(values.tolist())
    mag = np.abs(values)
    for k in np.flatnonzero(~(((mag >= 1e-4) & (mag < 1e15)) | (values == 0))).tolist():
        texts[k] = float.__repr__(float(values[k]))
    return texts


def int_texts(values: list[int]) -> list[str]:
    """json.dumps of each integer (int.__repr__)."""
    if values:
        try:
            return _listed(values)
        except orjson.JSONEncodeError:  # beyond 64 bits
            pass
    return list(map(int.__repr__, values))


def ids_texts(ids: list[Any]) -> list[str]:
    """json.dumps of each id; in bulk when all of them are integers."""
    if set(map(type, ids)) == {int}:
        return int_texts(ids)
    return list(map(value_text, ids))


def error_line(line_no: int, message: str, ident: Any = None, has_id: bool = False) -> str:
    """`{"id" (when the line had one), "line", "error"}` as json.dumps writes it."""
    text = f'"line": {int(line_no)}, "error": {dumps(message)}}}'
    return ('{"id": ' + value_text(ident) + ", " if has_id else "{") + text


def value_text(v: Any) -> str:
    """json.dumps(v); quicker for an integer (json.dumps takes its slow path for one)."""
    return int.__repr__(v) if type(v) is int else dumps(v)


def coal_line(ident: Any, lane: int) -> str:
    """The answer to a coal detection, as json.dumps writes it."""
    return coal_lines([ident], [lane])[0]


def coal_lines(ids: list[Any], lanes: list[int]) -> list[str]:
    """The answers to coal detections, as json.dumps writes them."""
    return list(map(_COAL.__mod__, zip(ids_texts(ids), lanes)))


_COAL = '{"id": %s, "lane": %d, "class": "coal"}'
