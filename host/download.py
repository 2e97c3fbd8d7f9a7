"""The host side of the PLC handshake (README "PLC download"): plans into the plan ring, fire log back.

    dl = Downloader(transport, layout, cfg)
    dl.connect()                      # identity check; adopts the PLC's write/read/fire indices
    seq = dl.submit(lane, pulse, mask, duration_us, ident)   # queue a plan
    dl.publish()                      # write queued entries, then write_index (+ heartbeat)
    for rec, ident in dl.poll(): ...  # new fire-log records, with the ident of their plan
    dl.tick()                         # heartbeat when due (call it at least every heartbeat_s)

The handshake itself is `host.download_core.DownloadCore` (sans-I/O, shared with the HIL); this
module performs its requests over a `host.transport`, reconnects (up to plc.reconnect_timeout_s)
when the link drops, and keeps the outcome of every plan: `lost` holds each plan that can no
longer be blown, with the reason, and `outcomes` counts the fire-log outcomes of our plans.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

from foundation.config import Config
from host.download_core import (DownloadCore, DownloadError, Limits, Logged, Lost, Note, Plan, Read, Resent,
                                RingFull, RingFullError)
from host.fates import Fates, outcome
from host.transport import Transport, TransportError
from plc_logic.codec import FireRecord
from plc_logic.function_block import FBParams
from plc_logic.layout import FLAGS, Layout

__all__ = ["Downloader", "DownloadError", "RingFullError", "BadPlan", "PlanLines", "entry_fields", "outcome",
           "record_json", "lost_json"]

M32 = 0xFFFFFFFF


class BadPlan(ValueError):
    """A plan line that cannot become a plan entry."""


def entry_fields(rec: dict[str, Any], lanes: int) -> tuple[int, int, int, int]:
    """(lane, fire_pulse, port_mask, duration_us) of a `flexsort plan` record, or BadPlan."""

    def integer(name: str, lo: int, hi: int) -> int:
        if name not in rec:
            raise BadPlan(f"missing field {name!r}")
        v = rec[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not v.is_integer()):
            raise BadPlan(f"{name}: must be an integer (got {v!r})")
        v = int(v)
        if not lo <= v <= hi:
            raise BadPlan(f"{name}: {v} is outside [{lo}, {hi}]")
        return v

    lane = integer("lane", 0, lanes - 1)
    pulse = integer("fire_pulse", -2 ** 31, 2 ** 31 - 1)
    mask = integer("port_mask", 1, M32)
    if "blow_s" not in rec:
        raise BadPlan("missing field 'blow_s'")
    blow = rec["blow_s"]
    if isinstance(blow, bool) or not isinstance(blow, (int, float)) or not math.isfinite(blow) or blow <= 0:
        raise BadPlan(f"blow_s: must be a number > 0 (got {blow!r})")
    dur = round(blow * 1e6)
    if not 1 <= dur <= M32:
        raise BadPlan(f"blow_s: {blow} s does not fit a UDINT of microseconds")
    return lane, pulse, mask, dur


def record_json(rec: FireRecord, ident: Any = None) -> dict[str, Any]:
    """A fire-log record as the JSON line of `plc download --wait` and `serve`."""
    out: dict[str, Any] = {"id": ident, "seq": rec.seq, "lane": rec.lane, "outcome": outcome(rec),
                           "flags": [n for n, (bit, _) in FLAGS.items() if rec.flags & bit]}
    out.update({k: getattr(rec, k) for k in ("port_mask", "fire_pulse", "on_pulse", "off_pulse", "duration_us")})
    return out


def lost_json(plan: Plan, reason: str, why: str) -> dict[str, Any]:
    """A plan that can no longer be blown, as a JSON line beside the records (outcome `lost`)."""
    e = plan.entry
    return {"id": plan.ident, "seq": e.seq, "lane": e.lane, "outcome": "lost", "reason": reason, "why": why,
            "port_mask": e.port_mask, "fire_pulse": e.fire_pulse, "duration_us": e.duration_us}


@dataclass
class Downloader:
    """Plans to one PLC over one transport (not thread-safe: one thread owns it)."""

    transport: Transport
    layout: Layout
    cfg: Config
    note: Callable[[str], None] = lambda msg: None
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    on_lost: Callable[[Plan, str, str], None] | None = None  # a plan that can no longer be blown
    fates: Fates = field(default_factory=Fates)  # what became of each of our plans

    def __post_init__(self) -> None:
        p = self.cfg.plc
        self.reconnect_timeout_s = p.reconnect_timeout_s
        self.core = DownloadCore(self.layout, Limits(
            max_write=0, max_read=0, heartbeat=p.heartbeat_s, full_timeout=p.ring_full_timeout_s,
            full_poll=max(p.scan_s, 0.0005), late_tolerance_pulses=FBParams.from_config(self.cfg).late_tolerance_pulses,
            name=str(self.transport.url)))
        self.codec = self.core.codec
        self.connected = False
        self._logged: list[tuple[FireRecord, Any]] = []
        self._full: list[str] = []

    # --- the state the core keeps ---------------------------------------------------------
    @property
    def write_index(self) -> int | None:
        return self.core.write_index

    @property
    def heartbeat(self) -> int:
        return self.core.heartbeat

    @property
    def inflight(self) -> dict[int, Plan]:
        """seq -> plan, published and without a fire-log record yet."""
        return self.core.inflight

    @property
    def status(self) -> dict[str, int]:
        """The PLC-owned header fields as last read."""
        return self.core.status

    @property
    def pending(self) -> int:
        """Plans queued, not yet published."""
        return len(self.core.queue)

    def free(self) -> int:
        """Ring slots free as far as the host knows."""
        return self.core.free()

    def unresolved(self) -> list[Any]:
        """Ids of the plans submitted that have neither a fire-log record nor a reported loss."""
        return self.core.unresolved_idents()

    # --- connection -----------------------------------------------------------------------
    def connect(self) -> None:
        self.transport.connect()
        self._limits()
        self.connected = True
        self.core.connected(self.clock())
        self._drive(lambda: not self.core._sync)

    def close(self) -> None:
        self.transport.close()
        self.connected = False

    def _limits(self) -> None:
        self.core.set_request_sizes(self.transport.max_write, self.transport.max_read)

    def _recover(self, why: TransportError) -> None:
        """Reconnect until plc.reconnect_timeout_s; DownloadError when it does not come back."""
        deadline = self.clock() + self.reconnect_timeout_s
        self.note(f"{why}; reconnecting")
        delay = 0.05
        while True:
            try:
                self.transport.close()
                self.transport.connect()
                self._limits()
                self.core.connected(self.clock())
                self._perform()  # the sync
                self.note(f"{self.transport.url}: reconnected; write_index {self.core.write_index}, "
                          f"{len(self.core.queue)} plans to publish, {len(self.core.inflight)} awaiting their record")
                return
            except TransportError as e:
                self.core.lost()
                if self.clock() + delay > deadline:
                    raise DownloadError(f"{e} (gave up after {self.reconnect_timeout_s} s)") from None
                self.sleep(delay)
                delay = min(delay * 2, 0.5)

    # --- driving the core -----------------------------------------------------------------
    def _perform(self) -> bool:
        """Perform the core's next request; False when it has none now."""
        core = self.core
        req = core.next_request(self.clock())
        if req is None:
            self._events()
            return False
        if isinstance(req, Read):
            answer: bytes | None = self.transport.read(req.offset, req.size)
        else:
            self.transport.write(req.offset, req.data)
            answer = None
        core.receive(answer, self.clock())
        self._events()
        return True

    def _drive(self, done: Callable[[], bool], wait: bool = True) -> None:
        """Perform requests until `done()`; when the core has none, wait for its next time (or
        return, `wait` False)."""
        while not done():
            try:
                performed = self._perform()
            except TransportError as e:
                self.core.lost()
                self._recover(e)
                continue
            if self._full:
                raise RingFullError(self._full.pop())
            if performed:
                continue
            if not wait or done():
                return
            now = self.clock()
            wake = self.core.wake_at(now)
            if wake is None:
                return
            self.sleep(min(max(0.0, wake - now), 0.05))

    def _events(self) -> None:
        for ev in self.core.take_events():
            if isinstance(ev, Logged):
                self._logged.append((ev.record, ev.ident))
                if ev.ident is not None:
                    self.fates.record(ev.record, ev.ident)
            elif isinstance(ev, Lost):
                self.fates.lost(ev.plan, ev.reason)
                self.note(f"lost id {ev.plan.ident!r} (seq {ev.plan.entry.seq}): {ev.why}")
                if self.on_lost is not None:
                    self.on_lost(ev.plan, ev.reason, ev.why)
            elif isinstance(ev, RingFull):
                self._full[:] = [f"{ev.why}; {ev.queued} plans not published"]
            elif isinstance(ev, Resent):
                self.note(f"resending id {ev.plan.ident!r} ({ev.reason}): seq {ev.old_seq} -> {ev.plan.entry.seq}")
            elif isinstance(ev, Note):
                self.note(ev.text)

    # --- plans ----------------------------------------------------------------------------
    def submit(self, lane: int, fire_pulse: int, port_mask: int, duration_us: int, ident: Any = None) -> int:
        """Queue one plan; its seq (final unless the PLC's indices change before it is published)."""
        return self.core.submit(lane, fire_pulse, port_mask, duration_us, ident)

    def publish(self) -> int:
        """Publish everything queued (waiting on a full ring, RingFullError after
        plc.ring_full_timeout_s); the number published."""
        before = len(self.core.queue) + len(self.core._batch)
        self._drive(lambda: not self.core.queue and not self.core._batch)
        return before

    def tick(self) -> None:
        """Bump the host heartbeat when it is due (reconnecting when the link is lost); plans the
        core queued again (a restart's resend) go out too."""
        self._drive(lambda: False, wait=False)

    def poll(self) -> list[tuple[FireRecord, Any]]:
        """Read the PLC state and every fire-log record written since the last poll."""
        self.core.request_poll()
        self._drive(lambda: not self.core._poll and not self.core._fire_reads and not self.core.busy)
        out, self._logged = self._logged, []
        return out

    def wait_logged(self, timeout_s: float, on_record: Callable[[FireRecord, Any], None]) -> None:
        """Poll (heartbeat going) until every plan has its fire-log record (or is reported lost)."""
        deadline = self.clock() + timeout_s
        beat, beat_at = None, self.clock()
        stall = max(1.0, 20 * self.cfg.plc.scan_s)
        while self.core.unresolved:
            for rec, ident in self.poll():
                on_record(rec, ident)
            self.tick()
            if not self.core.unresolved:
                return
            now = self.clock()
            hb = self.status.get("plc_heartbeat")
            if hb != beat:
                beat, beat_at = hb, now
            elif now - beat_at > stall:
                raise DownloadError(f"{self.transport.url}: the PLC is not scanning (plc_heartbeat stuck at {hb} "
                                    f"for {stall:.1f} s); {self.core.unresolved} plans without a fire-log record")
            if now > deadline:
                raise DownloadError(f"{self.transport.url}: {self.core.unresolved} plans without a fire-log record "
                                    f"after {timeout_s} s")
            self.sleep(self.cfg.plc.poll_s)

    def run_batch(self, plans: Iterable[tuple[int, int, int, int, Any]]) -> list[int]:
        """Submit and publish (lane, fire_pulse, port_mask, duration_us, ident) tuples; their seqs."""
        seqs = [self.submit(*p) for p in plans]
        self.publish()
        return seqs


