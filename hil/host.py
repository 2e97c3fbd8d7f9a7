"""The host: frames of detections in (or NIR lines and depth frames through the real fuser), plans
by the strategy, entries downloaded into the PLC's
plan ring over the link, a heartbeat, all as SimPy processes.

The download follows the PLC contract (DESIGN §4): read `read_index` when the ring may be full
(a full ring is backpressure: wait, and after `plc.ring_full_timeout_s` drop the plans), write the
entries (in requests of at most `network.max_request_bytes`), then publish `write_index` (with a
heartbeat, as `host.download` does) in a write of its own. One connection: requests wait for their acknowledgement, one at a time, and the
heartbeat (`plc.heartbeat_s`) shares it.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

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
from plc_logic.codec import Codec, PlanEntry
from plc_logic.layout import Layout

M32 = 0xFFFFFFFF
_U32 = struct.Struct(">I")
_PUBLISH = struct.Struct(">II")  # write_index, host_heartbeat (adjacent in the layout)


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
        lay = layout if layout is not None else plc.layout
        self.codec = Codec(lay)
        self.capacity = lay.ring_capacity
        self.stride = lay.ring.stride
        self.ring_offset = lay.ring.offset
        self.wi_offset = lay.field("write_index").offset
        self.hb_offset = lay.field("host_heartbeat").offset
        assert self.hb_offset == self.wi_offset + 4, "a publish writes write_index and host_heartbeat together"
        self.max_request = max(self.stride, cfg.network.max_request_bytes // self.stride * self.stride)
        self.compute_us = round(cfg.host.compute_s * US)
        self.heartbeat_us = max(1, round(cfg.plc.heartbeat_s * US))
        self.full_timeout_us = round(cfg.plc.ring_full_timeout_s * US)
        self.poll_us = max(1, round(cfg.plc.poll_s * US))
        self.stall = (round(cfg.host.stall_at_s * US), round(cfg.host.stall_s * US)) if cfg.host.stall_s > 0 else None
        self.write_index = 0  # unwrapped
        self.read_index = 0  # unwrapped, as last read
        self.heartbeat = 0
        self.requests = 0
        env.process(self.run())
        env.process(self.beat())

    # -- the link -----------------------------------------------------------------------------
    def _write(self, offset: int, data: bytes):
        """One write request: it reaches the PLC, the acknowledgement comes back."""
        now = self.env.now
        arrive = self.link.one_way(now, "up")
        self.plc.deliver(arrive, offset, data)
        ack = self.link.one_way(arrive, "down")
        self.requests += 1
        yield self.env.timeout(ack - now)

    def _read_read_index(self):
        now = self.env.now
        arrive = self.link.one_way(now, "up")
        yield self.env.timeout(arrive - now)
        ri = self.plc.read("read_index")
        back = self.link.one_way(self.env.now, "down")
        self.requests += 1
        yield self.env.timeout(back - self.env.now)
        self.read_index += (ri - self.read_index) & M32

    def _stalled(self):
        """The host hangs (scenario `host.stall_*`): nothing is sent meanwhile."""
        if self.stall is not None:
            start, length = self.stall
            if start <= self.env.now < start + length:
                yield self.env.timeout(start + length - self.env.now)

    # -- processes ----------------------------------------------------------------------------
    def beat(self):
        while True:
            yield self.env.timeout(self.heartbeat_us)
            yield from self._stalled()
            with self.conn.request() as req:
                yield req
                self.heartbeat = (self.heartbeat + 1) & M32
                yield from self._write(self.hb_offset, _U32.pack(self.heartbeat))

    def run(self):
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

    def download(self, pieces: list[int]):
        """Entries for `pieces` into the ring, then write_index (DESIGN §4)."""
        env, log = self.env, self.log
        with self.conn.request() as req:
            yield req
            n = len(pieces)
            t0 = env.now
            while self.write_index + n - self.read_index > self.capacity:
                yield from self._read_read_index()
                if self.write_index + n - self.read_index <= self.capacity:
                    break
                if env.now - t0 >= self.full_timeout_us:
                    log.dropped[pieces] = True
                    return
                yield env.timeout(self.poll_us)
            entries = []
            for i in pieces:
                seq = self.write_index & M32
                self.write_index += 1
                log.seq[i] = seq
                self.seq_piece[seq] = i
                entries.append(self._entry(i, seq))
            data = self.codec.encode_entries(entries)
            first = entries[0].seq
            pos = 0
            while pos < len(data):  # contiguous ring slots, split at the ring's end and per request
                slot = (first + pos // self.stride) % self.capacity
                room = (self.capacity - slot) * self.stride
                size = min(len(data) - pos, room, self.max_request)
                yield from self._write(self.ring_offset + slot * self.stride, data[pos:pos + size])
                pos += size
            # publish: write_index and a heartbeat in one write, as host.download does
            self.heartbeat = (self.heartbeat + 1) & M32
            yield from self._write(self.wi_offset, _PUBLISH.pack(self.write_index & M32, self.heartbeat))
            log.published_us[pieces] = env.now
