"""`flexsort hil run | compare | trials`: the HIL harness from the command line."""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from foundation.errors import UsageError
from host.commands.args import add_config_args
from foundation.config import REPO_CONFIG, Config, load_config
from host.model import G

from hil.keys import STRATEGIES

SCENARIOS = REPO_CONFIG / "scenarios"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="simulate the whole line (HIL harness): sorting figures, timing, trials",
                       description="The HIL harness: belt, encoder, feed, cameras, host (the real planner), "
                                   "network, PLC (the real function block on the real data block), valves and "
                                   "the flight of every piece, in virtual time.")
    hsub = p.add_subparsers(dest="hil_command", metavar="ACTION", required=True)
    scenario_help = ("scenario TOML (a path, or a name in config/scenarios/, e.g. paper); it includes the line "
                     "config and overrides it")

    run = hsub.add_parser("run", help="one run of a scenario: the metrics table (or JSON), optionally a report",
                          description="Run one scenario and print its metrics: sorting performance and accuracy "
                                      "(as in the paper's Table 5), coal ejected, late plans, blow-onset error, "
                                      "air used, real-time factor.",
                          epilog="examples: flexsort hil run paper\n"
                                 "          flexsort hil run paper --set host.strategy=nir-fixed --json\n"
                                 "          flexsort hil run config/scenarios/belt-2.5.toml --report out/\n"
                                 "          flexsort hil run paper --set sim.duration_s=10 --realtime "
                                 "--listen modbus+tcp://127.0.0.1:0",
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("scenario", nargs="?", metavar="SCENARIO", help=scenario_help)
    add_config_args(run)
    run.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    run.add_argument("--report", metavar="DIR", help="write metrics.json, pieces.csv and plots (PNG) into DIR")
    run.add_argument("--realtime", action="store_true",
                     help="run in wall-clock time against the soft PLC of `flexsort plc emulate` over a real "
                          "protocol (the host's real downloader, S7 or Modbus TCP on loopback)")
    run.add_argument("--listen", metavar="URL",
                     help="with --realtime: where the soft PLC serves (default s7://127.0.0.1:0?db=plc.db_number, "
                          "a free port; or modbus+tcp://127.0.0.1:0?unit=1)")
    _progress_args(run)
    run.set_defaults(func=_run)

    cmp_ = hsub.add_parser("compare", help="the three strategies of the paper's Table 5 on the same feed",
                           description="Run the scenario once per strategy (nir-fixed, depth-fixed, flexible) "
                                       "on the very same pieces, and print them beside the paper's Table 5.",
                           epilog="example: flexsort hil compare paper")
    cmp_.add_argument("scenario", nargs="?", metavar="SCENARIO", help=scenario_help)
    add_config_args(cmp_)
    cmp_.add_argument("--json", action="store_true", help="print one JSON object per strategy (JSON lines)")
    _progress_args(cmp_)
    cmp_.set_defaults(func=_compare)

    tr = hsub.add_parser("trials", help="emulate the paper's Table 3 trials for `flexsort calibrate`",
                         description="Blow single gangue at the given belt speeds (default the paper's 1.0, 1.2, "
                                     "1.4, 1.6 m/s), three postures and three sizes on the emulated rig, planned with "
                                     "the scenario's own coefficients, and write theory and 'measured' distances before "
                                     "and after the blow (columns speed_mps, theory_x0_m, theory_xq_m, actual_x0_m, "
                                     "actual_xq_m, actual_x_m) for `flexsort calibrate`: trials at one speed give "
                                     "k1, k2, b1, at several a [[model.compensation]] table.",
                         epilog="examples: flexsort hil trials paper --out trials.csv && flexsort calibrate trials.csv\n"
                                "          flexsort hil trials my-line.toml --speed 2.2 --out t.csv && "
                                "flexsort calibrate t.csv --write my-line.toml",
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    tr.add_argument("scenario", nargs="?", metavar="SCENARIO", help=scenario_help)
    add_config_args(tr)
    tr.add_argument("--out", metavar="TRIALS.csv", required=True, help="CSV to write ('-': stdout)")
    tr.add_argument("--speed", type=float, action="append", metavar="V",
                    help="belt speed of the trials in m/s (repeat for several; default 1.0 1.2 1.4 1.6)")
    tr.add_argument("--per-cell", type=int, default=3, metavar="N",
                    help="trials per belt speed × posture × size (default 3)")
    tr.set_defaults(func=_trials)

    from hil.sweep import register as register_sweep

    sw = register_sweep(hsub, resolve_scenario)
    add_config_args(sw)
    _progress_args(sw)


def _progress_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--progress", dest="progress", action="store_true", default=None,
                   help="show a progress bar (default: only on a terminal)")
    g.add_argument("--no-progress", dest="progress", action="store_false", help="never show a progress bar")


def resolve_scenario(name: str) -> Path:
    """A path, or a bare name of config/scenarios/ (with or without .toml)."""
    p = Path(name)
    if p.exists():
        return p
    for cand in (SCENARIOS / name, SCENARIOS / f"{name}.toml"):
        if cand.exists():
            return cand
    known = ", ".join(sorted(f.stem for f in SCENARIOS.glob("*.toml")))
    raise UsageError(f"hil: no scenario {name!r} (a file, or one of: {known})")


def scenario_config(args: argparse.Namespace, extra: Sequence[str] = ()) -> tuple[Config, str]:
    if args.scenario and args.config:
        raise UsageError("hil: give the scenario either as SCENARIO or with --config, not both")
    name = args.scenario or args.config
    path = resolve_scenario(name) if name else None
    cfg = load_config(path, [*args.overrides, *extra])
    _note_splitter(cfg)
    return cfg, (path.stem if path else "line")


def _note_splitter(cfg: Config) -> None:
    """Warn when an unblown piece already flies past the splitter (e.g. a faster belt --set on a
    scenario laid out for a slower one): every coal piece would count as ejected."""
    throw = cfg.belt.speed_mps * math.sqrt(2.0 * cfg.geometry.fall_height_m / G)
    if throw >= cfg.bins.gangue_min_m:
        print(f"hil: note: at {cfg.belt.speed_mps:g} m/s an unblown piece lands about {throw:.2f} m out, "
              f"past the splitter bins.gangue_min_m = {cfg.bins.gangue_min_m:g} m: coal will count as "
              "ejected; move bins.gangue_min_m and geometry.target_m out (as config/scenarios/fast-belt.toml does)",
              file=sys.stderr)


def _run(args: argparse.Namespace) -> int:
    from hil.harness import run
    from hil.metrics import metrics, summary

    cfg, name = scenario_config(args)
    trace = 8 if args.report else 0
    if args.listen and not args.realtime:
        raise UsageError("hil run: --listen needs --realtime")
    if args.realtime and cfg.sim.faults:
        raise UsageError("hil run: [[faults]] (sim.faults) run in virtual time only, not with --realtime")
    if args.realtime:
        from hil.realtime import run_realtime

        result = run_realtime(cfg, name, args.listen, progress=args.progress, trace=trace)
    else:
        result = run(cfg, name, progress=args.progress, trace=trace)
    m = metrics(result)
    if args.report:
        from hil.report import write_report

        try:
            files = write_report(result, m, Path(args.report))
        except OSError as e:
            raise UsageError(f"hil: cannot write the report into {args.report}: {e.strerror or e}") from None
    print(json.dumps(m) if args.json else summary(m))
    if args.report and not args.json:
        print(f"report: {', '.join(str(f) for f in files)}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from hil.harness import run
    from hil.metrics import PAPER_TABLE5, metrics

    rows = []
    for strategy in STRATEGIES:
        cfg, name = scenario_config(args, [f"host.strategy={strategy}"])
        m = metrics(run(cfg, name, progress=args.progress))
        rows.append(m)
        if args.json:
            print(json.dumps(m), flush=True)
    if args.json:
        return 0
    head = f"{'strategy':<12} {'gangue':>6} {'performance':>11} {'accuracy':>8} {'coal ej.':>8} {'late':>4} " \
           f"{'air NL':>8} {'onset p99 mm':>12}   paper perf / acc"
    print(f"scenario {rows[0]['scenario']} at {rows[0]['belt_speed_mps']:.2f} m/s, "
          f"{rows[0]['sim_seconds']:.0f} s simulated, seed {cfg.sim.seed}")
    print(head)
    for m in rows:
        p = PAPER_TABLE5.get(m["strategy"])
        ref = f"{p[0]:.4f} / {p[1]:.4f}" if p else "-"
        o = m["blow_onset_error_mm"]["p99"]
        print(f"{m['strategy']:<12} {m['gangue']:>6} {_num(m['sorting_performance']):>11} "
              f"{_num(m['sorting_accuracy']):>8} {m['coal_ejected']:>8} {m['late_plans']:>4} "
              f"{m['air_nl']:>8.0f} {_num(o, 2):>12}   {ref}")
    return 0


def _num(v: float | None, nd: int = 4) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _trials(args: argparse.Namespace) -> int:
    from hil.trials import SPEEDS, trials, write_csv

    if args.per_cell < 1:
        raise UsageError("hil trials: --per-cell must be >= 1")
    for v in args.speed or ():
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"hil trials: --speed must be a belt speed > 0 m/s (got {v})")
    cfg, _ = scenario_config(args)
    speeds = tuple(dict.fromkeys(args.speed)) if args.speed else SPEEDS
    rows = trials(cfg, args.per_cell, speeds)
    if not rows:
        raise UsageError("hil trials: no trial reached a measurement (the jet reached no piece): "
                         "check the target and the mounting")
    if args.out == "-":
        write_csv(rows, sys.stdout)
        return 0
    try:
        write_csv(rows, Path(args.out))
    except OSError as e:
        raise UsageError(f"hil trials: cannot write {args.out}: {e.strerror or e}") from None
    print(f"{len(rows)} trials at {', '.join(f'{v:g}' for v in speeds)} m/s -> {args.out}", file=sys.stderr)
    return 0
