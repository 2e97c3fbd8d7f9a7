"""`flexsort plan` throughput and lone-line latency, against a straightforward planner.

Baseline: per line json.loads, checks, the scalar model with scipy's brentq for the force and
for the blow time (tests/reference_planner.py), json.dumps. Both plan the same JSON lines in
this one run. Targets (issue 2): at least 10x the baseline's lines/s; a lone line written to a
running `flexsort plan` answered in under 10 ms.

    .venv/bin/python benchmarks/bench_plan.py [--lines N] [--baseline-lines N] [--lone N]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from flexsort_cli import COMMAND  # noqa: E402
from host.config import load_config  # noqa: E402
from host.plan_stream import LinePlanner  # noqa: E402
from host.planner import Planner  # noqa: E402
from reference_planner import RefLine, plan_line  # noqa: E402


def detections(n: int, seed: int = 1) -> list[str]:
    """n detection lines: 75 % gangue, 20 % coal, 5 % bad lines."""
    rng = np.random.default_rng(seed)
    out = []
    encoder = 0
    for k in range(n):
        encoder += int(rng.integers(50, 500))
        lane = int(rng.integers(0, 4))
        r = rng.random()
        if r < 0.20:
            out.append(json.dumps({"id": k, "class": "coal", "encoder": encoder, "lane": lane,
                                   "x_m": 0.0, "a_m": 0.1, "b_m": 0.1, "h_m": 0.1}))
            continue
        a, b, h = (round(float(v), 4) for v in rng.uniform(0.05, 0.2, 3))
        d = {"id": k, "class": "gangue", "encoder": encoder, "lane": lane,
             "x_m": round(float(rng.uniform(-0.1, 0.1)), 4), "a_m": a, "b_m": b, "h_m": h}
        if r > 0.95:
            d["a_m"] = -a  # a bad line
        out.append(json.dumps(d))
    return out


def baseline(lines: list[str]) -> tuple[float, list[str]]:
    cfg = load_config()
    ref = RefLine.from_config(cfg)
    t = time.perf_counter()
    out = [plan_line(ref, line, cfg.belt.lanes, cfg.material.max_size_m) for line in lines]
    return time.perf_counter() - t, out


def flexsort_file(path: str) -> tuple[float, bytes]:
    t = time.perf_counter()
    proc = subprocess.run(COMMAND + ["plan", path], capture_output=True, cwd=ROOT, check=True)
    return time.perf_counter() - t, proc.stdout


def in_process(lines: list[str]) -> float:
    planner = LinePlanner(Planner(load_config()))
    raw = [line.encode() for line in lines]
    t = time.perf_counter()
    for k in range(0, len(raw), 1 << 14):
        planner.plan_lines(raw[k:k + (1 << 14)])
    return time.perf_counter() - t


def lone_line_latency(cmd: list[str], lines: list[str], warmup: int = 5) -> list[float]:
    """Seconds from writing one line to the stdin pipe of a running `cmd` to reading its answer."""
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=ROOT, bufsize=0)
    out = proc.stdout.fileno()
    times = []
    try:
        for k, line in enumerate(lines):
            data = (line + "\n").encode()
            t = time.perf_counter()
            os.write(proc.stdin.fileno(), data)
            got = b""
            while not got.endswith(b"\n"):
                if not select.select([out], [], [], 10)[0]:
                    raise RuntimeError(f"{' '.join(cmd)}: no answer within 10 s")
                got += os.read(out, 65536)
            if k >= warmup:
                times.append(time.perf_counter() - t)
            time.sleep(0.002)  # one line at a time, as from a camera
    finally:
        proc.stdin.close()
        proc.wait(10)
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=200_000, help="lines for flexsort plan")
    ap.add_argument("--baseline-lines", type=int, default=4000, help="lines for the baseline")
    ap.add_argument("--lone", type=int, default=50, help="lone lines for the latency")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best of each is shown)")
    args = ap.parse_args()

    lines = detections(args.lines)
    few = lines[: args.baseline_lines]
    with tempfile.NamedTemporaryFile("w", suffix=".jsonl", delete=False) as f:
        f.write("\n".join(lines) + "\n")
        path = f.name
    load = os.getloadavg()[0]
    try:
        # interleaved rounds, best of each: other work on the machine hits both alike
        t_cli = t_base = t_mem = empty = math.inf
        for _ in range(args.rounds):
            empty = min(empty, flexsort_file(os.devnull)[0])
            t, out = flexsort_file(path)
            t_cli = min(t_cli, t)
            t, base_out = baseline(few)
            t_base = min(t_base, t)
            t_mem = min(t_mem, in_process(lines))
    finally:
        os.unlink(path)
    n_out = out.count(b"\n")
    assert n_out == len(lines), (n_out, len(lines))

    # both planned the same lines the same way (spot check of the first baseline lines)
    mine = out.decode().splitlines()[: len(few)]
    for a, b in zip(mine, base_out):
        pa, pb = json.loads(a), json.loads(b)
        if "predicted_x_m" in pb:
            assert abs(pa["predicted_x_m"] - pb["predicted_x_m"]) <= 1e-5 * abs(pb["predicted_x_m"])
            assert pa["ports"] == pb["ports"] and abs(pa["fire_pulse"] - pb["fire_pulse"]) <= 1
        else:
            assert ("error" in pa) == ("error" in pb) and pa.get("id") == pb.get("id")

    base_rate = len(few) / t_base
    cli_rate = len(lines) / t_cli
    cli_net = len(lines) / max(t_cli - empty, 1e-9)
    mem_rate = len(lines) / t_mem
    print(f"lines: flexsort {len(lines)}, baseline {len(few)} (75% gangue, 20% coal, 5% bad); "
          f"best of {args.rounds} interleaved rounds; load average at start {load:.2f} on {os.cpu_count()} cores")
    print(f"baseline (per-line json + scipy brentq)      {base_rate:12,.0f} lines/s")
    print(f"flexsort plan FILE (subprocess, with start)  {cli_rate:12,.0f} lines/s   "
          f"ratio {cli_rate / base_rate:6.1f}x  (target >= 10x)")
    print(f"flexsort plan FILE (start-up {empty * 1e3:.0f} ms excluded) {cli_net:12,.0f} lines/s   "
          f"ratio {cli_net / base_rate:6.1f}x")
    print(f"LinePlanner in process                       {mem_rate:12,.0f} lines/s   "
          f"ratio {mem_rate / base_rate:6.1f}x")

    lone = detections(args.lone + 5, seed=2)
    lat = sorted(lone_line_latency(COMMAND + ["plan"], lone))
    floor = sorted(lone_line_latency(["cat"], lone))

    def pct(v: list[float], p: float) -> float:
        return v[min(len(v) - 1, int(round(p / 100 * (len(v) - 1))))] * 1e3

    print(f"lone line latency, flexsort plan: median {statistics.median(lat) * 1e3:.2f} ms, "
          f"p99 {pct(lat, 99):.2f} ms, max {lat[-1] * 1e3:.2f} ms over {len(lat)} lines (target < 10 ms)")
    print(f"lone line latency, cat (pipe floor): median {statistics.median(floor) * 1e3:.2f} ms, "
          f"p99 {pct(floor, 99):.2f} ms")
    ok = cli_rate / base_rate >= 10 and pct(lat, 99) < 10
    print("targets met" if ok else "TARGETS NOT MET")
    return 0


if __name__ == "__main__":
    sys.exit(main())
