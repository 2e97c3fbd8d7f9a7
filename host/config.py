"""Line configuration: one schema of typed keys, TOML files with `include`, `--set` overrides.

Every key lives in exactly one `Key` of a schema module (this one for the line, plus
`plc_logic.keys`, `host.fusion.keys`, `hil.keys`); README's key table is generated from them.
Values are SI. Errors are `ConfigError` with a one-line message naming the key.
"""
from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Iterable

from foundation.errors import ConfigError
from host.compensation import parse_table

REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"
DEFAULT_CONFIG = REPO_CONFIG / "line.toml"


Check = Callable[[Any], "str | None"]


@dataclass(frozen=True)
class Key:
    """One configuration key: `section.name`, its type, default and documentation."""

    section: str
    name: str
    type: type
    default: Any
    doc: str
    check: Check | None = None
    optional: bool = False  # may be left unset (None)
    parse: Callable[[Any], Any] | None = None  # a structured value (array of tables): its own parser

    @property
    def path(self) -> str:
        return f"{self.section}.{self.name}"


def positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def fraction(v: float) -> str | None:
    return None if 0 <= v <= 1 else "must be within [0, 1]"


def one_of(*choices: str) -> Check:
    def check(v: str) -> str | None:
        return None if v in choices else f"must be one of {', '.join(choices)}"

    return check


LINE_KEYS: list[Key] = [
    Key("belt", "speed_mps", float, 1.4, "belt speed v0 (m/s)", positive),
    Key("belt", "lanes", int, 4, "number of lanes the feeder splits the flow into", positive),
    Key("belt", "lane_width_m", float, 0.30, "width of one lane across the belt (m); lane k spans [k·w, (k+1)·w) from the belt's left edge", positive),
    Key("encoder", "pulses_per_m", float, 10000.0, "belt encoder counts per metre of belt travel", positive),
    Key("geometry", "camera_to_discharge_m", float, 1.5, "belt travel from the camera's view line to the discharge edge (m)", positive),
    Key("geometry", "nozzle_axis_below_belt_m", float, 0.40, "h_q: vertical distance from the belt's top surface down to the nozzle axis (m)", positive),
    Key("geometry", "nozzle_length_m", float, 0.10, "r: length of the nozzle (m), enters the lever of eq. (8)", non_negative),
    Key("geometry", "fall_height_m", float, 1.0, "h_p: total fall height from the belt's top to the landing level (m)", positive),
    Key("geometry", "target_m", float, 0.85, "target horizontal distance x_r of a blown gangue from the discharge edge (m)", positive),
    Key("geometry", "nozzle_x_m", float, 0.1008, "nozzle position downstream of the discharge edge, for eqs. (1)-(3) (m); the default reproduces Table 2's theoretical row", None),
    Key("geometry", "nozzle_y_m", float, 0.2437, "nozzle position below the belt's top, for eqs. (1)-(3) (m)", None),
    Key("nozzles", "angle_deg", float, None, "fixed blow angle θ above horizontal (deg); unset: eq. (4) from the belt speed", None, optional=True),
    Key("nozzles", "angle_base_deg", float, 30.0, "eq. (4): θ at 1 m/s (deg)"),
    Key("nozzles", "angle_slope_deg_per_mps", float, 35.0, "eq. (4): change of θ per m/s of belt speed (deg/(m/s))"),
    Key("nozzles", "bore_m", float, 0.005, "nozzle bore diameter (m); bore area M_q = π·bore²/4", positive),
    Key("nozzles", "pressure_pa", float, 6.0e5, "supply pressure P (Pa, gauge)", positive),
    Key("nozzles", "grid_rows", int, 4, "rows (vertical direction) of one lane's nozzle grid", positive),
    Key("nozzles", "grid_cols", int, 6, "columns (across the belt) of one lane's nozzle grid", positive),
    Key("nozzles", "max_ports", int, 24, "most ports opened for one gangue (≤ grid_rows·grid_cols ≤ 32)", positive),
    Key("nozzles", "min_blow_s", float, 0.005, "shortest blow the valves can make (s)", positive),
    Key("nozzles", "max_blow_s", float, 0.100, "longest blow allowed (s)", positive),
    Key("nozzles", "default_blow_s", float, 0.020, "t_q used to solve the force F* (eq. 26) (s)", positive),
    Key("nozzles", "open_latency_s", float, 0.004, "valve opening latency (coil on → air on) the planner compensates in the fire pulse, to which it adds half of plc.scan_s (the PLC opens at the first scan at or past the pulse) (s)", non_negative),
    Key("nozzles", "close_latency_s", float, 0.003, "valve closing latency (coil off → air off) the planner compensates: it holds the coil for t_q + open_latency_s − close_latency_s − plc.scan_s/2, since the PLC closes at the first scan at or past that time (s)", non_negative),
    Key("material", "gangue_density", float, 1800.0, "ρ: gangue density (kg/m³)", positive),
    Key("material", "volume_factor", float, 0.524, "k_v: volume / bounding-box volume (0.524 = ellipsoid)", positive),
    Key("material", "max_size_m", float, 0.30, "largest plausible box side a, b or h (m); larger is a bad detection", positive),
    Key("model", "k1", float, 0.85, "eq. (28): coefficient of x0", positive),
    Key("model", "k2", float, 0.764, "eq. (28): coefficient of x_q", positive),
    Key("model", "b1", float, 0.00487, "eq. (28): constant (m)"),
    Key("model", "compensation", tuple, (), "eq. (28)'s k1, k2, b1 per belt speed: an array of tables [[model.compensation]] with speed_mps, k1, k2, b1 (what `flexsort calibrate --write` writes from trials at several speeds), interpolated linearly in speed and held at the end rows; with rows it overrides model.k1, k2, b1", parse=parse_table),
]

