"""The PLC handshake as a sans-I/O state machine (README "PLC download"): it never touches a
socket or a clock. A driver asks it for the next request, performs it on its link, and hands
the answer back; `host.download.Downloader` drives it over `host.transport`, the HIL host
(`hil/host.py`) through the simulated link in virtual time, so both run the same handshake.

    core = DownloadCore(layout, limits)
    core.connected(now)                    # after every (re)connect: the next request syncs
    core.submit(lane, pulse, mask, dur_us, ident)
    while (req := core.next_request(now)) is not None:
        answer = link.read(req.offset, req.size) if isinstance(req, Read) else link.write(req.offset, req.data)
        core.receive(answer, now)          # or core.lost() when the link failed meanwhile
    for ev in core.take_events(): ...      # Published, Logged, Lost, Resent, RingFull, Note

Time is whatever unit the driver uses (s for the product, integer µs for the HIL), the same for
`now` and every duration in `Limits`; nothing else is assumed about it.

The rules it keeps: the identity is checked on every sync; `write_index` is adopted from the PLC
and written last, in a request of its own together with the host heartbeat; entries go in whole,
at most `max_write` bytes per request, split at the ring's end; a full ring waits (reading the
header every `full_poll`); after `full_timeout` the core says so (RingFull) and the driver decides
(the product fails with an error and keeps the plans, the HIL drops them). Every
published plan is kept until its fire-log record is read. A restarted PLC (`boot_epoch` changed,
or a fresh block) gets every unlogged plan whose pulse is still more than the late tolerance
ahead again; the others are reported lost with the reason. A backwards `write_index` in the image
(a stale or replayed write) is restored at the next header read; an entry the PLC rejected
because a replayed slot write clobbered it is resent the same way.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple, Union

from plc_logic.codec import Codec, FireRecord, PlanEntry, wrap_i32
from plc_logic.layout import FLAG, STATUS_BIT, Layout

M32 = 0xFFFFFFFF
HALF = 0x80000000
RESTART_FLAG = FLAG.get("restart", 0)  # the FB logs entries pending/blowing at its restart
WATCHDOG_FLAG = FLAG["watchdog"]
NOT_FIRED = FLAG["not_fired"]
INVALID = FLAG["invalid"]


class DownloadError(Exception):
    """The download cannot go on (identity, lost PLC, inconsistent block); one line for the user."""


class RingFullError(DownloadError):
    pass


class Read(NamedTuple):
    offset: int
    size: int
    what: str  # "header" (a sync or a poll), "fire_log"


class Write(NamedTuple):
    offset: int
    data: bytes
    what: str  # "entries", "publish", "heartbeat"


Request = Union[Read, Write]


@dataclass
class Plan:
    """One plan the host owns until its fire-log record is read."""

    entry: PlanEntry
    ident: Any
    resent: int = 0  # times it was published again (restart, clobber, watchdog)


# --- what the core tells its driver -------------------------------------------------------------
class Published(NamedTuple):
    plan: Plan
    at: float  # driver time of the publish acknowledgement


class Logged(NamedTuple):
    record: FireRecord
    ident: Any  # None: a record of no plan of this host (an earlier session's)


class Lost(NamedTuple):
    """A plan that can no longer be blown: `reason` one word (ring_full, restart, clobbered,
    watchdog), `why` the sentence for the operator."""

    plan: Plan
    reason: str
    why: str


class Resent(NamedTuple):
    plan: Plan  # its entry already carries the new seq once published
    old_seq: int
    reason: str


class RingFull(NamedTuple):
    """The ring stayed full for `full_timeout`: the queued plans wait on (the driver may
    `drop_queued` them); the wait starts over."""

    why: str
    queued: int


class Note(NamedTuple):
    text: str


Event = Union[Published, Logged, Lost, Resent, RingFull, Note]


@dataclass(frozen=True)
class Limits:
    """The driver's link and timing, in the driver's time unit."""

    max_write: int  # bytes per write request
    max_read: int  # bytes per read request
    heartbeat: float  # bump the host heartbeat at least this often
    full_timeout: float  # a full ring waits this long, then the queued plans are lost
    full_poll: float  # re-read the header this often while the ring is full
    late_tolerance_pulses: int  # a plan is resendable while its pulse is more than this ahead
    name: str = "PLC"  # in messages: the URL
    unit: str = "s"  # of the times, in messages


@dataclass
class DownloadCore:
    """The host side of the handshake for one PLC; see the module docstring."""

    layout: Layout
    limits: Limits
    write_index: int | None = None  # what the PLC has published (None before the first sync)
    read_index: int = 0
    heartbeat: int = 0
    fire_seen: int = 0
    encoder: int | None = None  # the PLC's count at the last header read
    epoch: int | None = None  # the PLC's boot_epoch at the last header read
    status: dict[str, int] = field(default_factory=dict)
    queue: deque[Plan] = field(default_factory=deque)  # submitted, not yet published
    inflight: dict[int, Plan] = field(default_factory=dict)  # seq -> published, no record yet

    def __post_init__(self) -> None:
        lay = self.layout
        self.codec = Codec(lay)
        self._wi_off = lay.field("write_index").offset
        self._hb_off = lay.field("host_heartbeat").offset
        assert self._hb_off == self._wi_off + 4, "a publish writes write_index and host_heartbeat together"
        self._has_epoch = any(f.name == "boot_epoch" for f in lay.header)
        self._stride = lay.ring.stride
        self._events: deque[Event] = deque()
        self._sync = False  # the next request reads the header as a sync
        self._poll = False  # a header read (and the new fire-log records) is wanted
        self._outstanding: Request | None = None
        self._batch: list[Plan] = []  # being written; published by the publish write
        self._batch_written = 0  # entries of the batch written so far
        self._fire_reads: deque[tuple[int, int]] = deque()  # (first fire index, count) still to read
        self._fire_target = 0
        self._repair = False  # the image's write_index is behind ours: publish ours again
        self._full_since: float | None = None
        self._full_beat: int | None = None  # plc_heartbeat when the ring was found full
        self._header_at: float | None = None  # time of the last header read (a full ring's poll)
        self._hb_at: float | None = None

    # --- driver side: the link ------------------------------------------------------------------
    def connected(self, now: float) -> None:
        """The link is (again) up: the next request reads the header and reconciles. The
        heartbeat period runs from the first connect (a reconnect beats as soon as it is due)."""
        self._sync, self._outstanding = True, None
        if self._hb_at is None:
            self._hb_at = now

    def lost(self) -> None:
        """The outstanding request failed; whether it took effect is unknown. The batch being
        written goes back to the queue's front; the next sync finds out what the PLC has."""
        self._outstanding = None
        if self._batch:
            self.queue.extendleft(reversed(self._batch))
            self._batch, self._batch_written = [], 0
        self._fire_reads.clear()
        self._sync = True

    def request_poll(self) -> None:
        """Read the header and every new fire-log record at the next chance."""
        self._poll = True

    def _wi(self) -> int:
        """write_index, once known (every caller runs after the first sync)."""
        if self.write_index is None:
            raise DownloadError(f"{self.limits.name}: not connected")
        return self.write_index

    def set_request_sizes(self, max_write: int, max_read: int) -> None:
        """The request sizes the connection negotiated (S7: by the PDU)."""
        self.limits = replace(self.limits, max_write=max_write, max_read=max_read)

    @property
    def busy(self) -> bool:
        """A request is awaiting its answer."""
        return self._outstanding is not None

    def take_events(self) -> list[Event]:
        out = list(self._events)
        self._events.clear()
        return out

    def next_request(self, now: float) -> Request | None:
        """The request to perform now, or None: nothing before `wake_at(now)` (or new input)."""
        if self._outstanding is not None:
            return self._outstanding
        req = self._choose(now)
        self._outstanding = req
        return req

    def wake_at(self, now: float) -> float | None:
        """When the core next wants to send, if nothing new comes in (None: only on new input)."""
        if self.write_index is None and not self._sync:
            return None
        times = [self._hb_at + self.limits.heartbeat] if self._hb_at is not None else []
        if self.queue and self._full_since is not None and self._header_at is not None:
            times.append(min(self._header_at + self.limits.full_poll, self._full_since + self.limits.full_timeout))
        return min(times) if times else None

    def receive(self, answer: bytes | None, now: float) -> None:
        """The answer to the outstanding request: the bytes read, or None for a write's ack."""
        req, self._outstanding = self._outstanding, None
        if req is None:
            raise RuntimeError("receive() without an outstanding request")
        if isinstance(req, Read):
            assert answer is not None and len(answer) == req.size, "a read answers with its bytes"
            if req.what == "header":
                self._on_header(answer, now)
            else:
                self._on_fire_log(req, answer)
            return
        if req.what == "publish":  # it bumps the heartbeat too, but the period runs on its own
            self._repair = False
            for plan in self._batch:
                self.inflight[plan.entry.seq] = plan
                self._events.append(Published(plan, now))
            if self._batch:
                self.write_index = (self._wi() + len(self._batch)) & M32
            self._batch, self._batch_written = [], 0
        elif req.what == "entries":
            self._batch_written += len(req.data) // self._stride
        elif req.what == "heartbeat":
            self._hb_at = now

    # --- plans ------------------------------------------------------------------------------------
    def submit(self, lane: int, fire_pulse: int, port_mask: int, duration_us: int, ident: Any = None) -> int:
        """Queue one plan; its seq (final unless the PLC's indices change before it is published)."""
        if self.write_index is None:
            raise DownloadError("not connected")
        seq = (self.write_index + len(self._batch) + len(self.queue)) & M32
        self.queue.append(Plan(PlanEntry(seq, lane, fire_pulse, port_mask, duration_us), ident))
        return seq

    @property
    def unresolved(self) -> int:
        """Plans submitted that have no fire-log record (nor a reported loss) yet."""
        return len(self.queue) + len(self._batch) + len(self.inflight)

    def unresolved_idents(self) -> list[Any]:
        plans = sorted(self.inflight.values(), key=lambda p: (p.entry.seq - self.fire_seen) & M32)
        return [p.ident for p in plans + self._batch + list(self.queue)]

    def free(self) -> int:
        """Ring slots free as far as the host knows."""
        if self.write_index is None:
            return 0
        return self.layout.ring_capacity - ((self.write_index - self.read_index) & M32)

    # --- choosing the next request ------------------------------------------------------------
    def _choose(self, now: float) -> Request | None:
        if self._sync:
            return Read(0, self.codec.header_size, "header")
        if self.write_index is None:
            return None
        if self._batch:
            return self._batch_request()
        if self._fire_reads:
            first, n = self._fire_reads[0]
            per = max(1, self.limits.max_read // self.layout.fire_log.stride)
            n = min(n, per)
            slot = first % self.layout.fire_log_capacity
            return Read(self.layout.fire_log.offset + slot * self.layout.fire_log.stride,
                        n * self.layout.fire_log.stride, "fire_log")
        if self._repair:
            return self._publish_request()
        if self.queue and self.free() > 0:  # the publish carries a heartbeat too
            return self._start_batch()
        if self._hb_at is not None and now - self._hb_at >= self.limits.heartbeat:
            self.heartbeat = (self.heartbeat + 1) & M32
            return Write(self._hb_off, self.heartbeat.to_bytes(4, "big"), "heartbeat")
        if self._poll:
            return Read(0, self.codec.header_size, "header")
        if not self.queue:
            return None
        if self.free() <= 0:
            if self._full_since is None:
                self._full_since, self._full_beat = now, self.status.get("plc_heartbeat")
            if now - self._full_since >= self.limits.full_timeout:
                self._ring_full()
                return None
            if self._header_at is None or self._header_at < self._full_since \
                    or now - self._header_at >= self.limits.full_poll:
                return Read(0, self.codec.header_size, "header")
            return None
        return None

    def _start_batch(self) -> Write:
        self._full_since = None
        n = min(self.free(), len(self.queue))
        self._batch = [self.queue.popleft() for _ in range(n)]
        self._batch_written = 0
        return self._batch_request()

    def _batch_request(self) -> Write:
        """The next entries of the batch (whole entries, split at the ring's end), then the publish."""
        k = self._batch_written
        if k >= len(self._batch):
            return self._publish_request()
        cap = self.layout.ring_capacity
        slot = self._batch[k].entry.seq % cap
        n = min(max(1, self.limits.max_write // self._stride), cap - slot, len(self._batch) - k)
        data = self.codec.encode_entries([p.entry for p in self._batch[k:k + n]])
        return Write(self.layout.ring.offset + slot * self._stride, data, "entries")

    def _publish_request(self) -> Write:
        wi = (self._wi() + len(self._batch)) & M32
        self.heartbeat = (self.heartbeat + 1) & M32
        return Write(self._wi_off, self.codec.host_block.pack(wi, self.heartbeat), "publish")

    def _ring_full(self) -> None:
        st = self.status
        scanning = st.get("plc_heartbeat") != self._full_beat
        pending_full = scanning and st.get("status", 0) & STATUS_BIT["pending_full"]
        cause = (f"the PLC's pending table is full ({st.get('pending', 0)} of {self.layout.pending_capacity} "
                 "plans waiting for their pulse)" if pending_full else
                 f"the PLC is not taking entries (read_index stuck at {self.read_index}"
                 + ("" if scanning else f"; plc_heartbeat stuck at {st.get('plc_heartbeat')}: is it scanning?")
                 + ")")
        why = (f"{self.limits.name}: plan ring full for {self.limits.full_timeout:g} {self.limits.unit}: {cause}; "
               f"write_index {self.write_index}")
        self._events.append(RingFull(why, len(self.queue)))
        self._full_since = None

    def drop_queued(self, reason: str, why: str) -> None:
        """Give up every plan not yet published (each reported Lost)."""
        while self.queue:
            self._events.append(Lost(self.queue.popleft(), reason, why))

    # --- answers ------------------------------------------------------------------------------
    def _on_header(self, buf: bytes, now: float) -> None:
        c, lay = self.codec, self.layout
        problems = c.identity_problems(buf)
        if problems:
            raise DownloadError(f"{self.limits.name}: not the flexsort data block of this configuration: "
                                + "; ".join(problems)
                                + " (is the PLC program loaded and running, built from `flexsort plc export` "
                                  "with the same belt.lanes and [plc] capacities?)")
        h = {f.name: c.get(buf, f.name) for f in lay.header if f.value is None}
        before, self.status = self.status, h
        self._header_at = now
        wi, ri, fi = h["write_index"], h["read_index"], h["fire_index"]
        epoch = h.get("boot_epoch")
        sync, self._sync = self._sync, False
        self._poll = False
        first = self.write_index is None
        restarted = not first and self._restart_seen(h, before, epoch)
        self.epoch = epoch
        self.encoder = h["encoder"]
        if first:
            if (wi - ri) & M32 > lay.ring_capacity:
                raise DownloadError(f"{self.limits.name}: write_index {wi} - read_index {ri} exceeds the ring "
                                    f"capacity {lay.ring_capacity}: the data block is inconsistent (PLC not started?)")
            self.write_index, self.read_index, self.fire_seen = wi, ri, fi
            self.heartbeat = h["host_heartbeat"]
            self._renumber()
            return
        if restarted:
            self._restarted(wi, ri, fi, epoch)
            return
        self.read_index = ri
        if wi != self.write_index:
            ahead = (wi - self._wi()) & M32
            if sync and 0 < ahead <= len(self.queue):  # our publish reached the PLC before the link dropped
                for _ in range(ahead):
                    plan = self.queue.popleft()
                    self.inflight[plan.entry.seq] = plan
                    self._events.append(Published(plan, now))
                self.write_index = wi
            elif ahead >= HALF:
                self._events.append(Note(f"{self.limits.name}: write_index is {wi}, ours is {self.write_index} "
                                         "(a stale or replayed write moved it back); restoring it"))
                self._repair = True
            else:
                self._restarted(wi, ri, fi, epoch, f"write_index is {wi}, expected {self.write_index}: "
                                                   "another host writes, or the block was reloaded")
                return
        elif h["status"] & STATUS_BIT["ring_error"] and (wi - ri) & M32 > lay.ring_capacity:
            raise DownloadError(f"{self.limits.name}: the PLC reports a ring error (write_index {wi} - read_index "
                                f"{ri} exceeds {lay.ring_capacity})")
        if sync:
            self.heartbeat = h["host_heartbeat"]
        self._renumber()
        self._schedule_fire_reads(fi)

    def _restart_seen(self, h: dict[str, int], before: dict[str, int], epoch: int | None) -> bool:
        """Whether the PLC restarted since the last header read: its boot_epoch changed, or a
        counter the FB only ever moves forward went back (a fresh block), or the host-owned
        fields are a fresh block's zeros, which no write of ours leaves (a publish bumps the
        heartbeat)."""
        if self._has_epoch and self.epoch is not None and epoch != self.epoch:
            return True
        back = [(h["fire_index"], self.fire_seen), (h["read_index"], self.read_index)]
        back += [(h[k], before[k]) for k in ("plc_heartbeat", "stale_writes") if k in h and k in before]
        if any((now - then) & M32 >= HALF for now, then in back):
            return True
        return h["write_index"] == 0 and h["host_heartbeat"] == 0 and self.write_index != 0

    def _schedule_fire_reads(self, fi: int) -> None:
        cap = self.layout.fire_log_capacity
        new = (fi - self.fire_seen) & M32
        if new == 0:
            return
        if new > cap:
            self._events.append(Note(f"{self.limits.name}: {new - cap} fire-log records were overwritten before "
                                     "they were read"))
            self.fire_seen = (fi - cap) & M32
            new = cap
        start = self.fire_seen
        self._fire_reads.clear()
        while new:
            n = min(new, cap - start % cap)
            self._fire_reads.append((start, n))
            start, new = (start + n) & M32, new - n
        self._fire_target = fi

    def _on_fire_log(self, req: Read, data: bytes) -> None:
        stride = self.layout.fire_log.stride
        first, n = self._fire_reads.popleft()
        got = len(data) // stride
        if got < n:
            self._fire_reads.appendleft(((first + got) & M32, n - got))
        for k in range(got):
            self._on_record(self.codec.decode_record(data, k * stride))
        self.fire_seen = (first + got) & M32

    def _on_record(self, rec: FireRecord) -> None:
        if rec.flags & INVALID:
            self._clobbered(rec)
            return
        plan = self.inflight.get(rec.seq)
        if plan is None or (plan.entry.lane, plan.entry.fire_pulse) != (rec.lane, rec.fire_pulse):
            self._events.append(Logged(rec, None))
            return
        del self.inflight[rec.seq]
        if rec.flags & NOT_FIRED and rec.flags & (RESTART_FLAG | WATCHDOG_FLAG):
            reason = "restart" if rec.flags & RESTART_FLAG else "watchdog"
            if self._resend(plan, reason):
                return
        self._events.append(Logged(rec, plan.ident))

    def _clobbered(self, rec: FireRecord) -> None:
        """An `invalid` record: the host never writes an invalid entry, so a replayed old slot
        write overwrote one of ours in that slot before the PLC took it (the record carries the
        replayed entry). The victim is our latest plan of that slot the PLC has taken."""
        cap = self.layout.ring_capacity
        cands = [s for s in self.inflight if s % cap == rec.seq % cap and s != rec.seq
                 and (self.read_index - s - 1) & M32 < HALF]
        if not cands:
            self._events.append(Logged(rec, None))
            return
        victim = max(cands, key=lambda s: (s - self.read_index) & M32)
        plan = self.inflight.pop(victim)
        self._events.append(Note(f"{self.limits.name}: seq {victim} (id {plan.ident!r}) was rejected: a replayed "
                                 f"write of seq {rec.seq} overwrote its ring slot"))
        if not self._resend(plan, "clobbered"):
            self._events.append(Lost(plan, "clobbered", f"a replayed write overwrote its ring slot and its pulse "
                                                        f"is past (seq {victim})"))

    def _ahead(self, plan: Plan) -> bool:
        return self.encoder is not None and \
            wrap_i32(plan.entry.fire_pulse - self.encoder) > self.limits.late_tolerance_pulses

    def _resend(self, plan: Plan, reason: str) -> bool:
        """Queue `plan` again when its pulse is still far enough ahead; False when it is not."""
        if not self._ahead(plan):
            return False
        old = plan.entry.seq
        plan.resent += 1
        self.queue.appendleft(plan)
        self._renumber()
        self._events.append(Resent(plan, old, reason))
        return True

    def _restarted(self, wi: int, ri: int, fi: int, epoch: int | None, what: str = "") -> None:
        """The PLC restarted. With its block kept (write_index as ours) the FB logs what it dropped
        (`restart` records) and the ring goes on; with a fresh block every unlogged plan is
        resent when still ahead, else reported lost."""
        what = what or (f"boot_epoch {epoch}" if epoch is not None else f"fire_index went back to {fi}")
        kept = wi == self.write_index and (fi - self.fire_seen) & M32 < HALF
        self.read_index = ri
        if kept:
            self._events.append(Note(f"{self.limits.name}: the PLC restarted ({what}) with its data block kept"))
            self._schedule_fire_reads(fi)
            self._renumber()
            return
        unlogged = sorted(self.inflight.values(), key=lambda p: (p.entry.seq - self.fire_seen) & M32)
        self.inflight.clear()
        self.write_index, self.fire_seen = wi, fi
        resend = [p for p in unlogged if self._ahead(p)]
        why = (f"the PLC restarted ({what}) before its fire-log record was read and its pulse is no longer "
               f"more than the late tolerance ahead: it may or may not have fired")
        for plan in unlogged:
            if not self._ahead(plan):
                self._events.append(Lost(plan, "restart", why))
        old = [p.entry.seq for p in resend]
        for plan in reversed(resend):
            plan.resent += 1
            self.queue.appendleft(plan)
        self._renumber()
        for plan, seq in zip(resend, old):
            self._events.append(Resent(plan, seq, "restart"))
        self._events.append(Note(f"{self.limits.name}: the PLC restarted ({what}); {len(resend)} plans resent, "
                                 f"{len(unlogged) - len(resend)} past recovery, {len(self.queue) - len(resend)} "
                                 f"queued get new seqs"))

    def _renumber(self) -> None:
        """Queued plans take the seqs after write_index (the batch in flight comes first)."""
        base = (self._wi() + len(self._batch)) & M32
        for k, plan in enumerate(self.queue):
            seq = (base + k) & M32
            if plan.entry.seq != seq:
                plan.entry = plan.entry._replace(seq=seq)
