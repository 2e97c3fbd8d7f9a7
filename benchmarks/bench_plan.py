"""`flexsort plan` throughput and lone-line latency, against a straightforward planner.

Baseline: per line json.loads, checks, the scalar model with scipy's brentq for the force and
for the blow time (tests/reference_planner.py), json.dumps. Both plan the same JSON lines in
this one run. Targets (README "### `flexsort plan`"): `flexsort plan FILE` on 240 000 gangue
lines, start-up included, at least 10x the baseline's lines/s; a lone line written to the stdin
pipe of a running `flexsort plan` answered within 10 ms at the 95th percentile.

    .venv/bin/python benchmarks/bench_plan.py [--lines N] [--mixed] [--baseline-lines N] [--lone N]
"""
from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from flexsort_cli import COMMAND  # noqa: E402
from foundation.config import load_config  # noqa: E402
from host.plan_stream import LinePlanner  # noqa: E402
from host.planner import Planner  # noqa: E402
from reference_planner import RefLine, plan_line  # noqa: E402


PACKAGES = ("foundation", "host", "plc_logic", "hil")


def detections(n: int, seed: int = 1, mixed: bool = True) -> list[str]:
    """n detection lines: 75 % gangue, 20 % coal, 5 % bad lines (not `mixed`: all gangue)."""
    rng = np.random.default_rng(seed)
    out = []
    encoder = 0
    for k in range(n):
        encoder += int(rng.integers(50, 500))
        lane = int(rng.integers(0, 4))
        r = rng.random() if mixed else 0.5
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


@dataclass
class Took:
    """Wall-clock and CPU seconds of one run (CPU time is what counts on a shared machine)."""

    wall: float
    cpu: float


def baseline(lines: list[str]) -> tuple[Took, list[str]]:
    cfg = load_config()
    ref = RefLine.from_config(cfg)
    t, c = time.perf_counter(), time.process_time()
    out = [plan_line(ref, line, cfg.belt.lanes, cfg.material.max_size_m) for line in lines]
    return Took(time.perf_counter() - t, time.process_time() - c), out


