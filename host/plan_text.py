"""A batch of plans as output lines: `json.dumps({"id", "lane", **Plans.record(k)})` for each
planned gangue, the error line for each that could not be planned (README "### `flexsort plan`").

The fields, their order and their kinds come from `Plans.record`, so the lines follow the
planner. The texts are made a kind at a time (all float fields in one call of host.json_text,
all integer fields in another) and joined row by row."""
from __future__ import annotations

from collections.abc import Iterable
from itertools import repeat
from typing import Any

import numpy as np

from host.json_text import dumps, error_line, float_texts, ids_texts, int_texts
from host.model import POSTURES
from host.planner import Plans

_BOOL = ("false", "true")
_POSTURE = tuple(dumps(p) for p in POSTURES)


def plan_texts(plans: Plans, ident: list[Any], lane: list[int], line_no: list[int]) -> list[str]:
    """The out line of each of the n plans, given each row's id, lane and line number."""
    record = plans.record(0)
    per_row = [name for name in record if np.ndim(getattr(plans, name))]  # the others: one value for all
    floats = [name for name in per_row if type(record[name]) is float]
    ints = [name for name in per_row if type(record[name]) is int]
    float_block = np.array([getattr(plans, name) for name in floats], dtype=float)
    int_block = np.array([getattr(plans, name) for name in ints], dtype=np.int64)
    columns = {"id": ids_texts(ident), "lane": int_texts(lane),
               **_blocks(floats, float_texts(float_block.ravel())),
               **_blocks(ints, int_texts(int_block.ravel().tolist())),
               **{name: _texts_of(record[name], getattr(plans, name))
                  for name in per_row if name not in floats and name not in ints}}
    pieces: list[Iterable[str]] = []
    text = "{"  # the text since the last column: keys, and the values one for the whole batch
    for name in ("id", "lane", *record):
        text += ("" if name == "id" else ", ") + dumps(name) + ": "
        if name in columns:
            pieces += [repeat(text), columns[name]]
            text = ""
        else:
            text += dumps(record[name])
    pieces.append(repeat(text + "}"))
    texts = list(map("".join, zip(*pieces)))
    for k in _needs_dumps(plans, record, float_block):
        if plans.error[k] is not None:
            texts[k] = error_line(line_no[k], plans.error[k], ident[k], True)
        else:  # a value json writes as NaN or Infinity: let json write it
            texts[k] = dumps({"id": ident[k], "lane": lane[k], **plans.record(k)})
    return texts


def _blocks(names: list[str], texts: list[str]) -> dict[str, list[str]]:
    """The texts of a (fields × rows) block, raveled, as one list per field."""
    n = len(texts) // len(names) if names else 0
    return {name: texts[f * n:(f + 1) * n] for f, name in enumerate(names)}


def _texts_of(example: Any, column: np.ndarray) -> list[str]:
    """The texts of a column whose record value is like `example`: a flag, or the posture."""
    if isinstance(example, bool):
        return list(map(_BOOL.__getitem__, np.asarray(column).tolist()))
    if isinstance(example, str):  # the posture, coded by its index in POSTURES
        return list(map(_POSTURE.__getitem__, np.asarray(column).tolist()))
    raise TypeError(f"no JSON text for a plan field like {example!r}")


def _needs_dumps(plans: Plans, record: dict[str, Any], float_block: np.ndarray) -> list[int]:
    """Rows the joined texts cannot stand for: an error, or a float field that is not finite."""
    bad = ~np.isfinite(float_block).all(axis=0) if float_block.size else np.zeros(len(plans.error), bool)
    scalars = [v for name, v in record.items() if type(v) is float and not np.ndim(getattr(plans, name))]
    if not np.isfinite(scalars).all():
        bad[:] = True
    bad |= np.fromiter((e is not None for e in plans.error), dtype=bool, count=len(plans.error))
    return np.flatnonzero(bad).tolist()
