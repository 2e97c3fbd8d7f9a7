"""Soak: `flexsort plc download --wait` into `flexsort plc emulate` through the fault proxy of the
tests, at 5x the paper's gangue feed, with random faults (cut, delay, stall past the watchdog,
replayed stale publish, PLC restart), and every plan accounted for: one fate line per plan,
none unaccounted, none fired twice. A fault-free run of the same feed in the same invocation is
the baseline.

    .venv/bin/python benchmarks/bench_faults_soak.py [--seconds 600] [--baseline 60] [--protocol s7|modbus]
"""
from __future__ import annotations

import argparse
import json
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the fault proxy lives with the tests

from fault_proxy import FaultProxy, modbus_write_at, s7_write_at  # noqa: E402

from foundation.config import load_config  # noqa: E402
from host.transport import open_transport  # noqa: E402
from plc_logic.layout import Layout  # noqa: E402

CFG = load_config(ROOT / "config" / "scenarios" / "paper.toml")
LAYOUT = Layout.from_config(CFG)
RATE = CFG.belt.speed_mps * CFG.encoder.pulses_per_m
PAPER_PLANS_PER_S = CFG.belt.lanes * CFG.feeder.rate_per_lane_hz * CFG.feeder.gangue_fraction
LEAD_S = CFG.geometry.camera_to_discharge_m / CFG.belt.speed_mps - CFG.vision.latency_s
COMMAND = [str(ROOT / ".venv" / "bin" / "flexsort")]
URL = {"s7": "s7://127.0.0.1:{port}?db=100", "modbus": "modbus+tcp://127.0.0.1:{port}?unit=1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Plc:
    """`plc emulate` on a fixed port; restartable with the belt's counter going on."""

    def __init__(self, protocol: str) -> None:
        self.protocol, self.port = protocol, free_port()
        self.url = URL[protocol].format(port=self.port)
        self.records: list[dict[str, Any]] = []
        self.t0 = time.monotonic()
        self.enc0 = 0
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self.start()

    def start(self) -> None:
        enc = self.enc0 + round((time.monotonic() - self.t0) * RATE)
        self.proc = subprocess.Popen(COMMAND + ["plc", "emulate", "--listen", self.url, "--duration", "100000",
                                                "--encoder-start", str(enc)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        line = self.proc.stderr.readline()
        assert "listening on" in line, line
        self._out = threading.Thread(target=self._read, args=(self.proc,), daemon=True)
        self._out.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            self.records.append(json.loads(line))

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.communicate(timeout=20)
            self._out.join(timeout=5)
            self.proc = None

    def restart(self, down_s: float) -> None:
        self.stop()
        time.sleep(down_s)
        self.restarts += 1
        self.start()

    def encoder(self) -> int:
        with open_transport(self.url) as t:
            return int.from_bytes(t.read(LAYOUT.field("encoder").offset, 4), "big", signed=True)


def run(protocol: str, seconds: float, faults: bool, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    plc = Plc(protocol)
    proxy = FaultProxy(("127.0.0.1", plc.port), protocol)
    wi = LAYOUT.field("write_index").offset
    proxy.capture(s7_write_at(wi) if protocol == "s7" else modbus_write_at(wi // 2))
    down = subprocess.Popen(COMMAND + ["plc", "download", "--plc", URL[protocol].format(port=proxy.port), "--wait",
                                       "--wait-timeout", "60", "-"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    enc0, t0 = plc.encoder(), time.monotonic()
    plc.enc0, plc.t0 = enc0, t0
    injected: Counter = Counter()
    stop = threading.Event()

    def inject() -> None:
        while not stop.wait(rng.uniform(3.0, 8.0)):
            kind = rng.choice(["cut", "delay", "stall", "replay", "restart"])
            injected[kind] += 1
            if kind == "cut":
                proxy.cut_after(1)
            elif kind == "delay":
                proxy.delay_s = rng.uniform(0.02, 0.2)
                stop.wait(2.0)
                proxy.delay_s = 0.0
            elif kind == "stall":
                proxy.stall(rng.uniform(0.3, 2.0))
            elif kind == "replay" and len(proxy.captured) >= 2:
                proxy.replay(proxy.captured[-2])
            elif kind == "restart":
                plc.restart(rng.uniform(0.2, 1.0))

    injector = threading.Thread(target=inject, daemon=True)
    if faults:
        injector.start()
    sent, k = [], 0
    period = 1.0 / (5 * PAPER_PLANS_PER_S)
    while time.monotonic() - t0 < seconds:
        now = time.monotonic() - t0
        pulse = enc0 + round((now + LEAD_S) * RATE)
        rec = {"id": f"s{k}", "class": "gangue", "lane": k % LAYOUT.lanes, "fire_pulse": pulse,
               "port_mask": 1 << (k % 12), "blow_s": 0.008}
        down.stdin.write(json.dumps(rec) + "\n")
        down.stdin.flush()
        sent.append(rec["id"])
        k += 1
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))
    stop.set()
    injector.join(timeout=10) if faults else None
    stdout, stderr = down.communicate(timeout=180)
    proxy.close()
    time.sleep(0.2)
    plc.stop()
    lines = [json.loads(x) for x in stdout.splitlines()]
    per_id = Counter(o["id"] for o in lines)
    fate = Counter(o.get("reason", o["outcome"]) if o["outcome"] == "lost" else o["outcome"] for o in lines)
    opened = Counter((r["lane"], r["fire_pulse"]) for r in plc.records if "not_fired" not in r["flags"])
    return {"plans": len(sent), "fates": dict(fate), "unaccounted": len(set(sent) - set(per_id)),
            "duplicated_lines": sum(n > 1 for n in per_id.values()), "fired_twice": sum(n > 1 for n in opened.values()),
            "resent": stderr.count("resending id"), "faults": dict(injected), "restarts": plc.restarts,
            "exit": down.returncode, "traceback": "Traceback" in stderr,
            "fired_fraction": fate.get("fired", 0) / max(1, len(sent))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="length of the soak (s, default 600)")
    ap.add_argument("--baseline", type=float, default=60.0, help="length of the fault-free baseline (s, default 60)")
    ap.add_argument("--protocol", choices=("s7", "modbus"), default="s7")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    print(f"# feed: {5 * PAPER_PLANS_PER_S:.1f} plans/s (5x the paper's {PAPER_PLANS_PER_S:.1f}), lead {LEAD_S:.2f} s, "
          f"{args.protocol}", flush=True)
    base = run(args.protocol, args.baseline, False, args.seed)
    soak = run(args.protocol, args.seconds, True, args.seed)
    rows = ["plans", "fired_fraction", "unaccounted", "duplicated_lines", "fired_twice", "resent", "restarts", "exit",
            "traceback"]
    print(f"{'metric':<18} {'baseline':>12} {'faults':>12}")
    for r in rows:
        fmt = (lambda v: f"{v:.4f}") if r == "fired_fraction" else str
        print(f"{r:<18} {fmt(base[r]):>12} {fmt(soak[r]):>12}")
    print(f"fates (baseline): {json.dumps(base['fates'])}")
    print(f"fates (faults):   {json.dumps(soak['fates'])}")
    print(f"faults injected:  {json.dumps(soak['faults'])}")
    ok = all(x["unaccounted"] == 0 and x["duplicated_lines"] == 0 and x["fired_twice"] == 0 and not x["traceback"]
             for x in (base, soak))
    print("every plan accounted for, none fired twice" if ok else "ACCOUNTING FAILED")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
