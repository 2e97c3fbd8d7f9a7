"""`flexsort hil sweep`: a scenario over a grid of config values × seeds, every cell a full `hil run`,
on this process, a process pool or Dask; sweep.csv, summary.csv, envelope.csv and plots in --out
(README "### Sweeps")."""
from __future__ import annotations

import argparse
import json
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

from foundation.errors import UsageError
from foundation.config import Config
from hil.sweep_exec import Executor, ExecutorSpec, Task, parse_executor
from hil.sweep_spec import Cell, Sweep, base_config, cell_config, cells, check_axes, find_sweep_file, \
    parse_axis, read_sweep_file, threshold
from hil.sweep_store import SEED_COLUMN, WALL_KEYS, RowLog, flatten, write_rows

SPEC_FILE = "sweep.json"


class _AxisAction(argparse.Action):
    """--vary and --values append to one list, so the axes keep the order they were given in."""

    def __call__(self, parser: argparse.ArgumentParser, ns: argparse.Namespace, value: Any,
                 option: str | None = None) -> None:
        ns.axes = [*(ns.axes or []), (self.option_strings[0], value)]


def register(hsub: argparse._SubParsersAction, resolve_scenario: Callable[[str], Path]) -> argparse.ArgumentParser:
    """Add `hil sweep` (its SCENARIO found by the caller's `resolve_scenario`); the caller adds the
    --config/--set and progress options every `hil` action shares."""
    sw = hsub.add_parser(
        "sweep", help="a scenario over a grid of config values × seeds: sweep.csv, summary, envelope, plots",
        description=textwrap.fill(
            "Run SCENARIO once per cell of the grid (every combination of the --vary/--values axes, first axis "
            "outermost) and seed, each a full `hil run`, on this process, a process pool or Dask. Writes into "
            "--out: sweep.csv (one row per cell × seed: the varied keys, the seed, every scalar of `hil run "
            "--json` but the wall-clock two, which go to timing.csv), summary.csv (per cell: mean and worst over "
            "the seeds), envelope.csv (for each value of the first axis, the range of the second where the worst "
            "performance, accuracy and coal ejected keep their thresholds, and what limits it) and the plots "
            "performance.png, accuracy.png, onset_p99.png, envelope.png. Rows are written as cells finish: "
            "--resume after a kill runs only the rest.", 100),
        epilog="examples: flexsort hil sweep latency --out out/latency --executor local:2\n"
               "          flexsort hil sweep paper --vary belt.speed_mps=1.0:1.6:4 \\\n"
               "              --values host.strategy=depth-fixed,flexible --seeds 2 --set sim.duration_s=60 "
               "--out out/speed\n"
               "          flexsort hil sweep vision --out out/vision --executor dask://10.0.0.5:8786\n"
               "          flexsort hil sweep latency --out out/latency --resume",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("scenario", nargs="?", metavar="SCENARIO|SWEEP",
                    help="a sweep file (a path, or a name in config/sweeps/, e.g. latency) or a scenario (a path, "
                         "or a name in config/scenarios/); the options below add to a sweep file's")
    sw.add_argument("--vary", action=_AxisAction, metavar="KEY=START:STOP:N", dest="axes",
                    help="an axis of N evenly spaced values from START to STOP (both included; repeatable)")
    sw.add_argument("--values", action=_AxisAction, metavar="KEY=A,B,C", dest="axes",
                    help="an axis of these values (numbers or names, e.g. host.strategy=nir-fixed,flexible; "
                         "repeatable)")
    sw.add_argument("--seeds", type=int, metavar="N",
                    help="runs per cell: sim.seed of the scenario and the N-1 next (default 1, or the sweep file's)")
    sw.add_argument("--out", metavar="DIR", required=True, help="directory for the CSVs and plots (created)")
    sw.add_argument("--executor", default="local", metavar="EXEC",
                    help="local (this process, default), local:N (N worker processes), dask-local[:N] (a Dask "
                         "LocalCluster of N workers, default one per core), dask://HOST:PORT (a running Dask "
                         "scheduler; needs the dask extra: pip install 'flexsort[dask]')")
    sw.add_argument("--resume", action="store_true",
                    help="finish the sweep in --out: skip every cell × seed already in its sweep.csv")
    sw.add_argument("--performance-min", type=float, metavar="P",
                    help="the envelope's sorting performance threshold (default 0.97)")
    sw.add_argument("--accuracy-min", type=float, metavar="A",
                    help="the envelope's sorting accuracy threshold (default 0.95)")
    sw.add_argument("--coal-ejected-max", type=float, metavar="F",
                    help="the envelope's limit on coal landing in the gangue chute, a fraction of all coal "
                         "(default 0.05)")
    sw.set_defaults(func=lambda args: sweep_command(args, resolve_scenario), axes=[])
    return sw


def build_sweep(args: argparse.Namespace, resolve_scenario: Callable[[str], Path]) -> Sweep:
    """The sweep of the command line: a sweep file's, with the options added."""
    if args.scenario and args.config:
        raise UsageError("hil sweep: give the scenario either as SCENARIO or with --config, not both")
    name = args.scenario or args.config
    file = find_sweep_file(name) if args.scenario else None
    if file is not None:
        sweep = read_sweep_file(file, resolve_scenario)
    else:
        path = resolve_scenario(name) if name else None
        sweep = Sweep(path, path.stem if path else "line")
    sweep.overrides += args.overrides
    sweep.axes += [parse_axis(opt, text) for opt, text in args.axes]
    if args.seeds is not None:
        if args.seeds < 1:
            raise UsageError("hil sweep: --seeds must be >= 1")
        sweep.seeds = args.seeds
    if args.performance_min is not None:
        sweep.performance_min = threshold(args.performance_min, "hil sweep: --performance-min")
    if args.accuracy_min is not None:
        sweep.accuracy_min = threshold(args.accuracy_min, "hil sweep: --accuracy-min")
    if args.coal_ejected_max is not None:
        sweep.coal_ejected_max = threshold(args.coal_ejected_max, "hil sweep: --coal-ejected-max")
    check_axes(sweep)
    return sweep


def sweep_command(args: argparse.Namespace, resolve_scenario: Callable[[str], Path]) -> int:
    sweep = build_sweep(args, resolve_scenario)
    executor = parse_executor(args.executor)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    result = run_sweep(sweep, Path(args.out), executor, resume=args.resume, progress=progress)
    print(result.report())
    return 1 if result.failed else 0


class SweepResult:
    """What a finished (or partly failed) sweep wrote, for the command's report."""

    def __init__(self, sweep: Sweep, out: Path, rows: int, ran: int, failed: list[tuple[Cell, str]],
                 envelope: list[dict], files: list[Path]) -> None:
        self.sweep, self.out, self.rows, self.ran, self.failed = sweep, out, rows, ran, failed
        self.envelope, self.files = envelope, files

    def report(self) -> str:
        s = self.sweep
        lines = [f"{self.rows} runs in {self.out / 'sweep.csv'} ({self.ran} run now); "
                 f"envelope: worst of the seeds with performance >= {s.performance_min:g}, accuracy >= "
                 f"{s.accuracy_min:g}, coal ejected <= {s.coal_ejected_max:g}"]
        scan = s.axes[1] if len(s.axes) > 1 else s.axes[0]
        lead = [a.key for a in s.axes[2:]] + ([s.axes[0].key] if len(s.axes) > 1 else [])
        head = [*lead, f"from {scan.key}", "up to", "then", "limited by"]
        body = [[*(str(r.get(k, "")) for k in lead), _txt(r.get(f"{scan.key}_min"), "none"),
                 _txt(r.get(f"{scan.key}_max"), "-"),
                 _txt(r.get(f"{scan.key}_first_failing"), "-"),
                 _limit(r)] for r in self.envelope]
        widths = [max(len(x) for x in col) for col in zip(head, *body)]
        for row in (head, *body):
            lines.append("  ".join(x.ljust(w) for x, w in zip(row, widths)).rstrip())
        if self.failed:
            lines.append(f"{len(self.failed)} runs failed (failed.csv); --resume runs them again")
        lines.append("wrote: " + ", ".join(p.name for p in self.files))
        return "\n".join(lines)


def _limit(row: dict[str, Any]) -> str:
    """'sorting_accuracy 0.9412': the figures that fell short at the first failing value."""
    if not row.get("limited_by"):
        return "nothing in the range"
    return ", ".join(f"{c} {_txt(row.get(f'{c}_worst_at_failing'), '-')}" if c != "no result" else c
                     for c in row["limited_by"].split(", "))


def _txt(v: Any, empty: str) -> str:
    return empty if v is None or v == "" else (f"{v:.4f}" if isinstance(v, float) else str(v))


def _check_out(sweep: Sweep, out: Path, resume: bool) -> None:
    spec = out / SPEC_FILE
    have_rows = (out / "sweep.csv").exists() and (out / "sweep.csv").stat().st_size > 0
    if not resume:
        if have_rows:
            raise UsageError(f"hil sweep: {out} already holds a sweep (sweep.csv): --resume to finish it, "
                             "or another --out")
        return
    if not spec.exists():
        if have_rows:
            raise UsageError(f"hil sweep: --resume: {out} has a sweep.csv but no {SPEC_FILE}")
        return
    try:
        before = json.loads(spec.read_text(encoding="utf-8"))["identity"]
    except (OSError, ValueError, KeyError, TypeError):
        raise UsageError(f"hil sweep: --resume: cannot read {spec}") from None
    now = sweep.identity()
    for what in ("scenario", "overrides", "axes"):
        if before.get(what) != now[what]:
            raise UsageError(f"hil sweep: --resume: the sweep in {out} has another {what} "
                             f"({before.get(what)} there, {now[what]} now)")


def run_sweep(sweep: Sweep, out: Path, executor: ExecutorSpec, *, resume: bool = False,
              progress: bool = False) -> SweepResult:
    """Run every cell × seed not yet in out/sweep.csv, then write the summary, envelope and plots."""
    base = base_config(sweep)
    grid = cells(sweep, int(base.sim.seed))
    tasks: list[Task] = [(cell_config(sweep, c), sweep.name) for c in grid]  # every cell checked before any runs
    _check_out(sweep, out, resume)
    with Executor(executor) as ex:
        return _sweep_on(ex, sweep, out, base, grid, tasks, resume, progress)


def _sweep_on(ex: Executor, sweep: Sweep, out: Path, base: Config, grid: list[Cell], tasks: list[Task],
              resume: bool, progress: bool) -> SweepResult:
    executor = ex.spec
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"hil sweep: cannot create {out}: {e.strerror or e}") from None
    keys = [a.key for a in sweep.axes] + [SEED_COLUMN]
    log, timing = RowLog(out / "sweep.csv", keys), RowLog(out / "timing.csv", keys)
    if resume:
        log.load()
        timing.load()
        if log.dropped:
            print(f"hil sweep: {log.dropped} half-written row(s) of sweep.csv dropped; their cells run again",
                  file=sys.stderr)
    (out / SPEC_FILE).write_text(json.dumps({
        "identity": sweep.identity(), "axes": {a.key: list(a.values) for a in sweep.axes}, "seeds": sweep.seeds,
        "first_seed": int(base.sim.seed), "executor": str(executor),
        "performance_min": sweep.performance_min, "accuracy_min": sweep.accuracy_min,
        "coal_ejected_max": sweep.coal_ejected_max}, indent=2) + "\n",
        encoding="utf-8")
    order = [(*c.values, str(c.seed)) for c in grid]
    todo = [i for i, k in enumerate(order) if k not in log.rows]
    print(f"hil sweep: {sweep.name}: {len(grid) // sweep.seeds} cells × {sweep.seeds} seed(s) = {len(grid)} runs; "
          f"{len(grid) - len(todo)} already in sweep.csv, {len(todo)} to run on {executor}", file=sys.stderr)
    failed = _run_cells(sweep, grid, tasks, todo, ex, log, timing, progress)
    log.rewrite(order)
    timing.rewrite(order)
    if failed:
        write_rows(out / "failed.csv", [*keys, "error"],
                   [dict(zip(keys, (*c.values, str(c.seed))), error=e) for c, e in failed])
    elif (out / "failed.csv").exists():
        (out / "failed.csv").unlink()
    return _write_results(sweep, out, log, order, len(todo) - len(failed), failed)


