"""`flexsort angle`: the blow angle in use and the theoretical optimum of eqs. (1)-(3)."""
from __future__ import annotations

import argparse
import json
import math

from foundation.errors import UsageError
from host.commands.args import add_config_args, config_from_args
from foundation.errors import ConfigError
from foundation.config import Config
from host.model import blow_angle_deg, optimum_angle_deg


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "angle", help="the blow angle in use and the theoretical optimum (eqs. 1-4)",
        description="Print the blow angle the planner uses (nozzles.angle_deg, or eq. (4) from the belt "
                    "speed) and the theoretical optimum of eqs. (1)-(3): the angle of the shortest line "
                    "from the nozzle (geometry.nozzle_x_m downstream of the discharge edge, "
                    "geometry.nozzle_y_m below the belt top) to the free-flight parabola.",
        epilog="example: flexsort angle --speed 1.0 --speed 1.2 --speed 1.4 --speed 1.6")
    add_config_args(p)
    p.add_argument("--speed", type=float, action="append", metavar="V",
                   help="belt speed in m/s (repeatable; default: belt.speed_mps)")
    p.add_argument("--json", action="store_true", help="one JSON object per speed instead of a table")
    p.set_defaults(func=run)


def angles(cfg: Config, v0: float) -> dict:
    """The angle in use and the theoretical optimum at belt speed v0 (optimum None, with the
    reason, when the nozzle does not lie below the trajectory)."""
    if not (math.isfinite(v0) and v0 > 0):
        raise UsageError(f"angle: --speed must be a positive number of m/s (got {v0})")
    try:
        in_use = blow_angle_deg(cfg, v0)
    except ConfigError as e:
        raise UsageError(f"angle: at {v0} m/s: {e}") from None
    source = "nozzles.angle_deg" if cfg.nozzles.angle_deg is not None else "eq. (4)"
    geo = cfg.geometry
    rec = {"speed_mps": v0, "angle_deg": in_use, "angle_source": source,
           "optimum_deg": None, "nozzle_x_m": geo.nozzle_x_m, "nozzle_y_m": geo.nozzle_y_m}
    try:
        rec["optimum_deg"] = optimum_angle_deg(v0, geo.nozzle_x_m, geo.nozzle_y_m)
    except ValueError as e:
        rec["optimum_note"] = str(e)
    return rec


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    speeds = args.speed or [cfg.belt.speed_mps]
    recs = [angles(cfg, v) for v in speeds]
    if args.json:
        for rec in recs:
            print(json.dumps(rec))
        return 0
    geo = cfg.geometry
    print(f"nozzle at x = {geo.nozzle_x_m} m downstream of the discharge edge, "
          f"y = {geo.nozzle_y_m} m below the belt top")
    print(f"{'speed m/s':>9}  {'in use deg':>10}  {'source':<17}  optimum deg (eqs. 1-3)")
    for rec in recs:
        opt = "-" if rec["optimum_deg"] is None else f"{rec['optimum_deg']:.2f}"
        print(f"{rec['speed_mps']:>9.2f}  {rec['angle_deg']:>10.2f}  {rec['angle_source']:<17}  {opt}")
    for rec in recs:
        if "optimum_note" in rec:
            print(f"note: {rec['optimum_note']}")
    return 0
