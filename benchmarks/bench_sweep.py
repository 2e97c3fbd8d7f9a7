"""`flexsort hil sweep` throughput: cells per hour on one process (the baseline), a local process
pool of 2 (`local:2`) and a Dask LocalCluster of 2 (`dask-local:2`), side by side in one run, on
the same grid; each executor's wall time includes starting its workers. Checks that the three
sweep.csv files are the same bytes.

    .venv/bin/python -m benchmarks.bench_sweep [--duration-s 30] [--seeds 2] [--repeat 2]

Also the time to start and stop each executor's workers alone, and the machine's load average
(the wall-clock ratios mean little on a machine other jobs load). The grid: paper, valves.open_latency_s 4-6 ms (3) × belt.speed_mps 1.3-1.5 (3) × seeds; with
`--repeat` the executors take turns (one, local:2, dask-local:2, one, ...) and the median counts.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import tempfile
import time
from pathlib import Path

from hil.sweep import run_sweep
from hil.sweep_exec import Executor, parse_executor
from hil.sweep_spec import Sweep, parse_range

PAPER = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "paper.toml"
EXECUTORS = ("local", "local:2", "dask-local:2")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=30.0, help="simulated feed of each run (default 30)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()

    sweep = Sweep(PAPER, "paper", overrides=[f"sim.duration_s={args.duration_s}"], seeds=args.seeds,
                  axes=[parse_range("valves.open_latency_s", "0.004:0.006:3"),
                        parse_range("belt.speed_mps", "1.3:1.5:3")])
    runs = 9 * args.seeds
    walls: dict[str, list[float]] = {e: [] for e in EXECUTORS}
    starts: dict[str, list[float]] = {e: [] for e in EXECUTORS}
    csvs: dict[str, bytes] = {}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for e in EXECUTORS:
                t = time.perf_counter()
                with contextlib.redirect_stderr(io.StringIO()), Executor(parse_executor(e)):
                    pass  # starting (and stopping) the workers alone: the pool starts them on first use
                starts[e].append(time.perf_counter() - t)
                out = Path(tmp) / f"{e.replace(':', '_')}-{r}"
                t = time.perf_counter()
                with contextlib.redirect_stderr(io.StringIO()):
                    result = run_sweep(sweep, out, parse_executor(e))
                walls[e].append(time.perf_counter() - t)
                assert not result.failed, result.failed
                csvs.setdefault(e, (out / "sweep.csv").read_bytes())
                assert (out / "sweep.csv").read_bytes() == csvs[e]
    same = len(set(csvs.values())) == 1
    base = statistics.median(walls["local"])
    print(f"grid: paper, 3 valve latencies × 3 belt speeds × {args.seeds} seeds = {runs} runs of "
          f"{args.duration_s:g} s simulated; median of {args.repeat} (wall includes starting the workers)")
    print(f"load average (1 min) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, "
          f"on {os.cpu_count()} cores")
    print(f"{'executor':<14} {'wall s (each)':<22} {'median s':>9} {'cells/hour':>11} {'× one process':>14} "
          f"{'start+stop s':>13}")
    for e in EXECUTORS:
        m = statistics.median(walls[e])
        each = ", ".join(f"{w:.1f}" for w in walls[e])
        print(f"{e:<14} {each:<22} {m:>9.1f} {runs / m * 3600:>11.0f} {base / m:>14.2f} "
              f"{statistics.median(starts[e]):>13.1f}")
    print(f"sweep.csv identical on all three: {same}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