def _run_cells(sweep: Sweep, grid: list[Cell], tasks: list[Task], todo: list[int], ex: Executor,
               log: RowLog, timing: RowLog, progress: bool) -> list[tuple[Cell, str]]:
    from tqdm import tqdm

    failed: list[tuple[Cell, str]] = []
    bar = tqdm(total=len(todo), unit="run", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        for j, outcome in ex.run([tasks[i] for i in todo]):
            cell = grid[todo[j]]
            key = dict(zip(log.key_columns, (*cell.values, cell.seed)))
            if outcome.metrics is None:
                failed.append((cell, outcome.error or "failed"))
                msg = f"hil sweep: {cell.label(sweep.axes)} failed ({outcome.worker}): {outcome.error}"
                if progress:
                    bar.write(msg, file=sys.stderr)
                else:
                    print(msg, file=sys.stderr, flush=True)
            else:
                flat = flatten(outcome.metrics)
                log.add({**key, **{k: v for k, v in flat.items() if k not in WALL_KEYS}})
                timing.add({**key, **{k: flat.get(k) for k in WALL_KEYS}, "worker": outcome.worker})
            bar.update(1)
    finally:
        bar.close()
        log.close()
        timing.close()
    return failed


def _write_results(sweep: Sweep, out: Path, log: RowLog, order: list[tuple[str, ...]], ran: int,
                   failed: list[tuple[Cell, str]]) -> SweepResult:
    from hil.sweep_plots import write_plots
    from hil.sweep_summary import envelope_rows, per_cell, summary_rows

    in_grid = [log.rows[k] for k in order if k in log.rows]
    stats = per_cell(sweep, in_grid)
    points = list(dict.fromkeys(k[:-1] for k in order))
    files = [out / "sweep.csv", out / "timing.csv"]
    header, rows = summary_rows(sweep, stats, points)
    write_rows(out / "summary.csv", header, [_texts(r) for r in rows])
    header, env = envelope_rows(sweep, stats)
    write_rows(out / "envelope.csv", header, [_texts(r) for r in env])
    files += [out / "summary.csv", out / "envelope.csv"]
    if failed:
        files.append(out / "failed.csv")
    if stats:
        files += write_plots(sweep, stats, out)
    return SweepResult(sweep, out, len(in_grid), ran, failed, env, files)


def _texts(row: dict[str, Any]) -> dict[str, str]:
    from hil.sweep_store import cell_text

    return {k: cell_text(v) for k, v in row.items()}
