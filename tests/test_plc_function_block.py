"""The reference function block, rule by rule (README "PLC"), on the byte image."""
from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from foundation.config import load_config
from plc_logic.codec import Codec, PlanEntry
from plc_logic.function_block import FBParams, FunctionBlock, ValveEvent
from plc_logic.layout import FLAG, HOST, STATUS_BIT, Layout

CFG = load_config().with_values({"plc.pending_capacity": 8, "plc.ring_capacity": 16})
LAYOUT = Layout.from_config(CFG)
PARAMS = FBParams.from_config(CFG)
SCAN = PARAMS.scan_us
NF = FLAG["not_fired"]


class Rig:
    """Image + FB + a host that writes the ring the way the downloader does."""

    def __init__(self, layout: Layout = LAYOUT, params: FBParams = PARAMS, enc: int = 0, now: int = 0):
        self.layout, self.codec = layout, Codec(layout)
        self.fb = FunctionBlock(layout, params)
        self.image = self.codec.new_image()
        self.wi = self.hb = 0
        self.now, self.enc = now, enc
        self.events: list[tuple[int, ValveEvent]] = []
        self.scan()
        self.beat()

    def beat(self) -> None:
        self.hb += 1
        self.codec.set(self.image, "host_heartbeat", self.hb)

    def publish(self, *entries: tuple, seq_offset: int = 0) -> list[int]:
        seqs = []
        for lane, pulse, mask, dur in entries:
            off = self.layout.ring_offset(self.wi)
            self.image[off:off + self.layout.ring.stride] = self.codec.encode_entry(
                PlanEntry((self.wi + seq_offset) & 0xFFFFFFFF, lane, pulse, mask, dur))
            seqs.append(self.wi)
            self.wi = (self.wi + 1) & 0xFFFFFFFF
        self.codec.set(self.image, "write_index", self.wi)
        return seqs

    def scan(self, n: int = 1, pulses: int = 14, beat: bool = True) -> None:
        for _ in range(n):
            if beat and self.hb:
                self.beat()
            self.events += [(self.enc, e) for e in self.fb.scan(self.image, self.now, self.enc)]
            self.now += SCAN
            self.enc += pulses

    def log(self) -> list:
        return [self.codec.fire_record(self.image, k) for k in range(self.codec.get(self.image, "fire_index"))]

    def counter(self, name: str) -> int:
        return self.codec.get(self.image, name)


def test_fires_at_its_pulse_and_closes_after_its_duration():
    r = Rig()
    pulse = r.enc + 100
    r.publish((2, pulse, 0b1011, 20_000))
    r.scan(60)
    (on_enc, on), (off_enc, off) = r.events
    assert on == ValveEvent(2, 0b1011, 0, 0b1011) and off == ValveEvent(2, 0, 0b1011, 0)
    assert pulse <= on_enc < pulse + 14  # the first scan at or past the pulse
    (rec,) = r.log()
    assert rec.flags == 0 and rec.on_pulse == on_enc and rec.off_pulse == off_enc and rec.fire_pulse == pulse
    assert rec.duration_us == 20_000  # closed at the first scan with 20 ms elapsed (scan grid 1 ms)
    assert r.counter("executed") == 1 and r.counter("read_index") == 1
    assert r.codec.valves(r.image) == [0, 0, 0, 0]


def test_the_encoder_wraps_around():
    r = Rig(enc=2 ** 31 - 200)
    pulse = -2 ** 31 + 100  # 300 pulses ahead, past the wrap
    r.publish((0, pulse, 1, 5000))
    r.scan(19)
    assert r.events == []
    r.scan(5)
    ((on_enc, ev),) = r.events
    assert ev.on == 1 and ((on_enc + 2 ** 31) % 2 ** 32) - 2 ** 31 >= pulse
    r.scan(10)
    assert [rec.flags for rec in r.log()] == [0]
    assert r.codec.get(r.image, "encoder") < 0  # the image holds the wrapped signed count


