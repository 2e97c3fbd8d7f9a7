"""What a sweep is: a scenario, fixed overrides, the axes (keys and their values), the seeds; read
from the command line or from a sweep file (config/sweeps/*.toml), expanded into cells.

A value is kept as the text `--set` would take, so a cell is the same whether it came from a range,
a list or a file, and `sweep.csv` holds exactly what was run (README "### Sweeps").
"""
from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foundation.errors import ConfigError, UsageError
from foundation.config import REPO_CONFIG, Config, load_config, schema

SWEEPS = REPO_CONFIG / "sweeps"
SEED_KEY = "sim.seed"


@dataclass(frozen=True)
class Axis:
    """One varied key and its values (as `--set` texts), in the order they are swept."""

    key: str
    values: tuple[str, ...]

    def numeric(self) -> list[float] | None:
        """The values as numbers, or None when one is not a number (a strategy, a flag)."""
        try:
            return [float(v) for v in self.values]
        except ValueError:
            return None


@dataclass
class Sweep:
    """Everything that decides the cells (and so the rows of sweep.csv)."""

    scenario: Path | None  # None: config/line.toml alone
    name: str
    overrides: list[str] = field(default_factory=list)
    axes: list[Axis] = field(default_factory=list)
    seeds: int = 1
    performance_min: float = 0.97
    accuracy_min: float = 0.95
    coal_ejected_max: float = 0.05  # coal landing in the gangue chute, a fraction of all coal

    def identity(self) -> dict[str, Any]:
        """What must not change between a sweep and its `--resume` (values and seeds may grow)."""
        return {"scenario": str(self.scenario.resolve()) if self.scenario else None,
                "overrides": list(self.overrides), "axes": [a.key for a in self.axes]}


@dataclass(frozen=True)
class Cell:
    """One point of the grid with one seed: the unit of work, one full `hil run`."""

    index: int  # position in the grid (axis by axis, first outermost; seeds innermost)
    values: tuple[str, ...]  # one per axis
    seed: int

    def overrides(self, axes: list[Axis]) -> list[str]:
        return [f"{a.key}={v}" for a, v in zip(axes, self.values)] + [f"{SEED_KEY}={self.seed}"]

    def label(self, axes: list[Axis]) -> str:
        return " ".join(f"{a.key}={v}" for a, v in zip(axes, self.values)) + f" seed {self.seed}"


def _number_text(v: float, integer: bool) -> str:
    if integer:
        return str(int(round(v)))
    text = f"{v:.10g}"
    return text if any(c in text for c in ".en") else f"{text}.0"


def parse_range(key: str, spec: str) -> Axis:
    """`KEY=START:STOP:N`: N values from START to STOP, both included, evenly spaced."""
    k = _known_key(key, "--vary")
    parts = spec.split(":")
    if len(parts) != 3:
        raise UsageError(f"hil sweep: --vary {key}={spec}: expected START:STOP:N")
    try:
        start, stop = float(parts[0]), float(parts[1])
        n = int(parts[2])
    except ValueError:
        raise UsageError(f"hil sweep: --vary {key}={spec}: START and STOP must be numbers, N an integer") from None
    if n < 1:
        raise UsageError(f"hil sweep: --vary {key}={spec}: N must be >= 1")
    if k.type not in (int, float):
        raise UsageError(f"hil sweep: --vary {key}: the key is not a number; give its values with --values")
    vals = [start] if n == 1 else [start + (stop - start) * i / (n - 1) for i in range(n)]
    if k.type is int and any(abs(v - round(v)) > 1e-9 for v in vals):
        raise UsageError(f"hil sweep: --vary {key}={spec}: {key} is an integer and the steps are not")
    return _axis(key, [_number_text(v, k.type is int) for v in vals])


def parse_values(key: str, spec: str) -> Axis:
    """`KEY=A,B,C`: these values, in this order."""
    _known_key(key, "--values")
    vals = [v.strip() for v in spec.split(",")]
    if not spec.strip() or any(not v for v in vals):
        raise UsageError(f"hil sweep: --values {key}={spec}: expected A,B,C (no empty value)")
    return _axis(key, vals)


def parse_axis(option: str, text: str) -> Axis:
    """One `--vary` or `--values` argument."""
    if "=" not in text:
        raise UsageError(f"hil sweep: {option} {text!r}: expected KEY=" +
                         ("START:STOP:N" if option == "--vary" else "A,B,C"))
    key, spec = (s.strip() for s in text.split("=", 1))
    return parse_range(key, spec) if option == "--vary" else parse_values(key, spec)


def _axis(key: str, values: list[str]) -> Axis:
    if len(set(values)) != len(values):
        raise UsageError(f"hil sweep: {key}: a value is given twice ({', '.join(values)})")
    return Axis(key, tuple(values))


def _known_key(key: str, option: str) -> Any:
    k = schema().get(key)
    if k is None:
        raise UsageError(f"hil sweep: {option} {key}: unknown key (see `flexsort config`)")
    if key == SEED_KEY:
        raise UsageError(f"hil sweep: {option} {SEED_KEY}: give the number of seeds with --seeds")
    return k