_TYPE_NAMES = {float: "a number", int: "an integer", bool: "true or false", str: "a string",
               tuple: "an array of tables"}


def _schema_modules() -> list[list[Key]]:
    from hil.keys import KEYS as hil_keys
    from host.fusion.keys import KEYS as fusion_keys
    from plc_logic.keys import KEYS as plc_keys

    return [LINE_KEYS, plc_keys, fusion_keys, hil_keys]


def schema() -> dict[str, Key]:
    """Every known key by its dotted path."""
    keys: dict[str, Key] = {}
    for module in _schema_modules():
        for k in module:
            if k.path in keys:
                raise RuntimeError(f"config key {k.path} defined twice")
            keys[k.path] = k
    return keys


def _coerce(key: Key, value: Any) -> Any:
    """Type a TOML or `--set` value for `key`; ConfigError on a mismatch."""
    if value is None:
        if key.optional:
            return None
        raise ConfigError(f"{key.path}: must be set")
    if key.parse is not None:
        return key.parse(value)
    t = key.type
    if t is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key.path}: must be a number (got {value!r})")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key.path}: must be finite (got {value!r})")
    elif t is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(f"{key.path}: must be an integer (got {value!r})")
    elif t is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key.path}: must be true or false (got {value!r})")
    elif t is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key.path}: must be a string (got {value!r})")
    if key.check is not None:
        problem = key.check(value)
        if problem:
            raise ConfigError(f"{key.path}: {problem} (got {value!r})")
    return value


def parse_set_value(key: Key, text: str) -> Any:
    """Parse the right-hand side of `--set section.key=value` by the key's type."""
    text = text.strip()
    if key.optional and text.lower() in ("", "none", "null", "unset"):
        return None
    if key.parse is not None:  # a structured value: TOML's inline syntax
        try:
            return tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{key.path}: not a TOML value (got {text!r}: {e})") from None
    if key.type is str:
        return text
    if key.type is bool:
        if text.lower() in ("true", "1", "yes", "on"):
            return True
        if text.lower() in ("false", "0", "no", "off"):
            return False
        raise ConfigError(f"{key.path}: must be true or false (got {text!r})")
    try:
        return int(text) if key.type is int else float(text)
    except ValueError:
        raise ConfigError(f"{key.path}: must be {_TYPE_NAMES[key.type]} (got {text!r})") from None


def _read_toml(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, dict[str, Any]]:
    """Read a TOML file, resolving a top-level `include = "other.toml"` (relative to it) first."""
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"{path}: include loop")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    merged: dict[str, dict[str, Any]] = {}
    include = data.pop("include", None)
    if include is not None:
        includes = [include] if isinstance(include, str) else include
        if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
            raise ConfigError(f"{path}: include must be a file name or a list of them")
        for inc in includes:
            for sec, vals in _read_toml(path.parent / inc, seen + (path,)).items():
                merged.setdefault(sec, {}).update(vals)
    for sec, vals in data.items():
        if not isinstance(vals, dict):
            raise ConfigError(f"{path}: {sec}: expected a [section] table, got a value")
        merged.setdefault(sec, {}).update(vals)
    return merged


class Config(SimpleNamespace):
    """Effective configuration: `cfg.belt.speed_mps`; `cfg.get("belt.speed_mps")`."""

    def get(self, path: str) -> Any:
        sec, name = path.split(".", 1)
        return getattr(getattr(self, sec), name)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        return {sec: dict(vars(ns)) for sec, ns in vars(self).items()}

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), indent=2, sort_keys=True)

    def with_values(self, values: dict[str, Any]) -> "Config":
        """A copy with some keys replaced (dotted paths, typed values), re-validated."""
        flat = {f"{s}.{k}": v for s, d in self.as_dict().items() for k, v in d.items()}
        unknown = sorted(set(values) - set(flat))
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown key")
        flat.update(values)
        return _build(flat)


Validator = Callable[[Config], None]
_VALIDATORS: list[Validator] = []


def validator(fn: Validator) -> Validator:
    """Register a cross-key check run on every loaded configuration."""
    _VALIDATORS.append(fn)
    return fn


def _build(flat: dict[str, Any]) -> Config:
    keys = schema()
    sections: dict[str, dict[str, Any]] = {}
    for path, key in keys.items():
        sections.setdefault(key.section, {})[key.name] = _coerce(key, flat.get(path, key.default))
    cfg = Config(**{s: SimpleNamespace(**v) for s, v in sections.items()})
    import host.model  # noqa: F401  (registers the geometry validator)

    for fn in _VALIDATORS:
        fn(cfg)
    return cfg


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """Load `path` (default config/line.toml), apply `section.key=value` overrides, validate."""
    keys = schema()
    flat: dict[str, Any] = {}
    file = Path(path) if path is not None else DEFAULT_CONFIG
    if path is not None or file.exists():
        for sec, vals in _read_toml(file).items():
            for name, value in vals.items():
                p = f"{sec}.{name}"
                if p not in keys:
                    raise ConfigError(f"{p}: unknown key (in {file})")
                flat[p] = _coerce(keys[p], value)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        p, text = item.split("=", 1)
        p = p.strip()
        if p not in keys:
            raise ConfigError(f"{p}: unknown key (in --set)")
        flat[p] = _coerce(keys[p], parse_set_value(keys[p], text))
    return _build(flat)


def keys_markdown() -> str:
    """The README table of every key: path, type, default, meaning."""
    rows = ["| key | type | default | meaning |", "|---|---|---|---|"]
    for k in schema().values():
        default = "unset" if k.default is None else json.dumps(k.default)
        rows.append(f"| `{k.path}` | {'array of tables' if k.parse else k.type.__name__} | {default} | {k.doc} |")
    return "\n".join(rows)