class PlanLines:
    """`flexsort plan` lines → (lane, fire_pulse, port_mask, duration_us, id) for `submit`.
    Coal lines are counted and skipped; error and bad lines are skipped with a note."""

    def __init__(self, lanes: int, note: Callable[[str], None], numbered: bool = True):
        self.lanes, self.note, self.numbered = lanes, note, numbered
        self.line_no = 0
        self.coal = self.errors = self.bad = 0

    def _say(self, msg: str) -> None:
        self.note(f"line {self.line_no}: {msg}" if self.numbered else msg)

    def parse(self, lines: Iterable[bytes | str]) -> list[tuple[int, int, int, int, Any]]:
        out = []
        for raw in lines:
            self.line_no += 1
            if not raw.strip():
                continue
            try:
                rec = json.loads(raw)
                if not isinstance(rec, dict):
                    raise BadPlan("not a JSON object")
            except (ValueError, RecursionError) as e:
                self.bad += 1
                self._say(f"skipped: {e}")
                continue
            if "error" in rec:
                self.errors += 1
                where = f", line {rec['line']}" if "line" in rec else ""
                self._say(f"skipped an error line (id {rec.get('id')!r}{where}): {rec['error']}")
                continue
            if rec.get("class") == "coal":
                self.coal += 1
                continue
            try:
                out.append(entry_fields(rec, self.lanes) + (rec.get("id"),))
            except BadPlan as e:
                self.bad += 1
                self._say(f"skipped (id {rec.get('id')!r}): {e}")
        return out

    def summary(self) -> str:
        return f"skipped {self.coal} coal, {self.errors} error and {self.bad} bad lines"
