"""The host side of the PLC handshake (DESIGN §4): plans into the plan ring, fire log back.

    dl = Downloader(transport, layout, cfg)
    dl.connect()                      # identity check; adopts the PLC's write/read/fire indices
    seq = dl.submit(entry, ident)     # queue a plan (seq = the ring index it will occupy)
    dl.publish()                      # write queued entries, then write_index (+ heartbeat)
    for rec, ident in dl.poll(): ...  # new fire-log records, with the ident of their plan
    dl.tick()                         # heartbeat when due (call it at least every heartbeat_s)

Rules: entries are written first (whole entries per request, at most the PDU), `write_index`
last in a write of its own (together with the host heartbeat, its host-owned neighbour); no
PLC-owned byte is ever written. A full ring is backpressure: `publish` re-reads read_index and
waits (heartbeat going) up to plc.ring_full_timeout_s, then raises RingFullError. On a lost
connection it reconnects (up to plc.reconnect_timeout_s), re-reads write_index and resends by
seq: entries the PLC already has (write_index past them) are not sent again, the rest are.
"""
from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

from foundation.config import Config
from host.transport import Transport, TransportError
from plc_logic.codec import Codec, FireRecord, PlanEntry
from plc_logic.layout import FLAGS, STATUS_BIT, Layout

M32 = 0xFFFFFFFF


class DownloadError(Exception):
    """The download cannot go on (identity, full ring, lost PLC); one line for the user."""


class RingFullError(DownloadError):
    pass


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


def outcome(rec: FireRecord) -> str:
    """One word for a fire-log record: fired, clamped, late, watchdog, invalid, cut."""
    f = rec.flags
    if f & FLAGS["invalid"][0]:
        return "invalid"
    if f & FLAGS["late"][0]:
        return "late"
    if f & FLAGS["watchdog"][0]:
        return "watchdog" if f & FLAGS["not_fired"][0] else "cut"
    return "clamped" if f & FLAGS["clamped"][0] else "fired"


def record_json(rec: FireRecord, ident: Any = None) -> dict[str, Any]:
    out: dict[str, Any] = {"id": ident, "seq": rec.seq, "lane": rec.lane, "outcome": outcome(rec),
                           "flags": [n for n, (bit, _) in FLAGS.items() if rec.flags & bit]}
    out.update({k: getattr(rec, k) for k in ("port_mask", "fire_pulse", "on_pulse", "off_pulse", "duration_us")})
    return out


@dataclass
class _Queued:
    entry: PlanEntry
    ident: Any