def is_sweep_file(path: Path) -> bool:
    """A sweep file names its scenario and axes; a scenario has config sections."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return "axis" in data or "scenario" in data


def find_sweep_file(name: str) -> Path | None:
    """A path to a sweep file, or a bare name of config/sweeps/; None: not a sweep file."""
    p = Path(name)
    for cand in (p, SWEEPS / name, SWEEPS / f"{name}.toml"):
        if cand.is_file() and is_sweep_file(cand):
            return cand
    return None


def read_sweep_file(path: Path, resolve_scenario: Any) -> Sweep:
    """A sweep file:

        scenario = "latency-mismatch"      # a scenario name or a path relative to this file
        seeds = 3
        set = ["sim.duration_s=60"]        # fixed overrides
        performance_min = 0.97             # the envelope's thresholds (optional)
        accuracy_min = 0.95
        coal_ejected_max = 0.05
        [[axis]]
        key = "valves.open_latency_s"
        range = [0.004, 0.008, 5]          # START, STOP, N (or: values = [...])
    """
    where = f"hil sweep: {path}"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"{where}: cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{where}: not valid TOML: {e}") from None
    unknown = sorted(set(data) - {"scenario", "seeds", "set", "axis", "performance_min", "accuracy_min",
                                 "coal_ejected_max"})
    if unknown:
        raise UsageError(f"{where}: unknown entry {unknown[0]!r} (scenario, seeds, set, axis, "
                         "performance_min, accuracy_min, coal_ejected_max)")
    scen = data.get("scenario")
    scenario: Path | None = None
    if scen is not None:
        if not isinstance(scen, str):
            raise UsageError(f"{where}: scenario must be a name or a path")
        rel = path.parent / scen
        scenario = rel if rel.is_file() else resolve_scenario(scen)
    sets = data.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        raise UsageError(f'{where}: set must be a list of "section.key=value"')
    sweep = Sweep(scenario, scenario.stem if scenario else "line", list(sets))
    axes = data.get("axis", [])
    if not isinstance(axes, list):
        raise UsageError(f"{where}: axis must be [[axis]] tables")
    for i, a in enumerate(axes, 1):
        if not isinstance(a, dict) or not isinstance(a.get("key"), str) or ("range" in a) == ("values" in a):
            raise UsageError(f"{where}: axis {i}: needs key and either range = [START, STOP, N] or values = [...]")
        if "range" in a:
            r = a["range"]
            if not isinstance(r, list) or len(r) != 3:
                raise UsageError(f"{where}: axis {i} ({a['key']}): range = [START, STOP, N]")
            sweep.axes.append(parse_range(a["key"], ":".join(str(x) for x in r)))
        else:
            v = a["values"]
            if not isinstance(v, list) or not v:
                raise UsageError(f"{where}: axis {i} ({a['key']}): values = [A, B, ...]")
            sweep.axes.append(parse_values(a["key"], ",".join(_toml_text(x) for x in v)))
    for name in ("seeds",):
        if name in data:
            sweep.seeds = _positive_int(data[name], f"{where}: seeds")
    for name in ("performance_min", "accuracy_min", "coal_ejected_max"):
        if name in data:
            setattr(sweep, name, threshold(data[name], f"{where}: {name}"))
    return sweep


def _toml_text(x: Any) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    return str(x)


def _positive_int(v: Any, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise UsageError(f"{what}: must be an integer >= 1 (got {v!r})")
    return v


def threshold(v: Any, what: str) -> float:
    """A performance or accuracy threshold: a fraction."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise UsageError(f"{what}: must be a number within [0, 1] (got {v!r})") from None
    if not 0.0 <= f <= 1.0:
        raise UsageError(f"{what}: must be within [0, 1] (got {v!r})")
    return f


def check_axes(sweep: Sweep) -> None:
    keys = [a.key for a in sweep.axes]
    if not keys:
        raise UsageError("hil sweep: nothing to vary: give --vary KEY=START:STOP:N or --values KEY=A,B,C "
                         "(or a sweep file with [[axis]] tables)")
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup:
        raise UsageError(f"hil sweep: {dup} is varied twice")
    fixed = {o.split("=", 1)[0].strip() for o in sweep.overrides}
    clash = next((k for k in keys if k in fixed), None)
    if clash:
        raise UsageError(f"hil sweep: {clash} is both varied and set with --set")
    if SEED_KEY in fixed:
        raise UsageError(f"hil sweep: --set {SEED_KEY}: the seeds are sim.seed of the scenario and the next "
                         "ones; give their number with --seeds")


def cells(sweep: Sweep, base_seed: int) -> list[Cell]:
    """The grid, first axis outermost, seeds innermost: base_seed, base_seed + 1, ..."""
    out: list[Cell] = []
    for values in itertools.product(*(a.values for a in sweep.axes)):
        for s in range(sweep.seeds):
            out.append(Cell(len(out), tuple(values), base_seed + s))
    return out


def base_config(sweep: Sweep) -> Config:
    try:
        return load_config(sweep.scenario, sweep.overrides)
    except ConfigError as e:
        raise UsageError(f"hil sweep: {e}") from None


def cell_config(sweep: Sweep, cell: Cell) -> Config:
    """The configuration of one cell: the scenario, the fixed overrides, then the cell's values."""
    try:
        return load_config(sweep.scenario, [*sweep.overrides, *cell.overrides(sweep.axes)])
    except ConfigError as e:
        raise UsageError(f"hil sweep: cell {cell.label(sweep.axes)}: {e}") from None
