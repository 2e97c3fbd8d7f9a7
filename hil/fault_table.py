"""The scenario's `[[faults]]` table (README "HIL", "Faults"): each fault a table with `kind`,
`at_s`, `for_s` and its kind's own keys, checked here into plain dicts (every key of its kind
present, defaults filled) so the loaded config stays a value that `--set sim.faults=[...]`,
`config show` and `with_values` carry unchanged. Errors are one line naming the fault's index
and key: `faults[2].lane: must be an integer (got 'a')`.
"""
from __future__ import annotations

import math
from typing import Any

from foundation.errors import ConfigError

Fault = dict[str, Any]
# kind -> {key: (type, default or REQUIRED, allowed values or None)}; every kind has at_s, for_s
REQUIRED = object()
KINDS: dict[str, dict[str, tuple[type, Any, tuple | None]]] = {
    "plc_restart": {"retain": (bool, False, None)},
    "link_down": {},
    "link_delay": {"delay_s": (float, REQUIRED, None)},
    "host_restart": {},
    "valve_stuck": {"lane": (int, REQUIRED, None), "port": (object, REQUIRED, None),
                    "state": (str, REQUIRED, ("open", "closed"))},
    "encoder_jump": {"pulses": (int, REQUIRED, None)},
    "belt_stop": {},
    "vision_stall": {"camera": (str, REQUIRED, ("nir", "depth"))},
}
COMMON = ("kind", "at_s", "for_s")


def _number(where: str, v: Any, integer: bool = False) -> float | int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not math.isfinite(v)):
        raise ConfigError(f"{where}: must be {'an integer' if integer else 'a finite number'} (got {v!r})")
    if integer:
        if isinstance(v, float) and not v.is_integer():
            raise ConfigError(f"{where}: must be an integer (got {v!r})")
        return int(v)
    return float(v)


def _value(where: str, t: type, v: Any, choices: tuple | None) -> Any:
    if t is float:
        v = _number(where, v)
        if v < 0:
            raise ConfigError(f"{where}: must be >= 0 (got {v!r})")
    elif t is int:
        v = _number(where, v, integer=True)
    elif t is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{where}: must be true or false (got {v!r})")
    elif t is str and not isinstance(v, str):
        raise ConfigError(f"{where}: must be a string (got {v!r})")
    if choices is not None and v not in choices:
        raise ConfigError(f"{where}: must be one of {', '.join(choices)} (got {v!r})")
    return v


def parse_fault(k: int, row: Any) -> Fault:
    """One fault table, checked; every key of its kind present."""
    where = f"faults[{k}]"
    if not isinstance(row, dict):
        raise ConfigError(f"{where}: must be a table with kind, at_s, for_s (got {row!r})")
    kind = row.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{where}.kind: must be one of {', '.join(KINDS)} (got {kind!r})")
    own = KINDS[kind]
    extra = sorted(set(row) - set(COMMON) - set(own))
    if extra:
        raise ConfigError(f"{where}.{extra[0]}: not a key of {kind} (its keys: {', '.join([*COMMON, *own])})")
    if "at_s" not in row:
        raise ConfigError(f"{where}.at_s: missing (when the fault starts, s)")
    out: Fault = {"kind": kind, "at_s": _value(f"{where}.at_s", float, row["at_s"], None),
                  "for_s": _value(f"{where}.for_s", float, row.get("for_s", 0.0), None)}
    for name, (t, default, choices) in own.items():
        if name not in row:
            if default is REQUIRED:
                raise ConfigError(f"{where}.{name}: missing (a {kind} needs {', '.join(own)})")
            out[name] = default
        elif name == "port":
            v = row[name]
            out[name] = v if v == "all" else _value(f"{where}.port", int, v, None)
            if out[name] != "all" and out[name] < 0:
                raise ConfigError(f"{where}.port: must be >= 0 or \"all\" (got {v!r})")
        else:
            out[name] = _value(f"{where}.{name}", t, row[name], choices)
    if kind == "valve_stuck" and out["lane"] < 0:
        raise ConfigError(f"{where}.lane: must be >= 0 (got {out['lane']!r})")
    return out


def parse_faults(value: Any) -> tuple[Fault, ...]:
    """The `[[faults]]` array (a TOML value, or what `config show` printed), checked."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"faults: must be an array of tables [[faults]] with kind, at_s, for_s (got {value!r})")
    return tuple(parse_fault(k, row) for k, row in enumerate(value))


def check_against(faults: tuple[Fault, ...], lanes: int, ports: int) -> None:
    """The keys that depend on the line: a valve's lane and port exist."""
    for k, f in enumerate(faults):
        if f["kind"] != "valve_stuck":
            continue
        if f["lane"] >= lanes:
            raise ConfigError(f"faults[{k}].lane: the line has belt.lanes = {lanes} (got {f['lane']})")
        if f["port"] != "all" and f["port"] >= ports:
            raise ConfigError(f"faults[{k}].port: a lane has {ports} ports (nozzles.grid_rows x grid_cols) "
                              f"(got {f['port']})")