def test_late_entries_are_skipped_and_never_fired_late():
    r = Rig()
    tol = PARAMS.late_tolerance_pulses
    # published before the next scan, which happens at encoder r.enc
    r.publish((0, r.enc - tol - 1, 1, 5000), (1, r.enc - tol, 2, 5000))
    r.scan(10)
    late, in_time = r.log()
    assert late.flags == FLAG["late"] | NF and late.duration_us == 0 and late.seq == 0
    assert in_time.flags == 0 and in_time.seq == 1
    assert [e.lane for _, e in r.events] == [1, 1]  # only the in-time entry moved a valve
    assert r.counter("late") == 1 and r.counter("executed") == 1


def test_durations_are_clamped_to_the_maximum():
    r = Rig()
    r.publish((0, r.enc + 20, 1, 10 * PARAMS.max_duration_us))
    r.scan(200)
    (rec,) = r.log()
    assert rec.flags == FLAG["clamped"] and rec.duration_us == PARAMS.max_duration_us
    assert r.counter("clamped") == 1


def test_overlapping_blows_on_a_lane_close_on_their_own_time():
    r = Rig()
    p = r.enc + 50
    r.publish((1, p, 0b0110, 30_000), (1, p + 140, 0b0011, 5_000))  # the second opens 10 ms later
    r.scan(60)
    masks = [(e.on, e.off, e.mask) for _, e in r.events]
    assert masks == [(0b0110, 0, 0b0110), (0b0001, 0, 0b0111), (0, 0b0001, 0b0110), (0, 0b0110, 0)]
    a, b = sorted(r.log(), key=lambda rec: rec.seq)
    assert a.duration_us == 30_000 and b.duration_us == 5_000 and b.off_pulse < a.off_pulse


def test_a_later_entry_does_not_hold_back_a_sooner_one():
    r = Rig()
    r.publish((0, r.enc + 2000, 1, 1000), (3, r.enc + 30, 8, 1000))
    r.scan(20)
    assert [e.lane for _, e in r.events] == [3, 3]


def test_watchdog_closes_every_valve_and_nothing_fires_until_the_heartbeat_returns():
    r = Rig()
    wd_scans = PARAMS.watchdog_us // SCAN
    # A opens 30 scans before the trip and would blow 90 ms; B is due after the trip
    r.publish((0, r.enc + 14 * (wd_scans - 30), 1, 90_000), (1, r.enc + 14 * (wd_scans + 20), 2, 5_000))
    r.scan(wd_scans + 40, beat=False)  # the host goes quiet right away
    cut, skipped = r.log()
    assert cut.flags == FLAG["watchdog"] and 25_000 <= cut.duration_us <= 35_000
    assert skipped.flags == FLAG["watchdog"] | NF and skipped.duration_us == 0
    assert [(e.on, e.off) for _, e in r.events] == [(1, 0), (0, 1)]
    assert r.counter("watchdog_trips") == 1 and r.counter("status") & STATUS_BIT["tripped"]
    assert r.codec.valves(r.image) == [0, 0, 0, 0] and r.fb.tripped
    r.scan(1)  # heartbeat back
    r.publish((2, r.enc + 30, 4, 1000))
    r.scan(10)
    assert r.log()[-1].flags == 0 and r.counter("watchdog_trips") == 1 and not r.fb.tripped


def test_tripped_until_the_first_heartbeat_and_entries_wait_for_it():
    r = Rig()
    r.hb = 0  # Rig beat once; make a fresh FB that never sees a change
    fb = FunctionBlock(LAYOUT, PARAMS)
    image = r.codec.new_image()
    fb.scan(image, 0, 0)
    r.image, r.fb = image, fb
    r.publish((0, r.enc + 40, 1, 1000))
    r.scan(5, beat=False)
    assert r.log() == [] and r.counter("read_index") == 0 and r.codec.valves(r.image) == [0, 0, 0, 0]
    r.hb = 1
    r.scan(10)  # the host is there: the entry is taken and fires at its pulse
    (rec,) = r.log()
    assert rec.flags == 0 and r.counter("watchdog_trips") == 0


