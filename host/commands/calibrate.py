"""`flexsort calibrate`: fit k1, k2, b1 (eqs. 29-31) or eq. (4)'s angle line from measurements."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from host.calibrate import TRIAL_COLUMNS, CalibrationError, fit_angles, fit_trials, write_section
from foundation.errors import UsageError
from foundation.errors import ConfigError
from foundation.config import load_config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="fit the model's coefficients (k1, k2, b1 or eq. (4)) from measurements",
        description="Fit k1, k2, b1 of x_r = k1·x0 + k2·x_q + b1 (eqs. 29-31) from a trials CSV with "
                    f"columns {', '.join(TRIAL_COLUMNS)} (other columns are ignored), and print them "
                    "as JSON. With --angles, fit eq. (4)'s blow-angle line θ = base + slope·(v0 − 1) by "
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
    p.add_argument("--write", metavar="FILE",
                   help="also put the fitted values into FILE's [model] section (--angles: [nozzles]), "
                        "keeping the rest of the file; FILE must still load as a configuration")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if (args.trials is None) == (args.angles is None):
        raise UsageError("calibrate: give either TRIALS.csv or --angles ANGLES.csv")
    try:
        if args.angles is not None:
            values = fit_angles(args.angles, args.speed_column, args.angle_column)
            section = "nozzles"
        else:
            values = fit_trials(args.trials)
            section = "model"
        values = {k: float(f"{v:.10g}") for k, v in values.items()}  # drop float noise
        if args.write:
            write_section(args.write, section, values, check=_loads_as_config(args.write))
    except CalibrationError as e:
        hint = ("; choose the columns with --speed-column/--angle-column"
                if args.angles is not None and "missing column" in str(e) else "")
        raise UsageError(f"calibrate: {e}{hint}") from None
    print(json.dumps(values))
    return 0


def _loads_as_config(target: str):
    """A check that the rewritten file (at a temporary path) still loads as a configuration."""
    def check(tmp: Path) -> None:
        try:
            load_config(tmp)
        except ConfigError as e:
            raise ConfigError(f"{str(e).replace(str(tmp), target)} (after writing the fit; "
                              f"{target} is unchanged)") from None

    return check
