"""Executable reference of the PLC function block "FS_Sorter" (the generated SCL/ST), scan by scan.

Usage (the HIL harness, the soft PLC, tests)::

    layout = Layout.from_config(cfg)
    fb = FunctionBlock(layout, cfg)            # or FunctionBlock(layout, FBParams(...))
    image = Codec(layout).new_image()          # the data block (bytearray), shared with a server
    events = fb.scan(image, now_us, encoder)   # one call = one PLC scan
    for ev in events:                          # valve changes of this scan, per lane
        ev.lane, ev.on, ev.off, ev.mask        # ports opened, ports closed, the lane's new outputs
    t = fb.next_event_us(pulses_per_s)         # earliest time a scan would change anything

`now_us` is the PLC's microsecond clock (an int; only its low 32 bits reach the image; elapsed
times are (now - then) mod 2³² as in the ST, also when it steps backwards), `encoder` the belt count (any int, used as signed 32-bit with wrap-around).
A scan reads only the host-owned bytes of `image` (write_index, host_heartbeat, the plan ring)
and writes only PLC-owned bytes.

First scan of an instance (PLC start or FB restart on a retained image; README "Restart
semantics"): the identity is written, `boot_epoch` becomes the retained value + 1 (skipping 0),
counters and indices go on from the image, every pending-table slot still pending or blowing
is logged once with flag `restart` and freed, the valve words are zeroed, and the watchdog is
tripped until the host heartbeat changes.

One scan, in this order (the same in SCL and ST):
 1. write_index: a value behind the highest accepted one (signed 32-bit difference < 0) is
    ignored and counted once in `stale_writes`; one more than the ring capacity ahead of
    read_index is not accepted (status `ring_error`); else it is accepted.
 2. watchdog: a changed host_heartbeat re-arms it; unchanged for `watchdog_us` trips it: every
    blowing entry is cut, every pending one and every accepted one still in the ring cancelled
    (each logged `watchdog`), outputs drop, `watchdog_trips` counts. While tripped nothing is
    taken: entries wait in the ring for the next heartbeat change. Tripped from start until the
    first change.
 3. close: every blowing entry whose duration has elapsed (now - on_us >= duration) closes.
 4. take: entries read_index..accepted-1 move into the lowest free pending slots; an entry
    whose seq is not its ring index, whose lane is out of range, or with no port or zero
    duration is rejected (logged `invalid`, with the ring index as seq); a duration above `max_duration_us` is clamped. If
    the pending table is full the rest wait in the ring (`overflow` counts the scan).
 5. fire: every pending entry with d = fire_pulse - encoder <= 0 (signed 32-bit, evaluated at
    every scan, so an encoder jump of any size is handled by the same rule) is due: d below
    -`late_tolerance_pulses` is skipped (`late`), else its ports open (`executed`). Entries
    due in one scan are handled in slot order.
 6. outputs: lane k's valve word = OR of the masks blowing on lane k (overlapping blows on a
    lane each close on their own time); the header (indices, counters, status) is written.
Every entry ends as exactly one fire-log record (when it closes, or when it is skipped).

Cost: a scan with nothing due, nothing to close and nothing new in the ring does two struct
calls. `next_event_us` lets a discrete-event simulation skip idle scans: with the encoder
advancing at `pulses_per_s` and no new host write, no scan before that time changes anything
but the PLC heartbeat, clock and encoder fields. A host write (ring entries or heartbeat) wants
a scan at the first scan time after it.
"""
from __future__ import annotations

import heapq
import math
import struct
from typing import NamedTuple

from foundation.config import Config
from plc_logic.codec import Codec, FireRecord, wrap_i32
from plc_logic.layout import FLAG, SLOT, STATUS_BIT, Layout

