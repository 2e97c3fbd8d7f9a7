"""`flexsort calibrate`: fit k1, k2, b1 (eqs. 29-31; per belt speed from trials at several) or
eq. (4)'s angle line from measurements, and optionally write them into a configuration."""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from typing import Callable

from foundation.config import load_config
from foundation.errors import ConfigError, UsageError
from host.calibrate import (TRIAL_COLUMNS, CalibrationError, fit_angles, fit_trials_per_speed, remove_table,
                            write_section, write_table)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="fit the model's coefficients (k1, k2, b1 or eq. (4)) from measurements",
        description="Fit k1, k2, b1 of x_r = k1·x0 + k2·x_q + b1 (eqs. 29-31) from a trials CSV with "
                    f"columns {', '.join(TRIAL_COLUMNS)} (other columns are ignored), and print them "
                    "as JSON. Trials at several belt speeds (a speed_mps column, as `flexsort hil trials "
                    "--speed V --speed W` writes) give one fit per speed: the table model.compensation "
                    "(speed_mps, k1, k2, b1), which the planner interpolates linearly in speed and holds at "
                    "its ends. With --angles, fit eq. (4)'s blow-angle line θ = base + slope·(v0 − 1) by "
                    "least squares from a CSV of belt speeds and best angles instead.",
        epilog="examples: flexsort calibrate trials.csv --write config/line.toml\n"
               "          flexsort calibrate --angles table2_angles.csv --angle-column actual_angle_deg",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("trials", nargs="?", metavar="TRIALS.csv", help="measured trials (eqs. 29-31)")
    p.add_argument("--angles", metavar="ANGLES.csv",
                   help="fit eq. (4) from belt speeds and best blow angles instead")
    p.add_argument("--speed-column", default="speed_mps", metavar="NAME",
                   help="--angles: column of belt speeds in m/s (default: speed_mps)")
    p.add_argument("--angle-column", default="angle_deg", metavar="NAME",
                   help="--angles: column of best angles in degrees (default: angle_deg; the paper's "
                        "Table 2 has actual_angle_deg and theoretical_angle_deg)")
    p.add_argument("--pooled", action="store_true",
                   help="one k1, k2, b1 over the trials of every speed (the paper's fit) instead of one per speed")
    p.add_argument("--write", metavar="FILE",
                   help="also put the fit into FILE, keeping the rest of it: k1, k2, b1 into [model] (and any "
                        "[[model.compensation]] removed, so the planner uses them), or the per-speed table as "
                        "[[model.compensation]] (--angles: [nozzles]); FILE must still load as a configuration")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if (args.trials is None) == (args.angles is None):
        raise UsageError("calibrate: give either TRIALS.csv or --angles ANGLES.csv")
    try:
        values: dict
        if args.angles is not None:
            values = fit_angles(args.angles, args.speed_column, args.angle_column)
            section = "nozzles"
        else:
            values = fit_trials_per_speed(args.trials, pooled=args.pooled)
            section = "model"
        values = _rounded(values)
        if args.write:
            check = _loads_as_config(args.write)
            if section == "model" and "compensation" in values:
                write_table(args.write, "model", "compensation", values["compensation"], check=check)
            elif section == "model":
                scalars: dict[str, object] = dict(values)
                if _inherits_table(args.write):
                    scalars["compensation"] = []  # an included file's table would override the scalars
                write_section(args.write, "model", scalars, check=check, drop_table="compensation")
            else:
                write_section(args.write, section, values, check=check)
    except CalibrationError as e:
        hint = ("; choose the columns with --speed-column/--angle-column"
                if args.angles is not None and "missing column" in str(e) else "")
        raise UsageError(f"calibrate: {e}{hint}") from None
    print(json.dumps(values))
    return 0


def _rounded(values: dict) -> dict:
    """Fitted values to 10 significant digits (drops float noise), tables too."""
    def r(v: float) -> float:
        return float(f"{v:.10g}")

    return {k: ([{f: r(x) for f, x in row.items()} for row in v] if isinstance(v, list) else r(v))
            for k, v in values.items()}


def _inherits_table(target: str) -> bool:
    """Whether the configuration `target` has a compensation table after dropping its own."""
    try:
        cfg = load_config(target)
    except ConfigError:
        return False
    if not cfg.model.compensation:
        return False
    text = Path(target).read_text(encoding="utf-8")
    with tempfile.NamedTemporaryFile("w", dir=Path(target).resolve().parent, prefix=".", suffix=".toml",
                                     delete=False, encoding="utf-8") as f:
        f.write(remove_table(text, "model", "compensation"))
    try:
        return bool(load_config(f.name).model.compensation)
    except ConfigError:
        return False
    finally:
        Path(f.name).unlink()


def _loads_as_config(target: str) -> Callable[[Path], None]:
    """A check that the rewritten file (at a temporary path) still loads as a configuration."""
    def check(tmp: Path) -> None:
        try:
            load_config(tmp)
        except ConfigError as e:
            raise ConfigError(f"{str(e).replace(str(tmp), target)} (after writing the fit; "
                              f"{target} is unchanged)") from None

    return check
