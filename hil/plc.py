"""The PLC: the data block (a bytearray with the real layout), the reference function block of
`plc_logic` scanning it, and the scan grid.

Fast mode calls the FB only at the scan instants at which something can change, and at each of
them exactly as a PLC scanning every `plc.scan_s` would: the first scan at or after a host write
arrives (entries, the publish, heartbeat), the first scan at which the encoder reaches the fire
pulse of an entry the FB has taken (from the belt's exact count, not an estimate), and the timers the FB reports
(`next_event_us`: a blow to close, the watchdog). `sim.every_scan` scans every instant instead
(the brute-force reference). Writes from the network land in the image at the scan that first
sees them (the PLC's communication slot between scans).
"""
from __future__ import annotations

import heapq
from collections import deque
from typing import Any, Callable, Generator

import simpy

from hil.belt import Belt, ScanGrid
from hil.valves import ValveBank
from foundation.config import Config
from plc_logic.codec import Codec, FireRecord, wrap_i32
from plc_logic.function_block import FunctionBlock, ValveEvent
from plc_logic.layout import Layout


class SoftPlc:
    """The PLC of the rig, a SimPy process."""

    def __init__(self, env: simpy.Environment, cfg: Config, belt: Belt, valves: ValveBank):
        self.env = env
        self.belt = belt
        self.grid = ScanGrid(cfg)
        self.valves = valves
        self.layout = Layout.from_config(cfg)
        self.codec = Codec(self.layout)
        self.image = self.codec.new_image()
        self.fb = FunctionBlock(self.layout, cfg)
        self.cfg = cfg
        self._fields = {f.name: f for f in self.layout.header}
        self.previous: list[FunctionBlock] = []  # instances whose counters a fresh data block lost
        self.off_until = -1  # powered off until then (hil.faults: plc_restart)
        self.every_scan = cfg.sim.every_scan
        self.inbox: deque[tuple[int, int, bytes]] = deque()  # (arrival µs, offset, bytes)
        self._kick = env.event()
        self._due: list[tuple[int, int]] = []  # (unwrapped fire pulse, seq) of published entries
        self._done: set[int] = set()
        self._due_scan: tuple[int | None, int] = (None, -1)  # (pulse, its scan) of the earliest due entry
        self._fire_index = 0
        self.records: dict[int, tuple[FireRecord, int]] = {}  # seq -> (record, scan µs it was logged)
        self.on_record: Callable[[FireRecord, int], None] | None = None
        self.scans = 0
        self.last_scan = -1
        self.process = env.process(self.run())

    # -- the network side -------------------------------------------------------------------
    def deliver(self, at_us: int, offset: int, data: bytes) -> None:
        """A host write that reaches the PLC at `at_us` (requests arrive in order)."""
        self.inbox.append((at_us, offset, data))
        if not self._kick.triggered:
            self._kick.succeed()

    # -- scheduling ---------------------------------------------------------------------------
    def next_scan(self) -> int | None:
        """The next scan instant at which a scan can change anything (None: none scheduled)."""
        after = max(self.last_scan + 1, int(self.env.now), self.off_until)
        grid = self.grid
        if self.every_scan:
            return grid.at_or_after(after)
        best = None
        if self.inbox:
            best = grid.at_or_after(max(self.inbox[0][0], after))
        t = self.fb.next_event_us(0.0)  # closes, watchdog, entries waiting in the ring
        if t is not None:
            t = grid.at_or_after(max(t, after))
            best = t if best is None else min(best, t)
        due = self._due
        while due and due[0][1] in self._done:
            heapq.heappop(due)
        if due:
            pulse = due[0][0]
            cached = self._due_scan
            if cached[0] == pulse and cached[1] >= after:
                t = cached[1]
            else:
                t = grid.first_at_count(self.belt, pulse, after)
                self._due_scan = (pulse, t)
            best = t if best is None else min(best, t)
        return best

    def run(self) -> Generator[simpy.Event, Any, None]:
        env = self.env
        first = self.grid.at_or_after(0)  # the first scan after power-on
        if first > env.now:
            yield env.timeout(first - env.now)
        self.scan(first)
        while True:
            t = self.next_scan()
            if t is None:
                yield self._kick
            elif t > env.now:
                yield env.timeout(t - env.now) | self._kick
            if self._kick.triggered:
                self._kick = env.event()
            if t is not None and env.now >= t:
                self.scan(t)

    # -- one scan -----------------------------------------------------------------------------
    def scan(self, t_us: int) -> None:
        image, codec = self.image, self.codec
        enc = self.belt.count(t_us)
        inbox = self.inbox
        while inbox and inbox[0][0] <= t_us:
            _, off, data = inbox.popleft()
            image[off:off + len(data)] = data
        taken = self.fb.read_index
        events = self.fb.scan(image, t_us, enc)
        self.scans += 1
        self.last_scan = t_us
        if events:
            self.valves.switch(t_us, events)
        fb = self.fb
        while taken != fb.read_index:  # entries this scan took: the scan at their pulse is due
            e = codec.ring_entry(image, taken)
            heapq.heappush(self._due, (enc + wrap_i32(e.fire_pulse - wrap_i32(enc)), e.seq))
            taken = (taken + 1) & 0xFFFFFFFF
        while self._fire_index != fb.fire_index:
            rec = codec.fire_record(image, self._fire_index)
            self._fire_index = (self._fire_index + 1) & 0xFFFFFFFF
            self.records[rec.seq] = (rec, t_us)
            self._done.add(rec.seq)
            if self.on_record is not None:
                self.on_record(rec, t_us)

    # -- a restart (hil.faults) ---------------------------------------------------------------
    def power_cycle(self, on_us: int, retain: bool) -> None:
        """The PLC goes off now (its outputs drop; the writes that reached it are in the block)
        and scans again from `on_us` with a new function block instance, on the retained data
        block or on a fresh one (README "Restart semantics")."""
        now = int(self.env.now)
        closing = [ValveEvent(lane, 0, mask, 0) for lane, mask in enumerate(self.fb.outputs) if mask]
        if closing:
            self.valves.switch(now, closing)
        while self.inbox and self.inbox[0][0] <= now:
            _, off, data = self.inbox.popleft()
            self.image[off:off + len(data)] = data
        self.inbox.clear()
        if not retain:
            self.previous.append(self.fb)
            self.image = self.codec.new_image()
            self._fire_index = 0
        self.fb = FunctionBlock(self.layout, self.cfg)
        self._due.clear()
        self._done.clear()
        self._due_scan = (None, -1)
        self.off_until = on_us
        if not self._kick.triggered:
            self._kick.succeed()

    def _live_fields(self, out: bytearray, offset: int, now: int) -> None:
        """Fast mode skips the scans that change nothing but the PLC heartbeat, clock and encoder
        fields: a read gets those as the last scan on the grid would have left them (the host's
        resend judges a pulse by that encoder)."""
        t = self.grid.at_or_after(now + 1) - self.grid.scan_us  # the last scan instant <= now
        if self.last_scan < 0 or t <= self.last_scan or now < self.off_until:
            return
        scans = (t - self.last_scan) // self.grid.scan_us
        for name, value in (("encoder", self.belt.count(t)), ("clock_us", t),
                            ("plc_heartbeat", self.fb.plc_heartbeat + scans)):
            f = self._fields[name]
            if offset <= f.offset and f.offset + f.size <= offset + len(out):
                self.codec.set(out, name, value & 0xFFFFFFFF if name != "encoder" else wrap_i32(value), offset)

    # -- what the host may read ---------------------------------------------------------------
    def read(self, name: str) -> int:
        return self.codec.get(self.image, name)

    def read_bytes(self, offset: int, size: int) -> bytes:
        """What a read request arriving now gets: the image as the last scan left it, with the
        host writes that reached the data block since (they wait in the inbox for the next scan)."""
        out = bytearray(self.image[offset:offset + size])
        now = self.env.now
        self._live_fields(out, offset, int(now))
        for at, off, data in self.inbox:
            if at > now:
                break
            lo, hi = max(off, offset), min(off + len(data), offset + size)
            if lo < hi:
                out[lo - offset:hi - offset] = data[lo - off:hi - off]
        return bytes(out)