@dataclass
class Downloader:
    """Plans to one PLC over one transport (not thread-safe: one thread owns it)."""

    transport: Transport
    layout: Layout
    cfg: Config
    note: Callable[[str], None] = lambda msg: None
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    write_index: int | None = None  # what the PLC has published (None until connected)
    read_index: int = 0
    heartbeat: int = 0
    fire_seen: int = 0
    queue: deque = field(default_factory=deque)
    inflight: dict[int, Any] = field(default_factory=dict)  # seq -> ident, published, not logged
    status: dict[str, int] = field(default_factory=dict)
    _hb_at: float = -1e9

    def __post_init__(self) -> None:
        self.codec = Codec(self.layout)
        p = self.cfg.plc
        self.heartbeat_s, self.full_timeout_s = p.heartbeat_s, p.ring_full_timeout_s
        self.reconnect_timeout_s, self.poll_s = p.reconnect_timeout_s, max(p.scan_s, 0.0005)
        self._wi_off = self.layout.field("write_index").offset
        self._hb_off = self.layout.field("host_heartbeat").offset
        assert self._hb_off == self._wi_off + 4, "publish writes write_index and host_heartbeat together"
        self.connected = False

    # --- connection -----------------------------------------------------------------------
    def connect(self) -> None:
        self.transport.connect()
        self.connected = True
        self._sync()

    def close(self) -> None:
        self.transport.close()
        self.connected = False

    def _sync(self) -> None:
        """Check identity, read the indices, reconcile the queue with the PLC's write_index."""
        c = self.codec
        buf = self.transport.read(0, c.header_size)
        problems = c.identity_problems(buf)
        if problems:
            raise DownloadError(f"{self.transport.url}: not the flexsort data block of this configuration: "
                                + "; ".join(problems)
                                + " (is the PLC program loaded and running, built from `flexsort plc export` "
                                  "with the same belt.lanes and [plc] capacities?)")
        wi, ri = c.get(buf, "write_index"), c.get(buf, "read_index")
        if (wi - ri) & M32 > self.layout.ring_capacity:
            raise DownloadError(f"{self.transport.url}: write_index {wi} - read_index {ri} exceeds the ring capacity "
                                f"{self.layout.ring_capacity}: the data block is inconsistent (PLC not started?)")
        self.read_index = ri
        self.heartbeat = c.get(buf, "host_heartbeat")
        if self.write_index is None:
            self.fire_seen = c.get(buf, "fire_index")
        elif not self._reconcile(wi):
            self.fire_seen = c.get(buf, "fire_index")
        self.write_index = wi
        self._renumber()

    def _reconcile(self, wi: int) -> bool:
        """Account for what the PLC has; False when its write_index makes no sense to us."""
        published = (wi - self.write_index) & M32
        if published == 0:
            return True
        if published <= len(self.queue):  # a publish reached the PLC before the link dropped
            for _ in range(published):
                q = self.queue.popleft()
                self.inflight[q.entry.seq] = q.ident
            return True
        self.note(f"{self.transport.url}: write_index is {wi}, expected {self.write_index}: the PLC restarted "
                  f"or another host writes; {len(self.queue)} queued plans get new seqs, "
                  f"{len(self.inflight)} published plans may be lost")
        self.inflight.clear()
        return False

    def _renumber(self) -> None:
        for k, q in enumerate(self.queue):
            seq = (self.write_index + k) & M32
            if q.entry.seq != seq:
                q.entry = q.entry._replace(seq=seq)

    def _recover(self, why: TransportError) -> None:
        """Reconnect until plc.reconnect_timeout_s; DownloadError when it does not come back."""
        deadline = self.clock() + self.reconnect_timeout_s
        self.note(f"{why}; reconnecting")
        delay = 0.05
        while True:
            try:
                self.transport.close()
                self.transport.connect()
                self._sync()
                self.note(f"{self.transport.url}: reconnected; resending from seq {self.write_index}")
                return
            except TransportError as e:
                if self.clock() + delay > deadline:
                    raise DownloadError(f"{e} (gave up after {self.reconnect_timeout_s} s)") from None
                self.sleep(delay)
                delay = min(delay * 2, 0.5)

    def _retrying(self, fn: Callable[[], Any]) -> Any:
        while True:
            try:
                return fn()
            except TransportError as e:
                self._recover(e)

    # --- plans ----------------------------------------------------------------------------
    def submit(self, lane: int, fire_pulse: int, port_mask: int, duration_us: int, ident: Any = None) -> int:
        """Queue one plan; its seq (final unless the PLC's indices reset before it is published)."""
        if self.write_index is None:
            raise DownloadError("not connected")
        seq = (self.write_index + len(self.queue)) & M32
        self.queue.append(_Queued(PlanEntry(seq, lane, fire_pulse, port_mask, duration_us), ident))
        return seq

    @property
    def pending(self) -> int:
        """Plans queued, not yet published."""
        return len(self.queue)

    def publish(self) -> int:
        """Publish everything queued (waiting on a full ring); the number published."""
        done = 0
        while self.queue:
            done += self._retrying(self._publish_some)
        return done

    def _free(self) -> int:
        return self.layout.ring_capacity - ((self.write_index - self.read_index) & M32)

    def _publish_some(self) -> int:
        if self._free() <= 0:
            self._wait_free()
        n = min(self._free(), len(self.queue))
        batch = [self.queue[k].entry for k in range(n)]
        self._write_entries(batch)
        wi = (self.write_index + n) & M32
        self.heartbeat = (self.heartbeat + 1) & M32
        self.transport.write(self._wi_off, self.codec.host_block.pack(wi, self.heartbeat))
        self._hb_at = self.clock()
        self.write_index = wi
        for _ in range(n):
            q = self.queue.popleft()
            self.inflight[q.entry.seq] = q.ident
        return n

    def _write_entries(self, batch: list[PlanEntry]) -> None:
        """Whole entries per request, split where the ring wraps."""
        lay, stride = self.layout, self.layout.ring.stride
        per_write = max(1, self.transport.max_write // stride)
        k = 0
        while k < len(batch):
            slot = batch[k].seq % lay.ring_capacity
            n = min(per_write, lay.ring_capacity - slot, len(batch) - k)
            self.transport.write(lay.ring.offset + slot * stride, self.codec.encode_entries(batch[k:k + n]))
            k += n

    def _wait_free(self) -> None:
        deadline = self.clock() + self.full_timeout_s
        delay = self.poll_s
        while True:
            self.read_index = self.codec.get(self.transport.read(self.layout.field("read_index").offset, 4),
                                             "read_index", self.layout.field("read_index").offset)
            if self._free() > 0:
                return
            if self.clock() >= deadline:
                raise RingFullError(f"{self.transport.url}: plan ring full for {self.full_timeout_s} s: the PLC is "
                                    f"not taking entries (read_index stuck at {self.read_index}, write_index "
                                    f"{self.write_index}); {len(self.queue)} plans not published")
            self._beat()
            self.sleep(delay)
            delay = min(delay * 2, 0.05)

    # --- heartbeat and fire log -----------------------------------------------------------
    def _beat(self) -> None:
        if self.clock() - self._hb_at >= self.heartbeat_s:
            self.heartbeat = (self.heartbeat + 1) & M32
            self.transport.write(self._hb_off, self.heartbeat.to_bytes(4, "big"))
            self._hb_at = self.clock()

    def tick(self) -> None:
        """Bump the host heartbeat when it is due (reconnecting when the link is lost)."""
        self._retrying(self._beat)

    def poll(self) -> list[tuple[FireRecord, Any]]:
        """Read the PLC state and every fire-log record written since the last poll."""
        return self._retrying(self._poll)

    def _poll(self) -> list[tuple[FireRecord, Any]]:
        c, lay = self.codec, self.layout
        off = c.plc_state_offset
        buf = self.transport.read(off, c.plc_state_size)
        self.status = {name: c.get(buf, name, off) for name in c.plc_state_names}
        self.read_index = self.status["read_index"]
        if self.status["status"] & STATUS_BIT["ring_error"]:
            raise DownloadError(f"{self.transport.url}: the PLC reports a ring error (write_index - read_index "
                                f"exceeds {lay.ring_capacity}); its read_index is {self.read_index}")
        fi = self.status["fire_index"]
        new = (fi - self.fire_seen) & M32
        if new == 0:
            return []
        if new > lay.fire_log_capacity:
            self.note(f"{self.transport.url}: {new - lay.fire_log_capacity} fire-log records were overwritten "
                      "before they were read")
            self.fire_seen = (fi - lay.fire_log_capacity) & M32
            new = lay.fire_log_capacity
        out = []
        stride = lay.fire_log.stride
        start = self.fire_seen
        while new:
            slot = start % lay.fire_log_capacity
            n = min(new, lay.fire_log_capacity - slot)
            data = self.transport.read(lay.fire_log.offset + slot * stride, n * stride)
            for k in range(n):
                rec = c.decode_record(data, k * stride)
                out.append((rec, self.inflight.pop(rec.seq, None)))
            start, new = (start + n) & M32, new - n
        self.fire_seen = fi
        return out

    def wait_logged(self, timeout_s: float, on_record: Callable[[FireRecord, Any], None]) -> None:
        """Poll (heartbeat going) until every published plan has its fire-log record."""
        deadline = self.clock() + timeout_s
        beat, beat_at = None, self.clock()
        stall = max(1.0, 20 * self.cfg.plc.scan_s)
        while self.inflight:
            for rec, ident in self.poll():
                on_record(rec, ident)
            self.tick()
            if not self.inflight:
                return
            now = self.clock()
            hb = self.status.get("plc_heartbeat")
            if hb != beat:
                beat, beat_at = hb, now
            elif now - beat_at > stall:
                raise DownloadError(f"{self.transport.url}: the PLC is not scanning (plc_heartbeat stuck at {hb} "
                                    f"for {stall:.1f} s); {len(self.inflight)} plans without a fire-log record")
            if now > deadline:
                raise DownloadError(f"{self.transport.url}: {len(self.inflight)} plans without a fire-log record "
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