def flexsort_file(path: str, out_path: str) -> Took:
    """`flexsort plan FILE > out_path`; its wall time and the CPU time of the process."""
    with open(out_path, "wb") as out:
        t = time.perf_counter()
        proc = subprocess.Popen(COMMAND + ["plan", path], stdout=out, cwd=ROOT)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    assert proc.returncode == 0, proc.returncode
    return Took(wall, usage.ru_utime + usage.ru_stime)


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
    ap.add_argument("--lines", type=int, default=240_000, help="lines for flexsort plan")
    ap.add_argument("--mixed", action="store_true",
                    help="75%% gangue, 20%% coal, 5%% bad lines (default: all gangue, as the target)")
    ap.add_argument("--baseline-lines", type=int, default=6000, help="lines for the baseline")
    ap.add_argument("--lone", type=int, default=200, help="lone lines for the latency")
    ap.add_argument("--rounds", type=int, default=12, help="interleaved rounds of baseline and planner")
    args = ap.parse_args()

    lines = detections(args.lines, mixed=args.mixed)
    load = os.getloadavg()[0]
    # 1. the same work in this process, the baseline and LinePlanner alternately on slices of
    # the same lines, so that other work on the machine hits both alike
    base = mem = Took(0.0, 0.0)
    n_base = n_mem = 0
    cfg = load_config()
    planner = LinePlanner(Planner(cfg))
    raw = [line.encode() for line in lines]
    step_b, step_m = args.baseline_lines // args.rounds, len(lines) // args.rounds
    for r in range(args.rounds):
        took, base_out = baseline(lines[r * step_b:(r + 1) * step_b])
        base = Took(base.wall + took.wall, base.cpu + took.cpu)
        n_base += step_b
        t, c = time.perf_counter(), time.process_time()
        for k in range(r * step_m, (r + 1) * step_m, 16384):
            planner.plan_lines(raw[k:min(k + 16384, (r + 1) * step_m)])
        mem = Took(mem.wall + time.perf_counter() - t, mem.cpu + time.process_time() - c)
        n_mem += step_m
    # 2. the real command over a file (median of 3), and its start-up alone, its modules
    # byte-compiled first as an installed package's are (PYTHONDONTWRITEBYTECODE may be set)
    subprocess.run([sys.executable, "-m", "compileall", "-q", *PACKAGES], cwd=ROOT, check=True)
    with tempfile.TemporaryDirectory() as tmp:
        path, out_path = os.path.join(tmp, "in.jsonl"), os.path.join(tmp, "out.jsonl")
        with open(path, "w") as f:
            f.write("\n".join(lines) + "\n")
        runs = sorted((flexsort_file(path, out_path) for _ in range(3)), key=lambda t: t.wall)
        cli = runs[1]
        empty = sorted((flexsort_file(os.devnull, os.devnull) for _ in range(3)), key=lambda t: t.wall)[1]
        out = open(out_path, "rb").read()
    n_out = out.count(b"\n")
    assert n_out == len(lines), (n_out, len(lines))

    # both planned the same lines the same way (the baseline's last slice)
    first = (args.rounds - 1) * step_b
    mine = out.decode().splitlines()[first:first + step_b]
    for a, b in zip(mine, base_out):
        pa, pb = json.loads(a), json.loads(b)
        if "predicted_x_m" in pb:
            assert abs(pa["predicted_x_m"] - pb["predicted_x_m"]) <= 1e-5 * abs(pb["predicted_x_m"])
            assert pa["ports"] == pb["ports"] and abs(pa["fire_pulse"] - pb["fire_pulse"]) <= 1
        else:
            assert ("error" in pa) == ("error" in pb) and pa.get("id") == pb.get("id")

    net = Took(max(cli.wall - empty.wall, 1e-9), max(cli.cpu - empty.cpu, 1e-9))
    rate = {name: (n / t.wall, n / t.cpu) for name, n, t in (
        ("base", n_base, base), ("mem", n_mem, mem), ("cli", len(lines), cli), ("net", len(lines), net))}
    mix = "75% gangue, 20% coal, 5% bad" if args.mixed else "all gangue"
    print(f"{len(lines)} detection lines ({mix}); baseline on {n_base} of them; "
          f"load average {load:.2f} at start on {os.cpu_count()} cores")
    print(f"{'':50}{'wall lines/s':>13}{'ratio':>8}{'CPU lines/s':>13}{'ratio':>8}")
    for name, label in (("base", "baseline: per-line json + scipy brentq"),
                        ("mem", "LinePlanner in process (interleaved with it)"),
                        ("cli", "flexsort plan FILE, subprocess, with start-up"),
                        ("net", f"flexsort plan FILE, start-up ({empty.wall * 1e3:.0f} ms) excluded")):
        w, c = rate[name]
        print(f"{label:50}{w:13,.0f}{w / rate['base'][0]:7.1f}x{c:13,.0f}{c / rate['base'][1]:7.1f}x")

    lone = detections(args.lone + 5, seed=2, mixed=args.mixed)
    lat = sorted(lone_line_latency(COMMAND + ["plan"], lone))
    floor = sorted(lone_line_latency(["cat"], lone))

    def pct(v: list[float], p: float) -> float:
        return v[min(len(v) - 1, int(round(p / 100 * (len(v) - 1))))] * 1e3

    print(f"lone line latency, flexsort plan: median {statistics.median(lat) * 1e3:.2f} ms, "
          f"p95 {pct(lat, 95):.2f} ms, p99 {pct(lat, 99):.2f} ms, max {lat[-1] * 1e3:.2f} ms "
          f"over {len(lat)} lines (target: p95 <= 10 ms)")
    print(f"lone line latency, cat (pipe floor): median {statistics.median(floor) * 1e3:.2f} ms, "
          f"p95 {pct(floor, 95):.2f} ms, p99 {pct(floor, 99):.2f} ms")
    for name, label in (("mem", "in process"), ("cli", "flexsort plan with start-up")):
        ratio = rate[name][1] / rate["base"][1]
        print(f"{label}: {ratio:.1f}x the baseline in CPU time ({'meets' if ratio >= 10 else 'SHORT OF'} 10x)")
    print(f"lone-line p95 {pct(lat, 95):.2f} ms ({'meets' if pct(lat, 95) <= 10 else 'SHORT OF'} <= 10 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