M32 = 0xFFFFFFFF
NOT_FIRED = FLAG["not_fired"]
_RUNNING = STATUS_BIT["running"]
_TRIPPED = STATUS_BIT["running"] | STATUS_BIT["tripped"]
_FREE, _PENDING, _BLOWING = 0, 1, 2
_COUNTERS = ("read_index", "fire_index", "plc_heartbeat", "executed", "late", "overflow", "clamped",
             "rejected", "watchdog_trips", "stale_writes")


class FBParams(NamedTuple):
    """Run-time inputs of the FB (the SCL/ST VAR_INPUT defaults come from the same config).

    The late tolerance in pulses covers `plc.late_tolerance_s` plus one scan: an entry that falls
    due between two scans is up to a scan overdue at the next one by the scan grid alone."""

    max_duration_us: int
    late_tolerance_pulses: int
    watchdog_us: int
    scan_us: int
    sim_upulses_per_scan: int = 0  # the OpenPLC program's own encoder (plc.simulate_encoder): µpulses a scan


    @classmethod
    def from_config(cls, cfg: Config) -> "FBParams":
        p = cfg.plc
        pulses_per_s = cfg.belt.speed_mps * cfg.encoder.pulses_per_m
        return cls(max_duration_us=round(p.max_duration_s * 1e6),
                   late_tolerance_pulses=math.ceil((p.late_tolerance_s + p.scan_s) * pulses_per_s - 1e-9),
                   watchdog_us=round(p.watchdog_s * 1e6),
                   scan_us=max(1, round(p.scan_s * 1e6)),
                   sim_upulses_per_scan=round(p.scan_s * pulses_per_s * 1e6) if p.simulate_encoder else 0)


class ValveEvent(NamedTuple):
    """A lane's valve outputs changed in a scan: `on` ports opened, `off` closed, `mask` now."""

    lane: int
    on: int
    off: int
    mask: int


