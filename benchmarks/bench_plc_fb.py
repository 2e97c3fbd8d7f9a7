"""Cost of one scan of the reference function block (plc_logic.function_block), idle and busy,
beside the floor of a scan: reading the host block and writing the PLC state block of the image
with the same struct calls and nothing else, measured in the same run.

    .venv/bin/python -m benchmarks.bench_plc_fb [--scans 200000]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time


from foundation.config import load_config
from plc_logic.codec import Codec, PlanEntry
from plc_logic.function_block import FunctionBlock
from plc_logic.layout import Layout

CFG = load_config()
LAYOUT = Layout.from_config(CFG)
CODEC = Codec(LAYOUT)


def floor(scans: int) -> float:
    image = CODEC.new_image()
    host, hoff = CODEC.host_block, CODEC.host_offset
    state, soff = CODEC.plc_state, CODEC.plc_state_offset
    values = [0] * len(CODEC.plc_state_names)
    t0 = time.perf_counter()
    for k in range(scans):
        host.unpack_from(image, hoff)
        values[4] = k
        state.pack_into(image, soff, *values)
    return (time.perf_counter() - t0) / scans


def idle(scans: int) -> float:
    image, fb = CODEC.new_image(), FunctionBlock(LAYOUT, CFG)
    fb.scan(image, 0, 0)
    CODEC.set(image, "host_heartbeat", 1)
    t0 = time.perf_counter()
    for k in range(1, scans + 1):
        fb.scan(image, 1000 * k % 400_000, 14 * k)  # heartbeat seen once, watchdog never reached
    return (time.perf_counter() - t0) / scans


def busy(scans: int) -> tuple[float, int]:
    """Entries arriving every 5 scans on rotating lanes, each blowing 20 ms: ~4 blowing at once."""
    image, fb = CODEC.new_image(), FunctionBlock(LAYOUT, CFG)
    fb.scan(image, 0, 0)
    wi, fired = 0, 0
    t0 = time.perf_counter()
    for k in range(1, scans + 1):
        CODEC.set(image, "host_heartbeat", k)
        if k % 5 == 0 and (wi - CODEC.get(image, "read_index")) < LAYOUT.ring_capacity:
            off = LAYOUT.ring_offset(wi)
            image[off:off + LAYOUT.ring.stride] = CODEC.encode_entry(
                PlanEntry(wi, wi % LAYOUT.lanes, 14 * k + 280, 0xFF << (wi % 8), 20_000))
            wi += 1
            CODEC.set(image, "write_index", wi)
        fired += len(fb.scan(image, 1000 * k, 14 * k))
    return (time.perf_counter() - t0) / scans, fired


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", type=int, default=200_000)
    args = ap.parse_args()
    runs = {"floor": [], "idle": [], "busy": []}
    for _ in range(3):
        runs["floor"].append(floor(args.scans))
        runs["idle"].append(idle(args.scans))
        runs["busy"].append(busy(args.scans // 4)[0])
    f = statistics.median(runs["floor"])
    print(f"{'scan':<34} {'µs/scan':>8} {'× floor':>8}")
    print(f"{'floor (host block in, state out)':<34} {f * 1e6:>8.2f} {1.0:>8.2f}")
    for name, label in (("idle", "idle (nothing due)"), ("busy", "busy (~4 blowing, 1 new / 5 scans)")):
        v = statistics.median(runs[name])
        print(f"{label:<34} {v * 1e6:>8.2f} {v / f:>8.2f}")
    print(f"medians of 3 runs, {args.scans} scans each ({args.scans // 4} busy)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
