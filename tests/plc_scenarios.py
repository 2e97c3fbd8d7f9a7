"""Randomized scan-by-scan scenarios that drive the Python reference function block and a PLC
program under test (the generated ST, interpreted or compiled) side by side, and compare the
whole data-block image after every scan.

A scenario is the host and the plant of one seed: entries at the boundaries (due now, just late,
just in time), invalid ones, overlapping blows, full ring and pending table, heartbeat gaps long
enough to trip the watchdog, stale and too-far writes of write_index, encoder jumps of any size
(past 2**31 too), clock steps (backwards too) and FB restarts on the retained image.
"""
from __future__ import annotations

import random
from typing import Callable, NamedTuple

from plc_logic.codec import Codec, PlanEntry, wrap_i32
from plc_logic.function_block import FBParams, FunctionBlock
from plc_logic.layout import HOST, Layout

M32 = 0xFFFFFFFF


class Scan(NamedTuple):
    """What the program under test returns after one scan."""

    image: bytes
    valves: list[int]
    tripped: bool


# (image holding the host's bytes, clock, encoder, restart first) -> the scan's result
Program = Callable[[bytearray, int, int, bool], Scan]


def compare(layout: Layout, params: FBParams, program: Program, seed: int, scans: int,
            restarts: bool = True, jumps: bool = True) -> dict[str, int]:
    """Run one scenario; AssertionError at the first scan whose images differ. The final header."""
    rng = random.Random(seed)
    codec = Codec(layout)
    fb = FunctionBlock(layout, params)
    image = bytearray(layout.size)  # the reference's data block
    theirs = bytearray(layout.size)  # the program's data block
    host = layout.owned_ranges(HOST)
    enc = rng.choice([0, 2 ** 31 - 150 - rng.randrange(100), rng.randrange(-2 ** 31, 2 ** 31)])
    now = rng.choice([0, 4_294_900_000, rng.randrange(2 ** 32)])  # the µs clock wraps too
    wi = hb = 0
    quiet = 0  # scans left without a heartbeat
    repair = None  # the write_index to put back after a stale or wild write
    restart_count = 0
    for k in range(scans):
        now += params.scan_us + (rng.randrange(3 * params.scan_us) if rng.random() < 0.05 else 0)
        if jumps and rng.random() < 0.004:  # the PLC clock steps (set, glitch): backwards or anywhere
            now += rng.choice([-rng.randrange(1, 20_000), rng.randrange(2 ** 32)])
        enc += rng.choice([10, 14, 14, 20])
        if jumps and rng.random() < 0.01:
            enc += rng.choice([rng.randrange(-3000, 3000), rng.randrange(-2 ** 32, 2 ** 32),
                               2 ** 31 + rng.randrange(-50, 50)])
        restart = restarts and k > 0 and rng.random() < 0.008
        if quiet == 0 and rng.random() < 0.006:
            quiet = rng.randrange(1, 2 * params.watchdog_us // params.scan_us)
        if quiet:
            quiet -= 1
        elif rng.random() < 0.7:
            hb += 1
            codec.set(image, "host_heartbeat", hb & M32)
        if repair is not None:
            codec.set(image, "write_index", repair)
            repair = None
        elif rng.random() < 0.3:
            ri = codec.get(image, "read_index")
            for _ in range(rng.randrange(1, 4)):
                if (wi - ri) & M32 >= layout.ring_capacity:
                    break
                bad = rng.random() < 0.1
                tol = params.late_tolerance_pulses  # boundaries: due now, just late, just in time
                ahead = rng.choice([-tol - 1, -tol, -tol + 1, 0, 1]) if rng.random() < 0.3 else rng.randrange(-60, 160)
                e = PlanEntry((wi + 7) & M32 if bad else wi, rng.randrange(layout.lanes + 1 if bad else layout.lanes),
                              wrap_i32(enc + ahead), rng.randrange(1, 2 ** 32) if rng.random() > 0.05 else 0,
                              rng.choice([1000, 3000, 5000, 9000, 2 * params.max_duration_us]))
                off = layout.ring_offset(wi)
                image[off:off + layout.ring.stride] = codec.encode_entry(e)
                wi = (wi + 1) & M32
            codec.set(image, "write_index", wi)
        elif rng.random() < 0.02:  # a replayed (stale) or a wild write_index, repaired next scan
            codec.set(image, "write_index", (wi - rng.randrange(1, 4) if rng.random() < 0.7
                                             else wi + layout.ring_capacity + rng.randrange(1, 9)) & M32)
            repair = wi
        if restart:
            fb = FunctionBlock(layout, params)
            restart_count += 1
        for a, b in host:
            theirs[a:b] = image[a:b]
        fb.scan(image, now, enc)
        got = program(theirs, now & M32, wrap_i32(enc), restart or k == 0)  # k = 0: a fresh instance
        theirs[:] = got.image
        if got.image != bytes(image):
            diff = [i for i in range(layout.size) if got.image[i] != image[i]]
            raise AssertionError(f"seed {seed} scan {k}: images differ at bytes {diff[:12]} "
                                 f"(first field: {_where(layout, diff[0])})")
        assert got.valves == fb.outputs and got.tripped == fb.tripped, f"seed {seed} scan {k}: outputs differ"
    out = codec.header(image)
    out["restarts"] = restart_count
    return out


def _where(layout: Layout, offset: int) -> str:
    for f in layout.header:
        if f.offset <= offset < f.offset + f.size:
            return f.name
    for a in layout.arrays:
        if a.offset <= offset < a.end:
            return f"{a.name}[{(offset - a.offset) // a.stride}] +{(offset - a.offset) % a.stride}"
    return "?"
