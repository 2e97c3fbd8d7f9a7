"""Fitting the model's empirical coefficients from measurements.

- eqs. (29)-(31): k1, k2, b1 of the compensated distance x_r = k1·x0 + k2·x_q + b1 (eq. 28)
  from trials (theoretical and actual throws before/after the blow, actual total distance), one
  set per belt speed when the trials hold a `speed_mps` column with several speeds (the table
  `[[model.compensation]]` of `host.compensation`);
- eq. (4): the blow-angle line θ = base + slope·(v0 − 1) by least squares from (speed, angle).

Bad CSVs raise `CalibrationError` with one line naming the file, line and column. `write_section`
puts values into one `[section]` of a TOML file and `write_table` an array of tables
`[[section.name]]`, each leaving everything else in it as it was.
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
                     f: np.ndarray, affine: bool = False) -> dict[str, float]:
    """Eqs. (29)-(31): k1 = mean(C/A), k2 = mean(D/B), b1 = mean(f − k1·A − k2·B), with A, B the
    theoretical and C, D the actual throws before and after the blow, f the actual distance.
    `affine` (beyond the paper): C ≈ k1·A + x0_offset_m by least squares instead of the ratio, when
    the trials' A spread (a mounting or angle the model does not know makes the actual entry into
    the jet depend on the piece's height differently than x0 does), b1 = mean(f − k1·A − x0_offset_m − k2·B)."""
    k1, b0 = float(np.mean(C / A)), 0.0
    if affine and len(A) >= 3 and float(np.std(A)) > 1e-4:
        slope, icpt = np.polyfit(A, C, 1)
        if slope > 0:
            k1, b0 = float(slope), float(icpt)
    k2 = float(np.mean(D / B))
    b1 = float(np.mean(f - k1 * A - b0 - k2 * B))
    return {"k1": k1, "k2": k2, "b1": b1, "x0_offset_m": b0}


SPEED_COLUMN = "speed_mps"


def _header(path: str | Path) -> list[str]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            for row in csv.reader(f):
                if any(c.strip() for c in row):
                    return [c.strip() for c in row]
    except (OSError, UnicodeDecodeError, csv.Error):
        pass  # read_columns names the problem
    return []


def fit_trials_per_speed(path: str | Path, pooled: bool = False) -> dict[str, object]:
    """From a trials CSV: {"k1", "k2", "b1"} when its trials are at one belt speed (or it has no
    `speed_mps` column, or `pooled`: one fit over all, as the paper's eqs. 29-31), else
    {"compensation": [{"speed_mps", "k1", "k2", "b1"}, ...]} with one fit per speed, in
    increasing speed."""
    with_speed = SPEED_COLUMN in _header(path) and not pooled
    cols = TRIAL_COLUMNS + ((SPEED_COLUMN,) if with_speed else ())
    c = read_columns(path, cols, positive=("theory_x0_m", "theory_xq_m") + ((SPEED_COLUMN,) if with_speed else ()))
    speeds = np.unique(c[SPEED_COLUMN]) if with_speed else np.zeros(1)
    fits = []
    for v in speeds:
        sel = c[SPEED_COLUMN] == v if with_speed else np.ones(len(c["theory_x0_m"]), dtype=bool)
        fit = fit_compensation(c["theory_x0_m"][sel], c["theory_xq_m"][sel], c["actual_x0_m"][sel],
                               c["actual_xq_m"][sel], c["actual_x_m"][sel], affine=not pooled)
        fits.append({SPEED_COLUMN: float(v), **fit})
    if len(fits) == 1:
        return {k: fits[0][k] for k in ("k1", "k2", "b1", "x0_offset_m")}
    return {"compensation": fits}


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


def _format(value: object) -> str:
    if isinstance(value, (list, tuple)) and not value:
        return "[]"
    return repr(float(value))  # type: ignore[arg-type]


def update_section(text: str, section: str, values: dict[str, object]) -> str:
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


def remove_table(text: str, section: str, name: str) -> str:
    """`text` without its `[[section.name]]` blocks and without a one-line `name = ...` in
    `[section]`."""
    out: list[str] = []
    current: str | None = None
    for line in text.splitlines(keepends=True):
        head = re.match(r"^\s*\[\[\s*([^\[\]]+?)\s*\]\]\s*(#.*)?$", line)
        if head:
            current = "[[" + head.group(1) + "]]"
        elif (m := _HEADER.match(line)):
            current = m.group(1)
        if current == f"[[{section}.{name}]]":
            continue
        if current == section and re.match(rf"^\s*{re.escape(name)}\s*=", line):
            continue
        out.append(line)
    return "".join(out)


def update_table(text: str, section: str, name: str, rows: list[dict[str, float]]) -> str:
    """`text` with `[[section.name]]` replaced by `rows` (appended at the end)."""
    text = remove_table(text, section, name).rstrip("\n")
    blocks = "".join(f"\n[[{section}.{name}]]\n" + "".join(f"{k} = {_format(v)}\n" for k, v in r.items())
                     for r in rows)
    return (text + "\n" if text else "") + blocks


def write_table(path: str | Path, section: str, name: str, rows: list[dict[str, float]],
                check: Callable[[Path], None] | None = None) -> None:
    """Put `rows` as the array of tables `[[section.name]]` of the TOML file `path` (created when
    missing), replacing the old one and keeping the rest; checked as `write_section` does."""
    def edit(old: str) -> str:
        new = update_table(old, section, name, rows)
        try:
            parsed = tomllib.loads(new).get(section, {}).get(name)
        except tomllib.TOMLDecodeError:
            parsed = None
        if parsed != [{k: float(v) for k, v in r.items()} for r in rows]:
            raise CalibrationError(f"{path}: cannot write [[{section}.{name}]]: [{section}] is written in a form "
                                   "this command does not edit (dotted keys or an inline table?)")
        return new

    _rewrite(Path(path), edit, check)


def write_section(path: str | Path, section: str, values: dict[str, object],
                  check: Callable[[Path], None] | None = None, drop_table: str | None = None) -> None:
    """Put `values` into `[section]` of the TOML file `path` (created when missing), keeping the
    rest of it (`drop_table`: also remove that `[[section.drop_table]]`). The new file must parse
    to exactly these values and pass `check(path_of_new_file)` (e.g. loading it as a
    configuration) before it replaces the old one."""
    def edit(old: str) -> str:
        if drop_table:
            old = remove_table(old, section, drop_table)
        new = update_section(old, section, values)
        try:
            parsed = tomllib.loads(new).get(section, {})
        except tomllib.TOMLDecodeError:
            parsed = {}
        want = {k: (list(v) if isinstance(v, (list, tuple)) else float(v)) for k, v in values.items()}  # type: ignore[arg-type]
        if not isinstance(parsed, dict) or any(parsed.get(k) != v for k, v in want.items()):
            raise CalibrationError(f"{path}: cannot update [{section}]: its keys are written in a form "
                                   "this command does not edit (dotted keys or an inline table?)")
        return new

    _rewrite(Path(path), edit, check)


def _rewrite(path: Path, edit: Callable[[str], str], check: Callable[[Path], None] | None) -> None:
    """Replace the TOML file `path` by edit(its text), atomically, once `check` passes on the new one."""
    try:
        old = path.read_text(encoding="utf-8") if path.exists() else ""
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(f"{path}: cannot read: {e}") from None
    try:
        tomllib.loads(old)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"{path}: not valid TOML: {e}") from None
    new = edit(old)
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
