"""The host: frames of detections in (or NIR lines and depth frames through the real fuser), plans
by the strategy, downloaded into the PLC's plan ring over the link, all as SimPy processes.

The download is the product's own handshake, `host.download_core.DownloadCore`, driven here in
virtual time (µs) through the simulated link: one connection, one request at a time, each
waiting for its answer; the core decides what to send (entries in requests of at most
`network.max_request_bytes`, the publish, the heartbeat every `plc.heartbeat_s`, header reads
while the ring is full). The rig's policy on a ring full for `plc.ring_full_timeout_s`: drop
the plans still queued (the line goes on).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Generator

import numpy as np
import simpy

from hil.belt import US
from hil.network import Link
from hil.plc import SoftPlc
from hil.strategies import Batch, Strategy
from hil.vision import Detections

if TYPE_CHECKING:
    from hil.depth_path import DepthPath
from foundation.config import Config
from host.download_core import DownloadCore, Event, Limits, Lost, Published, Read, Request, Resent, RingFull
from plc_logic.codec import PlanEntry
from plc_logic.function_block import FBParams
from plc_logic.layout import Layout


@dataclass
class PlanLog:
    """What the host decided per piece (arrays indexed by piece; -1 / NaN where none)."""

    n: int
    seq: np.ndarray = field(init=False)
    lane: np.ndarray = field(init=False)
    fire_pulse: np.ndarray = field(init=False)
    port_mask: np.ndarray = field(init=False)
    ports: np.ndarray = field(init=False)
    blow_s: np.ndarray = field(init=False)
    predicted_x_m: np.ndarray = field(init=False)
    saturated: np.ndarray = field(init=False)
    x0_m: np.ndarray = field(init=False)
    lead_m: np.ndarray = field(init=False)
    published_us: np.ndarray = field(init=False)
    inputs: np.ndarray = field(init=False)  # (n, 4): a, b, h, x_m the plan was made from
    source: dict = field(default_factory=dict)  # piece -> "cameras" | "fused" | "fused nir-only" ...
    dropped: np.ndarray = field(init=False)
    error: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.n
        self.seq = np.full(n, -1, dtype=np.int64)
        self.lane = np.full(n, -1, dtype=np.int64)
        self.fire_pulse = np.zeros(n, dtype=np.int64)
        self.port_mask = np.zeros(n, dtype=np.int64)
        self.ports = np.zeros(n, dtype=np.int64)
        self.blow_s = np.full(n, np.nan)
        self.predicted_x_m = np.full(n, np.nan)
        self.saturated = np.zeros(n, dtype=bool)
        self.x0_m = np.full(n, np.nan)
        self.lead_m = np.full(n, np.nan)
        self.published_us = np.full(n, -1, dtype=np.int64)
        self.inputs = np.full((n, 4), np.nan)
        self.dropped = np.zeros(n, dtype=bool)


class LinkLost(Exception):
    """The request got no answer within `plc.timeout_s` (the link or the PLC is down)."""


RETRY_US = 50_000  # a lost connection is tried again after this (as host.download's first retry)


class Host:
    """The host service of the rig."""

    def __init__(self, env: simpy.Environment, cfg: Config, plc: SoftPlc | None, link: Link | None,
                 lanes: np.ndarray, det: Detections, depth: "DepthPath | None" = None,
                 layout: Layout | None = None):
        self.env, self.cfg, self.plc, self.link = env, cfg, plc, link
        self.lanes = lanes
        self.det = det
        self.depth = depth
        self.strategy = Strategy(cfg, det)
        self.log = PlanLog(len(lanes))
        self.seq_piece: dict[int, int] = {}
        self.frames = simpy.Store(env)
        self.conn = simpy.Resource(env, capacity=1)
        lay = layout if layout is not None else plc.layout if plc is not None else None
        assert lay is not None, "a layout, or the PLC's"
        self.max_request = max(lay.ring.stride, cfg.network.max_request_bytes // lay.ring.stride * lay.ring.stride)
        self.compute_us = round(cfg.host.compute_s * US)
        self.heartbeat_us = max(1, round(cfg.plc.heartbeat_s * US))
        self.poll_us = max(1, round(cfg.plc.poll_s * US))
        self.stall = (round(cfg.host.stall_at_s * US), round(cfg.host.stall_s * US)) if cfg.host.stall_s > 0 else None
        self.core = DownloadCore(lay, Limits(
            max_write=self.max_request, max_read=self.max_request, heartbeat=self.heartbeat_us,
            full_timeout=round(cfg.plc.ring_full_timeout_s * US), full_poll=self.poll_us,
            late_tolerance_pulses=FBParams.from_config(cfg).late_tolerance_pulses, name="PLC", unit="µs"))
        self.requests = 0
        self.timeout_us = max(1, round(cfg.plc.timeout_s * US))
        self.on_events: Callable[[list[Event]], None] | None = None  # every event of the core (hil.faults)
        self.poll_fire_log = False  # read the fire log every plc.poll_s (hil.faults: to recover as serve does)
        self._kick = env.event()  # new plans for the connection
        self._progress = env.event()  # plans published or lost
        self.procs = (env.process(self.run()), env.process(self.beat()))

    # -- the link -----------------------------------------------------------------------------
    def _perform(self, req: Request) -> Generator[simpy.Event, None, bytes | None]:
        """One request over the link: it reaches the PLC, the answer comes back."""
        env, link, plc = self.env, self.link, self.plc
        assert link is not None and plc is not None, "the emulated link and PLC (real time brings its own)"
        now = int(env.now)
        arrive = link.one_way(now, "up")
        answer = None
        if not link.up(arrive):  # a fault cut the link or the PLC is off: no answer comes
            yield env.timeout(self.timeout_us)
            raise LinkLost
        if isinstance(req, Read):
            yield env.timeout(arrive - now)
            answer = plc.read_bytes(req.offset, req.size)
            back = link.one_way(int(env.now), "down")
        else:
            plc.deliver(arrive, req.offset, req.data)
            back = link.one_way(arrive, "down")
        self.requests += 1
        if not link.up(back):  # it got there, its answer did not
            yield env.timeout(max(0, now + self.timeout_us - env.now))
            raise LinkLost
        yield env.timeout(back - env.now)
        return answer

    def _stalled(self) -> Generator[simpy.Event, None, None]:
        """The host hangs (scenario `host.stall_*`): nothing is sent meanwhile."""
        if self.stall is not None:
            start, length = self.stall
            if start <= self.env.now < start + length:
                yield self.env.timeout(start + length - self.env.now)

    # -- processes ----------------------------------------------------------------------------
    def beat(self) -> Generator[simpy.Event, Any, None]:
        """The connection: whatever the download core asks for, one request at a time. A fault
        driver uses the same core: `core.lost()` when the link drops, `core.connected(now)` when
        it is back, a fresh `DownloadCore` for a new host session."""
        env, core = self.env, self.core
        core.connected(env.now)
        polled = env.now
        while True:
            yield from self._stalled()
            if self.poll_fire_log and core.inflight and env.now - polled >= self.poll_us:
                core.request_poll()  # as `serve`: the records tell of cancels and restarts
                polled = env.now
            req = core.next_request(env.now)
            self._events(core.take_events())
            if req is None:
                wake = core.wake_at(env.now)
                if self.poll_fire_log and core.inflight:
                    wake = polled + self.poll_us if wake is None else min(wake, polled + self.poll_us)
                if not self._kick.triggered:
                    yield self._kick if wake is None else env.timeout(max(1, wake - env.now)) | self._kick
                self._kick = env.event()
                continue
            try:
                answer = yield from self._perform(req)
            except LinkLost:  # as host.download: reconnect, the core syncs
                core.lost()
                yield env.timeout(RETRY_US)
                core.connected(env.now)
                continue
            core.receive(answer, env.now)
            self._events(core.take_events())

    def _events(self, events: list[Event]) -> None:
        if self.on_events is not None and events:
            self.on_events(events)
        log, moved = self.log, False
        for ev in events:
            if isinstance(ev, Published):
                i = ev.plan.ident
                log.seq[i] = ev.plan.entry.seq
                self.seq_piece[ev.plan.entry.seq] = i
                log.published_us[i] = ev.at
                moved = True
            elif isinstance(ev, RingFull):  # the rig's policy: the plans are dropped, the line goes on
                self.core.drop_queued("ring_full", ev.why)
                self._events(self.core.take_events())
            elif isinstance(ev, Lost):
                log.dropped[ev.plan.ident] = True
                moved = True
            elif isinstance(ev, Resent):
                self.seq_piece.pop(ev.old_seq, None)
        if moved and not self._progress.triggered:
            self._progress.succeed()

    def run(self) -> Generator[simpy.Event, Any, None]:
        det, depth = self.det, self.depth
        while True:
            kind, item = yield self.frames.get()
            if depth is None:  # the emulated cameras' reports, straight
                gangue = item[det.nir_gangue[item]]
                if not len(gangue):
                    continue
                batch = self.strategy.direct(gangue)
            else:  # the real fusion path
                records = depth.feed_nir(item) if kind == "nir" else depth.feed_frame(item)
                records = [r for r in records if r["class"] == "gangue"]
                if not records:
                    continue
                batch = Batch.of_records(records)
            yield from self._stalled()
            if self.compute_us:
                yield self.env.timeout(self.compute_us)
            plans = self.strategy.plan(batch)
            log = self.log
            ok = []
            for k, i in enumerate(batch.idx.tolist()):
                if plans.error[k] is not None:
                    log.error[i] = plans.error[k]
                    continue
                log.fire_pulse[i] = int(plans.fire_pulse[k])
                log.port_mask[i] = int(plans.port_mask[k])
                log.ports[i] = int(plans.ports[k])
                log.blow_s[i] = float(plans.blow_s[k])
                log.predicted_x_m[i] = float(plans.predicted_x_m[k])
                log.saturated[i] = bool(plans.saturated[k])
                log.x0_m[i] = float(plans.x0_m[k])
                log.lead_m[i] = self.cfg.geometry.camera_to_discharge_m - float(batch.x_m[k]) + float(plans.x0_m[k])
                log.lane[i] = int(self.lanes[i]) if depth is None else int(records[k]["lane"])
                log.inputs[i] = (batch.a_m[k], batch.b_m[k], batch.h_m[k], batch.x_m[k])
                log.source[i] = "cameras" if depth is None else " ".join(["fused", *records[k]["flags"]])
                ok.append(i)
            if ok:
                yield from self.download(ok)

    def _entry(self, i: int, seq: int) -> PlanEntry:
        log = self.log
        return PlanEntry(seq, int(log.lane[i]), int(log.fire_pulse[i]), int(log.port_mask[i]),
                         max(1, round(float(log.blow_s[i]) * US)))

    def download(self, pieces: list[int]) -> Generator[simpy.Event, Any, None]:
        """Plans for `pieces` to the download core; returns once each is published or dropped."""
        for i in pieces:
            e = self._entry(i, 0)
            self.core.submit(e.lane, e.fire_pulse, e.port_mask, e.duration_us, ident=i)
        if not self._kick.triggered:
            self._kick.succeed()
        log = self.log
        while any(log.published_us[i] < 0 and not log.dropped[i] for i in pieces):
            if self._progress.triggered:
                self._progress = self.env.event()
            yield self._progress
