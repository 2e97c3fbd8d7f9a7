"""A batch of plans as output lines: `json.dumps({"id", "lane", **Plans.record(k)})` for each
planned gangue, the error line for each that could not be planned (README "### `flexsort plan`").

The fields, their order and their kinds come from `Plans.record`, so the lines follow the
planner; the texts are made a column at a time (host.json_text) and joined row by row."""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable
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
    n = len(ident)
    pieces: list[Iterable[str]] = [repeat('{"id": '), ids_texts(ident), repeat(', "lane": '),
                                   int_texts(lane)]
    text = ""  # the text since the last column: keys, and the values one for the whole batch
    for name, value in plans.record(0).items():
        column = getattr(plans, name)
        text += f", {dumps(name)}: "
        if np.ndim(column) == 0:  # one value for the whole batch (theta_deg)
            text += dumps(value)
            continue
        pieces += [repeat(text), _texts_of(value)(np.asarray(column))]
        text = ""
    pieces.append(repeat(text + "}"))
    texts = list(map("".join, zip(*pieces)))
    for k in _needs_dumps(plans, n):
        if plans.error[k] is not None:
            texts[k] = error_line(line_no[k], plans.error[k], ident[k], True)
        else:  # a value json writes as NaN or Infinity: let json write it
            texts[k] = dumps({"id": ident[k], "lane": lane[k], **plans.record(k)})
    return texts


def _texts_of(example: Any) -> Callable[[np.ndarray], list[str]]:
    """How to write a column whose record value looks like `example`."""
    if isinstance(example, bool):
        return lambda c: list(map(_BOOL.__getitem__, c.tolist()))
    if isinstance(example, int):
        return lambda c: int_texts(c.tolist())
    if isinstance(example, float):
        return float_texts
    if isinstance(example, str):  # the posture, coded by its index in POSTURES
        return lambda c: list(map(_POSTURE.__getitem__, c.tolist()))
    raise TypeError(f"no JSON text for a plan field like {example!r}")


def _needs_dumps(plans: Plans, n: int) -> list[int]:
    """Rows the template cannot write: an error, or a float field that is not finite."""
    bad = np.zeros(n, dtype=bool)
    for name, value in plans.record(0).items():
        column = getattr(plans, name)
        if isinstance(value, float):
            if np.ndim(column) == 0:
                bad |= not math.isfinite(float(column))
            else:
                bad |= ~np.isfinite(column)
    bad |= np.fromiter((e is not None for e in plans.error), dtype=bool, count=n)
    return np.flatnonzero(bad).tolist()