class FunctionBlock:
    """The reference FB over one layout's byte image; see the module docstring."""

    def __init__(self, layout: Layout, params: FBParams | Config):
        self.layout = layout
        self.codec = Codec(layout)
        self.params = params if isinstance(params, FBParams) else FBParams.from_config(params)
        n = layout.pending_capacity
        # the pending table, mirrored from the image (the image is what a restart finds)
        self._state = [0] * n
        self._seq = [0] * n
        self._lane = [0] * n
        self._fire = [0] * n
        self._mask = [0] * n
        self._dur = [0] * n
        self._flags = [0] * n
        self._on_pulse = [0] * n
        self._on_us = [0] * n
        self._free = list(range(n))  # a heap: the lowest free slot first
        self._pending: list[tuple[int, int]] = []  # heap (fire pulse unwrapped, slot)
        self._active: list[tuple[int, int]] = []  # heap (close time unwrapped, slot)
        self._lane_active: list[set[int]] = [set() for _ in range(layout.lanes)]
        self.outputs = [0] * layout.lanes
        self.started = False
        self.tripped = True
        self._last_hb = 0
        self._hb_u = self._hb_raw = 0
        self._now_u = self._enc_u = 0
        self._now = self._enc = 0
        self._accepted = self._last_wi = 0
        c = self.codec
        self.read_index = self.fire_index = self.plc_heartbeat = self.boot_epoch = 0
        self.executed = self.late = self.overflow = self.clamped = self.rejected = self.watchdog_trips = 0
        self.stale_writes = 0
        self._host = (c.host_offset, c.host_block)
        assert c.host_block_names == ["write_index", "host_heartbeat"]
        assert c.plc_state_names == ["read_index", "status", "pending", "active", "plc_heartbeat", "boot_epoch",
                                     "encoder", "clock_us", "fire_index", "executed", "late", "overflow",
                                     "clamped", "rejected", "watchdog_trips", "stale_writes", "max_duration_us",
                                     "late_tolerance_pulses", "watchdog_us"]
        self._status = 0
        self._touched: set[int] = set()
        self._pack, self._state_offset = c.plc_state.pack_into, c.plc_state_offset
        self._slot = struct.Struct(SLOT.fmt)
        self._slot_state = struct.Struct(">H")
        self._n_slots = n

    def next_event_us(self, pulses_per_s: float) -> int | None:
        """The earliest clock value (same base as `now_us`) at which a scan would open, close,
        skip, take or trip something, assuming the encoder advances at `pulses_per_s` from the
        last scan and the host writes nothing; None when nothing is scheduled."""
        if not self.started:
            return None
        waiting = (self._accepted - self.read_index) & M32
        if waiting and self._free and not self.tripped:
            return self._now_u
        t = []
        if self._active:
            t.append(self._active[0][0])
        if not self.tripped:
            t.append(self._hb_u + self.params.watchdog_us)
        if self._pending and pulses_per_s > 0:
            ahead = self._pending[0][0] - self._enc_u
            t.append(self._now_u + max(0, math.ceil(ahead * 1e6 / pulses_per_s)))
        return min(t) if t else None

    # --- the scan -----------------------------------------------------------------------------
    def scan(self, image: bytearray, now_us: int, encoder: int) -> list[ValveEvent]:
        """One PLC scan at clock `now_us` (µs) with the belt at `encoder`; the valve changes."""
        now = now_us & M32
        enc = ((encoder + 0x80000000) & M32) - 0x80000000  # wrap_i32, inlined: this runs every scan
        touched = self._touched
        if not self.started:
            self._now, self._enc = now, enc
            self._start(image, now, enc)
        else:
            tick = ((now - self._now + 0x80000000) & M32) - 0x80000000
            self._now_u += tick
            step = ((enc - self._enc + 0x80000000) & M32) - 0x80000000
            self._enc_u += step
            self._now, self._enc = now, enc
            if step < 0 and self._pending:
                self._rekey()
            if tick < 0:
                self._rekey_clock()
        self.plc_heartbeat = (self.plc_heartbeat + 1) & M32
        off, block = self._host
        wi, hb = block.unpack_from(image, off)
        status = 0
        # 1. write_index
        if wi != self._accepted:
            if wi != self._last_wi and ((wi - self._accepted) & M32) >= 0x80000000:
                self.stale_writes = (self.stale_writes + 1) & M32
            if ((wi - self._accepted) & M32) < 0x80000000:
                if (wi - self.read_index) & M32 > self.layout.ring_capacity:
                    status |= STATUS_BIT["ring_error"]
                else:
                    self._accepted = wi
        self._last_wi = wi
        # 2. watchdog
        if hb != self._last_hb:
            self._last_hb, self._hb_u, self._hb_raw, self.tripped = hb, self._now_u, now, False
        elif not self.tripped and self._now_u >= self._hb_u + self.params.watchdog_us:
            self._trip(image, touched)
        # 3. close
        if self._active and self._active[0][0] <= self._now_u:
            due: list[int] = []
            while self._active and self._active[0][0] <= self._now_u:
                due.append(heapq.heappop(self._active)[1])
            for slot in sorted(due):
                self._close(image, slot, 0, touched)
        # 4. take
        if self._accepted != self.read_index and not self.tripped:
            status |= self._take(image, (self._accepted - self.read_index) & M32)
        # 5. fire
        if self._pending and self._pending[0][0] <= self._enc_u:
            fire = []
            while self._pending and self._pending[0][0] <= self._enc_u:
                fire.append(heapq.heappop(self._pending))
            for fire_u, slot in sorted(fire, key=lambda d: d[1]):
                self._fire_phase(image, slot, self._enc_u - fire_u, touched)
        # 6. outputs and header
        events = self._outputs(image, touched) if touched else []
        self._status = status | (_TRIPPED if self.tripped else _RUNNING)
        self._write_header(image)
        return events

    def _start(self, image: bytearray, now: int, enc: int) -> None:
        """First scan of this instance: go on from the image; close out what a predecessor held."""
        c, lay = self.codec, self.layout
        c.write_identity(image)
        for name in _COUNTERS:
            setattr(self, name, c.get(image, name))
        self.boot_epoch = (c.get(image, "boot_epoch") + 1) & M32 or 1
        self._accepted = self._last_wi = self.read_index
        self._last_hb = c.get(image, "host_heartbeat")
        self._now_u, self._enc_u = now, enc
        self._hb_u = self._hb_raw = now
        self.tripped = True
        self.started = True
        for slot in range(self._n_slots):
            (self._state[slot], self._lane[slot], self._seq[slot], self._fire[slot], self._mask[slot],
             self._dur[slot], self._flags[slot], self._on_pulse[slot], self._on_us[slot]) = \
                self._slot.unpack_from(image, lay.slot_offset(slot))
        for slot in range(self._n_slots):  # README "Restart semantics"
            if self._state[slot] == _BLOWING:
                self._log(image, FireRecord(self._seq[slot], self._lane[slot], self._flags[slot] | FLAG["restart"],
                                            self._mask[slot], self._fire[slot], self._on_pulse[slot], enc,
                                            min((now - self._on_us[slot]) & M32, self._dur[slot])))
                self._set_free(image, slot)
            elif self._state[slot] != _FREE:
                self._skip(image, slot, FLAG["restart"])
        self._free = list(range(self._n_slots))
        c.set_valves(image, self.outputs)

    def _rekey(self) -> None:
        """After the encoder moved backwards: every pending entry's key from its signed distance
        at this scan, so the heap keeps the ST's rule d = fire_pulse - encoder (signed 32-bit)."""
        self._pending = [(self._enc_u + wrap_i32(self._fire[slot] - self._enc), slot) for _, slot in self._pending]
        heapq.heapify(self._pending)

    def _rekey_clock(self) -> None:
        """After the clock ran backwards: close times and the watchdog from the elapsed time as the
        ST computes it, (now - then) mod 2**32."""
        now, now_u = self._now, self._now_u
        self._active = [(now_u + self._dur[slot] - ((now - self._on_us[slot]) & M32), slot)
                        for _, slot in self._active]
        heapq.heapify(self._active)
        self._hb_u = now_u - ((now - self._hb_raw) & M32)

    def _trip(self, image: bytearray, touched: set[int]) -> None:
        """The host is gone: cut what blows, cancel what is pending or accepted in the ring."""
        self.tripped = True
        self.watchdog_trips = (self.watchdog_trips + 1) & M32
        slots = sorted([slot for _, slot in self._active] + [slot for _, slot in self._pending])
        self._active.clear()
        self._pending.clear()
        for slot in slots:
            if self._state[slot] == _BLOWING:
                self._close(image, slot, FLAG["watchdog"], touched)
            else:
                self._skip(image, slot, FLAG["watchdog"])
        c, lay = self.codec, self.layout
        while self.read_index != self._accepted:
            ri = self.read_index
            _, lane, pulse, mask, _ = c.decode_entry(image, lay.ring_offset(ri))
            self.read_index = (ri + 1) & M32
            self._log(image, FireRecord(ri, lane, FLAG["watchdog"] | NOT_FIRED, mask, pulse, self._enc, self._enc, 0))

    def _take(self, image: bytearray, waiting: int) -> int:
        c, lay, p = self.codec, self.layout, self.params
        for _ in range(waiting):
            if not self._free:
                self.overflow = (self.overflow + 1) & M32
                return STATUS_BIT["pending_full"]
            ri = self.read_index
            seq, lane, pulse, mask, dur = c.decode_entry(image, lay.ring_offset(ri))
            self.read_index = (ri + 1) & M32
            if seq != ri or lane >= lay.lanes or mask == 0 or dur == 0:
                self.rejected = (self.rejected + 1) & M32
                self._log(image, FireRecord(ri, lane, FLAG["invalid"] | NOT_FIRED, mask, pulse,
                                            self._enc, self._enc, 0))
                continue
            flags = 0
            if dur > p.max_duration_us:
                dur, flags = p.max_duration_us, FLAG["clamped"]
                self.clamped = (self.clamped + 1) & M32
            slot = heapq.heappop(self._free)
            self._state[slot] = _PENDING
            self._seq[slot], self._lane[slot], self._fire[slot] = seq, lane, pulse
            self._mask[slot], self._dur[slot], self._flags[slot] = mask, dur, flags
            self._write_slot(image, slot)
            heapq.heappush(self._pending, (self._enc_u + wrap_i32(pulse - self._enc), slot))
        return 0

    def _fire_phase(self, image: bytearray, slot: int, lateness: int, touched: set[int]) -> None:
        if lateness > self.params.late_tolerance_pulses:
            self.late = (self.late + 1) & M32
            self._skip(image, slot, FLAG["late"])
        else:
            self.executed = (self.executed + 1) & M32
            self._state[slot] = _BLOWING
            self._on_pulse[slot], self._on_us[slot] = self._enc, self._now
            self._write_slot(image, slot)
            heapq.heappush(self._active, (self._now_u + self._dur[slot], slot))
            lane = self._lane[slot]
            self._lane_active[lane].add(slot)
            touched.add(lane)

    def _skip(self, image: bytearray, slot: int, flag: int) -> None:
        """Log a pending entry as not fired with `flag` and free its slot."""
        self._log(image, FireRecord(self._seq[slot], self._lane[slot], self._flags[slot] | flag | NOT_FIRED,
                                    self._mask[slot], self._fire[slot], self._enc, self._enc, 0))
        self._release(image, slot)

    def _close(self, image: bytearray, slot: int, flag: int, touched: set[int]) -> None:
        lane = self._lane[slot]
        self._lane_active[lane].discard(slot)
        touched.add(lane)
        self._log(image, FireRecord(self._seq[slot], lane, self._flags[slot] | flag, self._mask[slot],
                                    self._fire[slot], self._on_pulse[slot], self._enc,
                                    (self._now - self._on_us[slot]) & M32))
        self._release(image, slot)

    def _set_free(self, image: bytearray, slot: int) -> None:
        self._state[slot] = _FREE
        self._slot_state.pack_into(image, self.layout.slot_offset(slot), _FREE)

    def _release(self, image: bytearray, slot: int) -> None:
        self._set_free(image, slot)
        heapq.heappush(self._free, slot)

    def _write_slot(self, image: bytearray, slot: int) -> None:
        self._slot.pack_into(image, self.layout.slot_offset(slot), self._state[slot], self._lane[slot],
                             self._seq[slot], self._fire[slot], self._mask[slot], self._dur[slot],
                             self._flags[slot], wrap_i32(self._on_pulse[slot]), self._on_us[slot])

    def _log(self, image: bytearray, record: FireRecord) -> None:
        self.codec.write_record(image, self.fire_index, record)
        self.fire_index = (self.fire_index + 1) & M32

    def _outputs(self, image: bytearray, touched: set[int]) -> list[ValveEvent]:
        events = []
        lanes = sorted(touched)
        touched.clear()
        for lane in lanes:
            mask = 0
            for slot in self._lane_active[lane]:
                mask |= self._mask[slot]
            old = self.outputs[lane]
            if mask != old:
                self.outputs[lane] = mask
                events.append(ValveEvent(lane, mask & ~old, old & ~mask, mask))
        if events:
            self.codec.set_valves(image, self.outputs)
        return events

    def _write_header(self, image: bytearray) -> None:
        p = self.params
        self._pack(image, self._state_offset, self.read_index, self._status, self._n_slots - len(self._free),
                   len(self._active), self.plc_heartbeat, self.boot_epoch, self._enc, self._now, self.fire_index,
                   self.executed, self.late, self.overflow, self.clamped, self.rejected, self.watchdog_trips,
                   self.stale_writes, p.max_duration_us, p.late_tolerance_pulses, p.watchdog_us)