def test_a_watchdog_trip_cancels_everything_a_dead_host_planned():
    r = Rig()
    n = LAYOUT.pending_capacity
    r.publish(*[(0, r.enc + 50_000, 1, 1000)] * (n + 3))  # n pending, 3 left in the ring
    r.scan(3)
    assert r.counter("pending") == n and r.counter("read_index") == n
    r.scan(PARAMS.watchdog_us // SCAN + 2, beat=False)
    log = r.log()
    assert [rec.seq for rec in log] == list(range(n + 3))
    assert {rec.flags for rec in log} == {FLAG["watchdog"] | NF}
    assert r.counter("read_index") == n + 3 and r.counter("pending") == 0
    r.hb += 1
    r.scan(3000, pulses=40)  # a new host: nothing of the old one fires, its own entries do
    r.publish((1, r.enc + 30, 2, 1000))
    r.scan(10)
    assert len(r.log()) == n + 4 and r.log()[-1].flags == 0 and r.counter("executed") == 1


def test_a_stale_write_index_is_ignored_and_counted_once():
    r = Rig()
    r.publish(*[(0, r.enc + 5000, 1, 1000)] * 5)
    r.scan(2)
    r.codec.set(r.image, "write_index", 2)  # a replayed publish from an old connection
    r.scan(3)
    assert r.counter("stale_writes") == 1 and not r.counter("status") & STATUS_BIT["ring_error"]
    r.codec.set(r.image, "write_index", 5)  # the host repairs it
    r.publish((1, r.enc + 30, 2, 1000))
    r.scan(10)
    assert r.counter("read_index") == 6 and r.counter("stale_writes") == 1 and r.log()[-1].flags == 0


def test_boot_epoch_changes_at_every_start():
    r = Rig()
    assert r.counter("boot_epoch") == 1  # a fresh data block
    r.fb = FunctionBlock(LAYOUT, PARAMS)
    r.scan(1)
    assert r.counter("boot_epoch") == 2
    r.codec.set(r.image, "boot_epoch", 0xFFFFFFFF)
    r.fb = FunctionBlock(LAYOUT, PARAMS)
    r.scan(1)
    assert r.counter("boot_epoch") == 1  # 0 is skipped


def test_an_fb_restart_logs_every_entry_it_held_once_and_zeroes_the_valves():
    r = Rig()
    r.publish((0, r.enc + 20, 1, 50_000), (1, r.enc + 5000, 2, 1000), (2, r.enc + 5000, 4, 1000))
    r.scan(10)  # entry 0 blows, 1 and 2 pend
    assert r.codec.valves(r.image)[0] == 1 and r.counter("pending") == 3
    r.fb = FunctionBlock(LAYOUT, PARAMS)  # restart on the retained image
    r.scan(1)
    blowing, p1, p2 = r.log()
    assert blowing.flags == FLAG["restart"] and 0 < blowing.duration_us <= 50_000
    assert p1.flags == p2.flags == FLAG["restart"] | NF and (p1.seq, p2.seq) == (1, 2)
    assert r.codec.valves(r.image) == [0, 0, 0, 0] and r.counter("pending") == 0
    r.scan(500)
    assert len(r.log()) == 3  # nothing held before the restart fires or logs again
    r.publish((3, r.enc + 30, 8, 1000))
    r.scan(10)
    assert r.log()[-1].seq == 3 and r.log()[-1].flags == 0


def test_an_encoder_jump_of_any_size_uses_the_signed_distance_at_the_scan():
    """d = fire_pulse - encoder (signed 32-bit) at each scan: a jump that puts a pulse more than
    2**31 behind shows it ahead again (a 32-bit counter cannot tell), the same in ST and SCL."""
    r = Rig()
    e0, tol = r.enc, PARAMS.late_tolerance_pulses
    r.publish((0, e0 + 1000, 1, 1000), (1, e0 + 2 ** 31 - 1000, 2, 1000))
    r.scan(1, pulses=0)
    r.enc = e0 + 2 ** 31 + 2000  # entry 1 is 3000 behind: late; entry 0 2**31 + 1000 behind: "ahead"
    r.scan(1, pulses=0)
    (late,) = r.log()
    assert late.seq == 1 and late.flags == FLAG["late"] | NF and r.counter("pending") == 1
    r.enc = e0 + 995  # back before entry 0: it waits
    r.scan(1, pulses=0)
    assert len(r.log()) == 1 and r.counter("pending") == 1
    r.enc = e0 + 1000 + tol  # due, exactly at the tolerance: fires
    r.scan(3, pulses=0)
    assert r.log()[-1].seq == 0 and r.log()[-1].flags == 0


def test_invalid_entries_are_rejected_and_logged():
    r = Rig()
    r.publish((0, r.enc + 20, 1, 1000), seq_offset=5)  # seq is not the ring index
    r.publish((LAYOUT.lanes, r.enc + 20, 1, 1000), (0, r.enc + 20, 0, 1000), (0, r.enc + 20, 1, 0))
    r.publish((0, r.enc + 20, 1, 1000))
    r.scan(10)
    log = r.log()
    assert [rec.flags for rec in log[:4]] == [FLAG["invalid"] | NF] * 4 and log[4].flags == 0
    assert [rec.seq for rec in log] == [0, 1, 2, 3, 4]  # the ring index, also for the wrong seq
    assert r.counter("rejected") == 4 and r.counter("read_index") == 5


def test_a_full_pending_table_leaves_entries_in_the_ring():
    r = Rig()
    n = LAYOUT.pending_capacity
    r.publish(*[(0, r.enc + 5000, 1, 1000)] * n)
    r.publish((1, r.enc + 20, 2, 1000))
    r.scan(3)
    assert r.counter("read_index") == n and r.counter("overflow") == 3
    assert r.counter("status") & STATUS_BIT["pending_full"] and r.counter("pending") == n
    assert r.log() == []  # nothing lost, nothing skipped yet
    r.scan(400)  # the far ones fire and free their slots; the waiting entry is taken late
    assert r.counter("read_index") == n + 1 and r.log()[-1].flags == FLAG["late"] | NF


def test_a_ring_error_takes_nothing():
    r = Rig()
    r.codec.set(r.image, "write_index", LAYOUT.ring_capacity + 1)
    r.scan(2)
    assert r.counter("read_index") == 0 and r.counter("status") & STATUS_BIT["ring_error"]


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2 ** 32 - 1))
def test_a_scan_writes_only_plc_owned_bytes(seed):
    rng = random.Random(seed)
    r = Rig(enc=rng.randrange(-2 ** 31, 2 ** 31))
    host = LAYOUT.owned_ranges(HOST)
    for _ in range(300):
        if rng.random() < 0.2:
            r.publish(*[(rng.randrange(LAYOUT.lanes), r.enc + rng.randrange(-100, 600), rng.randrange(1, 2 ** 32),
                         rng.randrange(1, 30_000))] * rng.randrange(1, 4))
        if rng.random() < 0.9:
            r.beat()
        before = [bytes(r.image[a:b]) for a, b in host]
        r.scan(1, beat=False)
        assert [bytes(r.image[a:b]) for a, b in host] == before


