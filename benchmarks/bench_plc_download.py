"""Detection-in to entry-published latency and sustained plans/s into the data block, over S7 and
Modbus TCP on loopback, beside the bare protocol writes of the same bytes (the floor).

The PLC is `flexsort plc emulate` in its own process (the soft PLC takes and fires the entries,
so the ring drains as on a line). Latency: one detection line at a time through the planner
(host.plan_stream.LinePlanner) and the downloader until write_index is acknowledged; floor: the
same entry bytes and publish bytes written with the bare client. Throughput: batches of
detection lines (as one camera frame would bring) planned and downloaded back to back; floor:
the same entry and publish writes of the same sizes.

    .venv/bin/python -m benchmarks.bench_plc_download [--seconds 2] [--batch 64]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path


from foundation.config import load_config
from host.download import Downloader, entry_fields
from host.plan_stream import LinePlanner
from host.planner import Planner
from host.transport import open_transport
from plc_logic.codec import Codec, PlanEntry
from plc_logic.layout import Layout

ROOT = Path(__file__).resolve().parents[1]

CFG = load_config()
LAYOUT = Layout.from_config(CFG)
CODEC = Codec(LAYOUT)


def emulator(listen: str) -> tuple[subprocess.Popen, str]:
    exe = ROOT / ".venv" / "bin" / "flexsort"
    proc = subprocess.Popen([str(exe), "plc", "emulate", "--listen", listen], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    if "listening on " not in line:
        raise SystemExit(f"emulator did not start: {line}{proc.stderr.read()}")
    return proc, line.split("listening on ", 1)[1].strip()


def detection(k: int, encoder: int) -> bytes:
    return json.dumps({"id": k, "class": "gangue", "encoder": encoder, "lane": k % LAYOUT.lanes, "x_m": 1.45,
                       "a_m": 0.08 + 0.001 * (k % 50), "b_m": 0.1, "h_m": 0.06 + 0.001 * (k % 40)}).encode()


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def host_pipeline(dl: Downloader, planner: LinePlanner, lines: list[bytes]) -> int:
    """Detection lines → plans → entries → published; the number published."""
    plans = []
    for out in planner.plan_lines(lines):
        rec = json.loads(out)
        if "fire_pulse" in rec:
            plans.append(entry_fields(rec, LAYOUT.lanes) + (rec["id"],))
    dl.run_batch(plans)
    return len(plans)


def bare_publish(t, entries: list[PlanEntry], wi: int, hb: int) -> None:
    """The same writes the downloader makes, with the bare transport and pre-encoded bytes."""
    per = max(1, t.max_write // LAYOUT.ring.stride)
    for k in range(0, len(entries), per):
        chunk = entries[k:k + per]
        slot = chunk[0].seq % LAYOUT.ring_capacity
        if slot + len(chunk) > LAYOUT.ring_capacity:  # keep it one write per chunk, like the ring
            chunk = chunk[:LAYOUT.ring_capacity - slot]
        t._write(LAYOUT.ring.offset + slot * LAYOUT.ring.stride, CODEC.encode_entries(chunk))
    t._write(LAYOUT.field("write_index").offset, CODEC.host_block.pack(wi, hb))


def run(listen: str, seconds: float, batch: int, samples: int) -> dict:
    proc, url = emulator(listen)
    try:
        t = open_transport(url, CFG.plc.db_number, CFG.plc.timeout_s)
        dl = Downloader(t, LAYOUT, CFG)
        dl.connect()
        planner = LinePlanner(Planner(CFG))
        enc = CODEC.get(t.read(0, CODEC.header_size), "encoder")
        # warm-up
        for k in range(50):
            host_pipeline(dl, planner, [detection(k, enc)])
        # latency, one detection at a time (spaced, so no queueing)
        lat, floor, down = [], [], []
        for k in range(samples):
            line = detection(k, enc + k)
            t0 = time.perf_counter()
            host_pipeline(dl, planner, [line])
            lat.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            dl.run_batch([(k % LAYOUT.lanes, enc, 1, 20000, k)])  # the download alone, plan in hand
            down.append(time.perf_counter() - t0)
            entry = [PlanEntry(dl.write_index, k % LAYOUT.lanes, enc, 1, 20000)]
            t0 = time.perf_counter()
            t._write(LAYOUT.ring_offset(dl.write_index), CODEC.encode_entries(entry))
            t._write(LAYOUT.field("write_index").offset, CODEC.host_block.pack(dl.write_index, dl.heartbeat))
            floor.append(time.perf_counter() - t0)
            time.sleep(0.0005)
        # sustained throughput
        lines = [detection(k, enc) for k in range(batch)]
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            n += host_pipeline(dl, planner, lines)
        rate = n / (time.perf_counter() - t0)
        # floor: the same writes, bare (entries are taken by the PLC meanwhile, as above)
        m, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            ri_off = LAYOUT.field("read_index").offset
            while dl.free() < batch:  # the backpressure wait, bare: re-read read_index
                dl.core.read_index = CODEC.get(t.read(ri_off, 4), "read_index", ri_off)
                time.sleep(0.0005)
            free = dl.free()
            k = min(batch, free)
            entries = [PlanEntry((dl.write_index + i) & 0xFFFFFFFF, i % LAYOUT.lanes, enc, 1, 1000) for i in range(k)]
            wi = (dl.write_index + k) & 0xFFFFFFFF
            dl.core.heartbeat = (dl.core.heartbeat + 1) & 0xFFFFFFFF  # a publish bumps it (the watchdog)
            bare_publish(t, entries, wi, dl.heartbeat)
            dl.core.write_index = wi
            m += k
        floor_rate = m / (time.perf_counter() - t0)
        # the planner alone on the same batches, for the split
        p, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / 2:
            p += len(planner.plan_lines(lines))
        plan_rate = p / (time.perf_counter() - t0)
        dl.close()
        return {"url": url, "lat": lat, "floor": floor, "down": down, "rate": rate, "floor_rate": floor_rate,
                "plan_rate": plan_rate, "max_write": t.max_write}
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="duration of each throughput run (s)")
    ap.add_argument("--batch", type=int, default=64, help="detections per batch in the throughput run")
    ap.add_argument("--samples", type=int, default=1000, help="latency samples per transport")
    args = ap.parse_args()
    rows = []
    for name, listen in (("S7", "s7://127.0.0.1:0?db=100"), ("Modbus TCP", "modbus+tcp://127.0.0.1:0?unit=1")):
        r = run(listen, args.seconds, args.batch, args.samples)
        ms = lambda v: f"{v * 1e3:.3f}"  # noqa: E731
        rows.append((name, "latency p50 (ms)", ms(pct(r["lat"], 0.5)), ms(pct(r["floor"], 0.5)),
                     pct(r["lat"], 0.5) / pct(r["floor"], 0.5)))
        rows.append((name, "latency p99 (ms)", ms(pct(r["lat"], 0.99)), ms(pct(r["floor"], 0.99)),
                     pct(r["lat"], 0.99) / pct(r["floor"], 0.99)))
        rows.append((name, "download only p50/p99 (ms)", f"{ms(pct(r['down'], 0.5))}/{ms(pct(r['down'], 0.99))}",
                     f"{ms(pct(r['floor'], 0.5))}/{ms(pct(r['floor'], 0.99))}", pct(r["down"], 0.5) / pct(r["floor"], 0.5)))
        rows.append((name, f"plans/s (batch {args.batch})", f"{r['rate']:.0f}", f"{r['floor_rate']:.0f}",
                     r["floor_rate"] / r["rate"]))
        rows.append((name, "planner alone, plans/s", f"{r['plan_rate']:.0f}", "-", float("nan")))
        print(f"# {name}: {r['url']}, {r['max_write']} bytes per write, latency n={len(r['lat'])}, "
              f"mean {statistics.mean(r['lat']) * 1e3:.3f} ms", file=sys.stderr)
    print(f"{'transport':<11} {'metric':<27} {'flexsort':>12} {'bare floor':>12} {'ratio':>6}")
    for name, metric, a, b, ratio in rows:
        print(f"{name:<11} {metric:<27} {a:>12} {b:>12} {ratio:>6.2f}")
    print("ratio: flexsort / floor for latency (p50 for the download row), floor / flexsort for plans/s "
          "(1.00 = at the floor)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
