"""Configuration machinery: typed sections, TOML files with `include`, `--set` overrides.

Each part declares its sections where it lives (`host.keys`, `plc_logic.keys`,
`host.fusion.keys`, `hil.keys`) as frozen dataclasses decorated with `@section("name")`, one
`key(default, doc, check)` a field; the parts join through the `flexsort.config` entry points
of pyproject.toml, so this module names none of them at run time. `Config` lists every section
for the type checker only, so `cfg.belt.speed_mps` is a float to mypy. Values are SI. Every
error is a `ConfigError` with a one-line message naming the key (README, Configuration).
"""
from __future__ import annotations

import dataclasses
import functools
import importlib
import json
import math
import tomllib
import typing
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, TypeVar, dataclass_transform

from foundation.errors import ConfigError

if TYPE_CHECKING:
    from hil.keys import Bins, Feeder, HostSim, Network, Plant, Sim, Valves, Vision
    from host.fusion.keys import DepthCamera, Fusion
    from host.keys import Belt, Encoder, Geometry, Material, ModelCoefficients, Nozzles
    from plc_logic.keys import Plc

__all__ = ["Config", "ConfigError", "Key", "DEFAULT_CONFIG", "REPO_CONFIG", "key", "section", "validator",
           "load_config", "schema", "keys_markdown", "positive", "non_negative", "fraction", "one_of"]

REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"
DEFAULT_CONFIG = REPO_CONFIG / "line.toml"
ENTRY_POINTS = "flexsort.config"  # group naming the modules that declare sections

Check = Callable[[Any], "str | None"]
T = TypeVar("T")
S = TypeVar("S")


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


def between(lo: float, hi: float) -> Check:
    def check(v: float) -> str | None:
        return None if lo <= v <= hi else f"must be within [{lo}, {hi}]"

    return check


def key(default: T, doc: str, check: Check | None = None, parse: Callable[[Any], Any] | None = None,
        table: str | None = None) -> T:
    """One key of a section: its default, its documentation and an optional value check.

    `parse`: a structured value (an array of tables) has its own parser, given the TOML value
    (or the `--set` value in TOML's inline syntax), raising ConfigError. `table`: the key is
    written in a file as the top-level array of tables `[[table]]` (as well as under its section)."""
    field: T = dataclasses.field(default=default, metadata={"doc": doc, "check": check, "parse": parse,
                                                            "table": table})
    return field


@dataclass_transform(frozen_default=True, field_specifiers=(key,))
def section(name: str) -> Callable[[type[S]], type[S]]:
    """Make a class a frozen dataclass section `[name]` and register it."""

    def wrap(cls: type[S]) -> type[S]:
        dc = dataclass(frozen=True)(cls)
        dc.__section__ = name  # type: ignore[attr-defined]
        if name in _SECTIONS and _SECTIONS[name] is not dc:
            raise RuntimeError(f"config section [{name}] declared twice")
        _SECTIONS[name] = dc
        return dc

    return wrap


_SECTIONS: dict[str, type] = {}


@dataclass(frozen=True)
class Key:
    """One configuration key as the schema sees it: `section.name`, type, default, documentation."""

    section: str
    name: str
    type: type
    default: Any
    doc: str
    check: Check | None = None
    optional: bool = False  # may be left unset (None)
    parse: Callable[[Any], Any] | None = None  # a structured value (array of tables): its own parser
    table: str | None = None  # also written as the top-level array of tables [[table]]

    @property
    def path(self) -> str:
        return f"{self.section}.{self.name}"


_TYPE_NAMES = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
TABLES = "[[]]"  # _read_toml's entry of the top-level arrays of tables, by name


@functools.cache
def _load_parts() -> None:
    """Import every module that declares sections (once); their decorators register them."""
    for ep in sorted(entry_points(group=ENTRY_POINTS), key=lambda e: e.name):
        importlib.import_module(ep.value)


def _keys_of(cls: type) -> list[Key]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        args = typing.get_args(t)
        optional = type(None) in args
        base = next(a for a in args if a is not type(None)) if optional else t
        out.append(Key(cls.__section__, f.name, base, f.default, f.metadata["doc"],  # type: ignore[attr-defined]
                       f.metadata["check"], optional, f.metadata.get("parse"), f.metadata.get("table")))
    return out


def schema() -> dict[str, Key]:
    """Every known key by its dotted path, sections in alphabetical order."""
    _load_parts()
    keys: dict[str, Key] = {}
    for name in sorted(_SECTIONS):
        for k in _keys_of(_SECTIONS[name]):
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
        if isinstance(vals, list) and all(isinstance(v, dict) for v in vals):  # [[name]]: see TABLES
            merged.setdefault(TABLES, {})[sec] = vals
            continue
        if not isinstance(vals, dict):
            raise ConfigError(f"{path}: {sec}: expected a [section] table, got a value")
        merged.setdefault(sec, {}).update(vals)
    return merged


class Config:
    """Effective configuration: `cfg.belt.speed_mps` (typed); `cfg.get("belt.speed_mps")`.

    Immutable: `with_values` makes a re-validated copy."""

    if TYPE_CHECKING:
        belt: Belt
        encoder: Encoder
        geometry: Geometry
        nozzles: Nozzles
        material: Material
        model: ModelCoefficients
        plc: Plc
        depth_camera: DepthCamera
        fusion: Fusion
        sim: Sim
        host: HostSim
        feeder: Feeder
        vision: Vision
        network: Network
        valves: Valves
        plant: Plant
        bins: Bins

    def __init__(self, sections: dict[str, Any]):
        for name, value in sections.items():
            object.__setattr__(self, name, value)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("a Config is immutable: use with_values()")

    def __getattr__(self, name: str) -> Any:  # a section of a part that is not installed
        raise AttributeError(f"no config section [{name}]")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Config) and self.as_dict() == other.as_dict()

    def __repr__(self) -> str:
        return f"Config({', '.join(vars(self))})"

    def get(self, path: str) -> Any:
        sec, name = path.split(".", 1)
        return getattr(getattr(self, sec), name)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        return {sec: dataclasses.asdict(value) for sec, value in vars(self).items()}

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), indent=2, sort_keys=True)

    def with_values(self, values: dict[str, Any]) -> Config:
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
    for path, k in keys.items():
        sections.setdefault(k.section, {})[k.name] = _coerce(k, flat.get(path, k.default))
    cfg = Config({s: _SECTIONS[s](**v) for s, v in sections.items()})
    for fn in _VALIDATORS:
        fn(cfg)
    return cfg


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """Load `path` (default config/line.toml), apply `section.key=value` overrides, validate."""
    keys = schema()
    flat: dict[str, Any] = {}
    file = Path(path) if path is not None else DEFAULT_CONFIG
    if path is not None or file.exists():
        tables = {k.table: k.path for k in keys.values() if k.table}
        for sec, vals in _read_toml(file).items():
            for name, value in vals.items():
                p = f"{sec}.{name}"
                if sec == TABLES:
                    if name not in tables:
                        raise ConfigError(f"[[{name}]]: unknown array of tables (in {file})")
                    p = tables[name]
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
        kind = "array of tables" if k.parse is not None else k.type.__name__
        rows.append(f"| `{k.path}` | {kind} | {default} | {k.doc} |")
    return "\n".join(rows)
