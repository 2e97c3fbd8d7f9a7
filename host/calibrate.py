"""Fitting the model's empirical coefficients from measurements.

- eqs. (29)-(31): k1, k2, b1 of the compensated distance x_r = k1·x0 + k2·x_q + b1 (eq. 28)
  from trials (theoretical and actual throws before/after the blow, actual total distance);
- eq. (4): the blow-angle line θ = base + slope·(v0 − 1) by least squares from (speed, angle).

Bad CSVs raise `CalibrationError` with one line naming the file, line and column. `write_section`
puts values into one `[section]` of a TOML file and leaves everything else in it as it was.
"""
from __future__ import annotations

import csv
import math
import os
import re
import tempfile
import tomllib
from pathlib import Path
from typing import Callable

import numpy as np

TRIAL_COLUMNS = ("theory_x0_m", "theory_xq_m", "actual_x0_m", "actual_xq_m", "actual_x_m")


class CalibrationError(ValueError):
    """A bad input file or one that cannot be fitted; the message is one line."""


def read_columns(path: str | Path, columns: tuple[str, ...],
                 positive: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """The named numeric columns of a CSV file (other columns are ignored). Every value must be
    a finite number, those in `positive` > 0."""
    name = str(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise CalibrationError(f"{name}: no such file") from None
    except UnicodeDecodeError:
        raise CalibrationError(f"{name}: not a UTF-8 text file") from None
    except (OSError, csv.Error) as e:
        raise CalibrationError(f"{name}: cannot read: {e}") from None
    lines = [(k + 1, r) for k, r in enumerate(rows) if any(c.strip() for c in r)]
    if not lines:
        raise CalibrationError(f"{name}: empty file (expected a header line with {', '.join(columns)})")
    _, header = lines[0]
    header = [c.strip() for c in header]
    index = {}
    for col in columns:
        if col not in header:
            raise CalibrationError(f"{name}: missing column {col!r} (the header has {', '.join(header)})")
        index[col] = header.index(col)
    data: dict[str, list[float]] = {c: [] for c in columns}
    for line_no, row in lines[1:]:
        if len(row) != len(header):
            raise CalibrationError(f"{name}: line {line_no}: {len(row)} fields, the header has {len(header)}")
        for col, i in index.items():
            text = row[i].strip()
            try:
                value = float(text)
            except ValueError:
                raise CalibrationError(f"{name}: line {line_no}: column {col}: {text!r} is not a number") from None
            if not math.isfinite(value):
                raise CalibrationError(f"{name}: line {line_no}: column {col}: {text!r} is not finite")
            if col in positive and value <= 0:
                raise CalibrationError(f"{name}: line {line_no}: column {col}: {text!r} must be > 0")
            data[col].append(value)
    if not data[columns[0]]:
        raise CalibrationError(f"{name}: no data lines below the header")
    return {c: np.array(v) for c, v in data.items()}


def fit_compensation(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                     f: np.ndarray) -> dict[str, float]:
    """Eqs. (29)-(31): k1 = mean(C/A), k2 = mean(D/B), b1 = mean(f − k1·A − k2·B), with A, B the
    theoretical and C, D the actual throws before and after the blow, f the actual distance."""
    k1 = float(np.mean(C / A))
    k2 = float(np.mean(D / B))
    b1 = float(np.mean(f - k1 * A - k2 * B))
    return {"k1": k1, "k2": k2, "b1": b1}


def fit_trials(path: str | Path) -> dict[str, float]:
    """k1, k2, b1 from a trials CSV (columns TRIAL_COLUMNS; other columns allowed)."""
    c = read_columns(path, TRIAL_COLUMNS, positive=("theory_x0_m", "theory_xq_m"))
    return fit_compensation(c["theory_x0_m"], c["theory_xq_m"], c["actual_x0_m"],
                            c["actual_xq_m"], c["actual_x_m"])


def fit_angle_line(speed: np.ndarray, angle: np.ndarray) -> dict[str, float]:
    """Eq. (4)'s coefficients by least squares: θ ≈ base + slope·(v0 − 1)."""
    if len(np.unique(speed)) < 2:
        raise CalibrationError("eq. (4) fit needs angles at two or more different belt speeds")
    slope, base = np.polyfit(speed - 1.0, angle, 1)
    return {"angle_base_deg": float(base), "angle_slope_deg_per_mps": float(slope)}


def fit_angles(path: str | Path, speed_column: str = "speed_mps",
               angle_column: str = "angle_deg") -> dict[str, float]:
    """Eq. (4)'s coefficients from a CSV of belt speeds and measured best angles."""
    c = read_columns(path, (speed_column, angle_column), positive=(speed_column,))
    try:
        return fit_angle_line(c[speed_column], c[angle_column])
    except CalibrationError as e:
        raise CalibrationError(f"{path}: {e}") from None


# -- writing into a config file ----------------------------------------------------------------

_HEADER = re.compile(r"^\s*\[\s*([^\[\]]+?)\s*\]\s*(#.*)?$")
_KEY_LINE = re.compile(r"^\s*[A-Za-z0-9_\-]+\s*=")


def _format(value: float) -> str:
    return repr(float(value))


def update_section(text: str, section: str, values: dict[str, float]) -> str:
    """`text` (TOML) with `section.key = value` set for every item of `values`: an existing
    `key = ...` line in `[section]` keeps its place and trailing comment; missing keys go after
    the section's last key; a missing section is appended. Everything else is left as it was."""
    lines = text.splitlines(keepends=True)
    start = next((k for k, line in enumerate(lines)
                  if (m := _HEADER.match(line)) and m.group(1) == section), None)
    todo = dict(values)
    if start is None:
        if text and not text.endswith("\n"):
            text += "\n"
        body = "".join(f"{key} = {_format(v)}\n" for key, v in todo.items())
        return text + ("\n" if text.strip() else "") + f"[{section}]\n" + body
    end = next((k for k in range(start + 1, len(lines)) if lines[k].lstrip().startswith("[")), len(lines))
    last_key = start
    for k in range(start + 1, end):
        for key in list(todo):
            m = re.match(rf"^(\s*{re.escape(key)}\s*=\s*)([^#\r\n]*?)(\s*#[^\r\n]*)?(\r?\n)?$", lines[k])
            if m:
                lines[k] = m.group(1) + _format(todo.pop(key)) + (m.group(3) or "") + (m.group(4) or "")
                break
        if _KEY_LINE.match(lines[k]):
            last_key = k
    if todo:
        if not lines[last_key].endswith("\n"):
            lines[last_key] += "\n"
        lines.insert(last_key + 1, "".join(f"{key} = {_format(v)}\n" for key, v in todo.items()))
    return "".join(lines)


def write_section(path: str | Path, section: str, values: dict[str, float],
                  check: Callable[[Path], None] | None = None) -> None:
    """Put `values` into `[section]` of the TOML file `path` (created when missing), keeping the
    rest of it. The new file must parse to exactly these values and pass `check(path_of_new_file)`
    (e.g. loading it as a configuration) before it replaces the old one."""
    path = Path(path)
    try:
        old = path.read_text(encoding="utf-8") if path.exists() else ""
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(f"{path}: cannot read: {e}") from None
    try:
        tomllib.loads(old)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"{path}: not valid TOML: {e}") from None
    new = update_section(old, section, values)
    try:
        parsed = tomllib.loads(new).get(section, {})
    except tomllib.TOMLDecodeError:
        parsed = {}
    if not isinstance(parsed, dict) or any(parsed.get(k) != float(v) for k, v in values.items()):
        raise CalibrationError(f"{path}: cannot update [{section}]: its keys are written in a form "
                               "this command does not edit (dotted keys or an inline table?)")
    directory = path.resolve().parent
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".toml")
    except OSError as e:
        raise CalibrationError(f"{path}: cannot write: {e.strerror or e}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        if check is not None:
            check(Path(tmp))
        if path.exists():
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except OSError as e:
        os.unlink(tmp)
        raise CalibrationError(f"{path}: cannot write: {e.strerror or e}") from None
    except BaseException:
        os.unlink(tmp)
        raise
