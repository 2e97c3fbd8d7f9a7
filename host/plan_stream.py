"""JSON lines of detections → JSON lines of plans: validation, batching, output (DESIGN §3).

One out line per non-blank in line, in order. A line that cannot be planned gets
`{"id" (when known), "line": N, "error": "..."}` and the stream goes on.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from itertools import compress
from json.decoder import WHITESPACE
from json.encoder import encode_basestring_ascii
from json.scanner import make_scanner
from typing import IO, Any, Iterator

import numpy as np

try:  # optional: formats floats ~6x faster than float.__repr__, to the same text (see _float_texts)
    import orjson
except ImportError:  # pragma: no cover - the plain path gives the same output
    orjson = None

from host.model import POSTURES
from host.planner import Planner

GANGUE_FIELDS = ("encoder", "lane", "x_m", "a_m", "b_m", "h_m")
SIZE_FIELDS = ("a_m", "b_m", "h_m")


class BadLine(ValueError):
    """A detection line that cannot be planned."""


def _integer(obj: dict, name: str) -> int:
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadLine(f"{name}: must be an integer (got {v!r})")
    if isinstance(v, float):
        if not v.is_integer():
            raise BadLine(f"{name}: must be an integer (got {v!r})")
        v = int(v)
    return v


def _number(obj: dict, name: str) -> float:
    v = obj[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadLine(f"{name}: must be a number (got {v!r})")
    try:
        v = float(v)
    except OverflowError:  # an integer literal beyond any float
        raise BadLine(f"{name}: must be finite (got an integer of {len(str(abs(v)))} digits)") from None
    if not math.isfinite(v):
        raise BadLine(f"{name}: must be finite (got {v!r})")
    return v


@dataclass
class Validator:
    """Checks one decoded detection against the line configuration."""

    lanes: int
    max_size_m: float

    def lane(self, obj: dict) -> int:
        if "lane" not in obj:
            raise BadLine("missing field 'lane'")
        lane = _integer(obj, "lane")
        if not 0 <= lane < self.lanes:
            raise BadLine(f"lane: {lane} is outside the configured lanes 0..{self.lanes - 1}")
        return lane

    def gangue(self, obj: dict) -> tuple[int, int, float, float, float, float]:
        """(encoder, lane, x_m, a_m, b_m, h_m) of a gangue detection, or BadLine."""
        missing = [f for f in GANGUE_FIELDS if f not in obj]
        if missing:
            raise BadLine("missing field" + ("s " if len(missing) > 1 else " ")
                          + ", ".join(repr(f) for f in missing))
        encoder = _integer(obj, "encoder")
        if not -2 ** 63 <= encoder < 2 ** 63:
            raise BadLine(f"encoder: {encoder} is outside the 64-bit range")
        lane = self.lane(obj)
        x = _number(obj, "x_m")
        sizes = []
        for name in SIZE_FIELDS:
            v = _number(obj, name)
            if not 0 < v <= self.max_size_m:
                raise BadLine(f"{name}: {v} m is outside (0, {self.max_size_m}] (material.max_size_m)")
            sizes.append(v)
        return encoder, lane, x, sizes[0], sizes[1], sizes[2]


def error_line(line_no: int, message: str, ident: Any = None, has_id: bool = False) -> str:
    """`{"id" (when the line had one), "line", "error"}` as json.dumps writes it."""
    text = f'"line": {int(line_no)}, "error": {encode_basestring_ascii(message)}}}'
    return ("{" if not has_id else '{"id": ' + _id_json(ident) + ", ") + text


_BATCH = 4096  # lines planned as one batch at most
_UNSURE = object()
_ECHOED = ("id", "class", "lane", "encoder")  # read from a line other than as a float
_BIG = 2.0 ** 63
_SCAN = make_scanner(json.JSONDecoder())  # the C scanner behind json.loads
_WS = WHITESPACE.match
_NUMBER = (int, float)
_INT64 = 2 ** 63
_JSON_BOOL = ("false", "true")
_JSON_POSTURE = tuple(json.dumps(p) for p in POSTURES)
# json.dumps({"id", "lane", **Plans.record(k)}) is these keys in this order, ", " and ": "
_PLAN_FIELDS = ("id", "lane", "posture", "mass_kg", "theta_deg", "x0_m", "force_n", "ports_exact",
                "ports", "ports_vertical", "ports_horizontal", "blow_s", "predicted_x_m",
                "saturated", "fire_pulse", "port_mask")
_PLAN_KEYS = tuple(("{" if k == 0 else ", ") + json.dumps(f) + ": " for k, f in enumerate(_PLAN_FIELDS))
_COAL_TEMPLATE = '{"id": %s, "lane": %d, "class": "coal"}'


def _loads(raw: bytes | str) -> Any:
    """json.loads(raw): the C scanner straight on a UTF-8 line; anything unusual (leading
    whitespace, a BOM, bad JSON) goes through json.loads itself for its result or its error."""
    try:
        text = raw.decode() if type(raw) is bytes else raw
        obj, end = _SCAN(text, 0)
        if end == len(text) or _WS(text, end).end() == len(text):
            return obj
    except Exception:  # noqa: BLE001 - json.loads below gives the real result or error
        pass
    return json.loads(raw)


def _float_texts(values: np.ndarray) -> list[str]:
    """float.__repr__ of each finite value (what json.dumps writes). orjson writes the same
    shortest round-trip digits in the same notation for 1e-4 <= |x| < 1e15 and for 0, ~6x
    faster; values outside that range are written by repr."""
    if orjson is None or not len(values):
        return list(map(float.__repr__, values.tolist()))
    texts = orjson.dumps(values.tolist()).decode().strip("[]").split(",")
    mag = np.abs(values)
    for k in np.flatnonzero(~(((mag >= 1e-4) & (mag < 1e15)) | (values == 0))).tolist():
        texts[k] = float.__repr__(float(values[k]))
    return texts


def _int_texts(values: list[int]) -> list[str]:
    """int.__repr__ of each integer (what json.dumps writes)."""
    if orjson is not None and values:
        try:
            return orjson.dumps(values).decode().strip("[]").split(",")
        except (TypeError, orjson.JSONEncodeError):  # beyond 64 bits
            pass
    return list(map(int.__repr__, values))


def _id_json(v: Any) -> str:
    """json.dumps(v), quicker for the usual string and integer ids."""
    t = type(v)
    if t is str:
        return encode_basestring_ascii(v)
    if t is int:
        return int.__repr__(v)
    return json.dumps(v)


def _ids_json(ids: list) -> list[str]:
    """json.dumps of each id, in bulk for all-string and all-integer ids."""
    kinds = set(map(type, ids))
    if kinds == {str}:
        return list(map(encode_basestring_ascii, ids))
    if kinds == {int}:
        return _int_texts(ids)
    return list(map(_id_json, ids))


class Rows:
    """Gangue detections to plan, column by column (slot = index of its out line)."""

    __slots__ = ("slot", "ident", "line_no", "enc", "lane", "x", "a", "b", "h")

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, [])

    def add(self, *row: Any) -> None:
        for name, v in zip(self.__slots__, row):
            getattr(self, name).append(v)

    def extend(self, other: "Rows") -> None:
        for name in self.__slots__:
            getattr(self, name).extend(getattr(other, name))

    def row(self, k: int) -> tuple:
        return tuple(getattr(self, name)[k] for name in self.__slots__)

    def __len__(self) -> int:
        return len(self.slot)


@dataclass
class LinePlanner:
    """Plans batches of raw detection lines; keeps the line count across batches.

    The common line (a well-formed coal or gangue object with plain values) takes a fast path
    checked in bulk; every other line goes through `_check`, which words the error. The output
    is the same either way (`fast=False` sends every line through `_check`)."""

    planner: Planner
    line_no: int = 0
    fast: bool = True
    validator: Validator = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.planner.cfg
        self.validator = Validator(cfg.belt.lanes, cfg.material.max_size_m)

    def _check(self, obj: Any, line_no: int, out: list, rows: Rows) -> None:
        """One decoded line, the careful way: an out line, or a row to plan."""
        if not isinstance(obj, dict):
            out.append(error_line(line_no, "not a JSON object"))
            return
        has_id = "id" in obj
        ident = obj.get("id")
        try:
            if not has_id:
                raise BadLine("missing field 'id'")
            if "class" not in obj:
                raise BadLine("missing field 'class'")
            cls = obj["class"]
            if cls == "coal":
                out.append(json.dumps({"id": ident, "lane": self.validator.lane(obj), "class": "coal"}))
                return
            if cls != "gangue":
                raise BadLine(f"class: unknown class {cls!r} (expected 'gangue' or 'coal')")
            rows.add(len(out), ident, line_no, *self.validator.gangue(obj))
            out.append(None)
        except BadLine as e:
            out.append(error_line(line_no, str(e), ident, has_id))

    def plan_lines(self, lines: list[bytes | str]) -> list[str]:
        """The output lines (JSON, no newline) for `lines`, in order; blank lines are skipped."""
        if len(lines) > _BATCH:  # a few thousand lines at a time stay in the CPU's caches
            out: list[str] = []
            for k in range(0, len(lines), _BATCH):
                out += self._plan_batch(lines[k:k + _BATCH])
            return out
        return self._plan_batch(lines)

    def _plan_batch(self, lines: list[bytes | str]) -> list[str]:
        out: list[str | None] = []
        rows = Rows()  # checked one by one
        flat: list = []  # plain gangue lines, checked in bulk below: Rows.__slots__ + the object
        add_flat, add_out = flat.extend, out.append
        scan, ws, number, int64, lanes = _SCAN, _WS, _NUMBER, _INT64, self.validator.lanes
        fast = self.fast
        quick_loads = orjson.loads if fast and orjson is not None else None
        line_no = self.line_no
        try:
            for raw in lines:
                line_no += 1
                if not raw.strip():
                    continue
                obj = _UNSURE
                if quick_loads is not None:
                    # orjson.loads gives json.loads's objects, except that it fails on lines
                    # json reads (NaN, a BOM, ...: json reads those below) and reads integers
                    # beyond 64 bits as floats: unsure if one of the fields echoed or checked
                    # as integers is a float that large or a container
                    try:
                        obj = quick_loads(raw)
                    except ValueError:
                        pass
                    else:
                        if type(obj) is dict:
                            for v in map(obj.get, _ECHOED):
                                t = type(v)
                                if t is float and not -_BIG < v < _BIG or t is list or t is dict:
                                    obj = _UNSURE
                                    break
                if obj is _UNSURE:
                    try:  # json.loads(raw), quicker: see _loads
                        text = raw.decode() if type(raw) is bytes else raw
                        obj, end = scan(text, 0)
                        if end != len(text) and ws(text, end).end() != len(text):
                            obj = _loads(raw)
                    except Exception:  # noqa: BLE001 - _loads gives the real result or error
                        try:
                            obj = _loads(raw)
                        except ValueError as e:
                            add_out(error_line(line_no, f"not valid JSON: {e}"))
                            continue
                        except RecursionError:
                            add_out(error_line(line_no, "not valid JSON: nested too deeply"))
                            continue
                if fast and type(obj) is dict and "id" in obj:
                    cls = obj.get("class")
                    if cls == "gangue":
                        try:
                            enc, lane, x = obj["encoder"], obj["lane"], obj["x_m"]
                            a, b, h = obj["a_m"], obj["b_m"], obj["h_m"]
                        except KeyError:
                            pass
                        else:
                            if (type(enc) is int and type(lane) is int and type(x) in number
                                    and type(a) in number and type(b) in number
                                    and type(h) in number and -int64 <= enc < int64
                                    and 0 <= lane < lanes):
                                add_flat((len(out), obj["id"], line_no, enc, lane, x, a, b, h, obj))
                                add_out(None)
                                continue
                    elif cls == "coal":
                        lane = obj.get("lane")
                        if type(lane) is int and 0 <= lane < lanes:
                            add_out(_COAL_TEMPLATE % (_id_json(obj["id"]), lane))
                            continue
                self._check(obj, line_no, out, rows)
        finally:
            self.line_no = line_no
        if flat:
            quick = Rows()
            width = len(Rows.__slots__) + 1
            for k, name in enumerate(Rows.__slots__):
                setattr(quick, name, flat[k::width])
            rows.extend(self._bulk_checked(quick, flat[width - 1::width], out))
        if len(rows):
            self._plan_rows(rows, out)
        return out  # type: ignore[return-value]

    def _bulk_checked(self, quick: Rows, objs: list[dict], out: list) -> Rows:
        """The fast-path rows whose values pass the checks (all at once); the others are
        checked again one by one, which words their error."""
        top = self.validator.max_size_m
        try:
            x, a, b, h = (np.array(c, dtype=float) for c in (quick.x, quick.a, quick.b, quick.h))
        except OverflowError:  # an integer literal beyond any float: check each line
            ok = [False] * len(quick)
        else:
            with np.errstate(invalid="ignore"):
                fine = (np.isfinite(x) & (a > 0) & (a <= top) & (b > 0) & (b <= top)
                        & (h > 0) & (h <= top))
            if fine.all():
                return quick
            ok = fine.tolist()
        good = Rows()
        for name in Rows.__slots__:
            setattr(good, name, list(compress(getattr(quick, name), ok)))
        for k in (k for k, fine_row in enumerate(ok) if not fine_row):
            slot, _, line_no, *_rest = quick.row(k)
            redo_out: list = []
            redo = Rows()
            self._check(objs[k], line_no, redo_out, redo)
            if len(redo):
                good.add(slot, *redo.row(0)[1:])
            else:
                out[slot] = redo_out[0]
        return good

    def _plan_rows(self, rows: Rows, out: list) -> None:
        """Plan the rows as one batch and put their out lines into their slots."""
        plans = self.planner.plan(np.array(rows.a, dtype=float), np.array(rows.b, dtype=float),
                                  np.array(rows.h, dtype=float), np.array(rows.x, dtype=float),
                                  np.array(rows.enc, dtype=np.int64))
        n = len(rows)
        floats = [plans.mass_kg, plans.x0_m, plans.force_n, plans.ports_exact, plans.blow_s,
                  plans.predicted_x_m]
        finite = np.logical_and.reduce([np.isfinite(f) for f in floats])
        theta = float(plans.theta_deg)
        if not math.isfinite(theta):
            finite[:] = False
        mass, x0, force, exact, blow, predicted = (_float_texts(f) for f in floats)
        ports, vertical, horizontal, pulse, mask = (
            _int_texts(v.tolist()) for v in (plans.ports, plans.ports_vertical,
                                             plans.ports_horizontal, plans.fire_pulse,
                                             plans.port_mask))
        values = [_ids_json(rows.ident), _int_texts(rows.lane),
                  list(map(_JSON_POSTURE.__getitem__, plans.posture.tolist())), mass,
                  [repr(theta)] * n, x0, force, exact, ports, vertical, horizontal, blow, predicted,
                  list(map(_JSON_BOOL.__getitem__, plans.saturated.tolist())), pulse, mask]
        width = 2 * len(values) + 1
        pieces: list = [None] * (width * n)
        for f, (key, column) in enumerate(zip(_PLAN_KEYS, values)):
            pieces[2 * f::width] = [key] * n
            pieces[2 * f + 1::width] = column
        pieces[width - 1::width] = ["}\n"] * n
        texts = "".join(pieces).split("\n")  # no value text holds a raw newline
        errors = plans.error
        for k in np.flatnonzero(~finite).tolist() + [k for k, e in enumerate(errors) if e is not None]:
            if errors[k] is not None:
                texts[k] = error_line(rows.line_no[k], errors[k], rows.ident[k], True)
            else:  # a value json writes as NaN/Infinity: let json write it
                rec = {"id": rows.ident[k], "lane": rows.lane[k]}
                rec.update(plans.record(k))
                texts[k] = json.dumps(rec)
        for slot, text in zip(rows.slot, texts):
            out[slot] = text


def read_batches(stream: IO[bytes], chunk: int = 1 << 20) -> Iterator[list[bytes]]:
    """Complete lines as they become available: each batch is what one read returned, so a
    lone line on a pipe is handed on at once and a file is read in large batches."""
    fd = stream.fileno()
    pending = b""
    while True:
        data = os.read(fd, chunk)
        if not data:
            break
        pending += data
        *lines, pending = pending.split(b"\n")
        if lines:
            yield lines
    if pending:
        yield [pending]