@settings(max_examples=20, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(-40, 3000), st.integers(1, 2 ** 32 - 1),
                          st.integers(1, 60_000), st.integers(0, 400)), min_size=1, max_size=12),
       st.integers(-2 ** 31, 2 ** 31 - 1), st.sampled_from([7, 14, 29]))
def test_skipping_idle_scans_by_next_event_gives_the_same_log(plans, enc0, rate):
    """A discrete-event run that scans only at next_event_us (rounded up to the scan grid, plus a
    scan after each host write) logs exactly what scanning every scan logs."""
    cfg = CFG.with_values({"plc.pending_capacity": 16})
    layout, params = Layout.from_config(cfg), FBParams.from_config(cfg)
    writes = sorted((at, k) for k, (*_, at) in enumerate(plans))  # host writes at scan index `at`

    def run(skip: bool):
        r = Rig(layout, params, enc=enc0)
        r.beat()
        start = r.now
        k, total, w = 0, 800, 0
        while k < total:
            while w < len(writes) and writes[w][0] <= k:
                lane, ahead, mask, dur, _ = plans[writes[w][1]]
                r.publish((lane, enc0 + rate * writes[w][0] + ahead, mask, dur))
                w += 1
            r.now, r.enc = start + k * SCAN, enc0 + rate * k
            r.fb.scan(r.image, r.now, r.enc)
            nxt = k + 1
            if skip:
                t = r.fb.next_event_us(rate * 1e6 / SCAN)
                cand = [total] if t is None else [max(k + 1, -(-(t - start) // SCAN))]
                if w < len(writes):
                    cand.append(writes[w][0])
                nxt = max(k + 1, min(cand))
            k = nxt
        return [rec for rec in r.log()]

    full, skipped = run(False), run(True)
    assert skipped == full
