"""Real-time mode: the same line, in wall-clock time (simpy.rt), with the host's real download
path over a real protocol: `host.download.Downloader` over `host.transport` (S7 or Modbus TCP)
to `plc_logic.soft_plc.SoftPlc`, the soft PLC of `flexsort plc emulate` (its protocol server, the
reference function block scanning in its own thread every `plc.scan_s`).

The rig wires the soft PLC to the emulated line: its encoder input is the HIL belt's count at
that instant, and its valve outputs (every change, with the scan's time) drive the emulated valves
and so the plant, exactly as the fast mode's do. The host sees the PLC only through the protocol:
it publishes plans, bumps the heartbeat and reads the fire log back.
"""
from __future__ import annotations

import time
from collections.abc import Generator

import numpy as np
import simpy
import simpy.rt

from hil.belt import US
from hil.depth_path import DepthPath
from hil.faults import Ledger
from hil.harness import Run, advance, deliver, finish, prepare
from hil.host import Host
from hil.valves import ValveBank
from foundation.errors import Failure, UsageError
from hil.vision import Detections
from foundation.config import Config
from host.download import DownloadError, Downloader
from host.transport import open_transport
from host.transport.base import TransportError
from plc_logic.plc_url import UrlError, parse_url
from plc_logic.codec import FireRecord
from plc_logic.layout import Layout
from plc_logic.soft_plc import SoftPlc as PlcServer


class RealtimeHost(Host):
    """The host of the rig with the real downloader in place of the emulated link."""

    def __init__(self, env: simpy.Environment, cfg: Config, downloader: Downloader, layout: Layout,
                 lanes: np.ndarray, det: Detections, depth: DepthPath | None = None):
        self.dl = downloader
        self.polled: dict[int, FireRecord] = {}
        self.errors: list[str] = []
        super().__init__(env, cfg, None, None, lanes, det, depth, layout=layout)
        env.process(self.poll())

    def beat(self) -> Generator[simpy.Event, None, None]:
        while True:
            yield self.env.timeout(self.heartbeat_us // 2)
            yield from self._stalled()
            self.dl.tick()

    def poll(self) -> Generator[simpy.Event, None, None]:
        while True:
            yield self.env.timeout(self.poll_us)
            for rec, _ in self.dl.poll():
                self.polled[rec.seq] = rec

    def download(self, pieces: list[int]) -> Generator[simpy.Event, None, None]:
        log = self.log
        for i in pieces:
            e = self._entry(i, 0)
            seq = self.dl.submit(e.lane, e.fire_pulse, e.port_mask, e.duration_us, ident=i)
            log.seq[i] = seq
            self.seq_piece[seq] = i
        try:
            self.dl.publish()
        except DownloadError as e:  # a full ring for too long: the plans are lost, the line goes on
            self.errors.append(str(e))
            log.dropped[pieces] = True
            self.dl.core.drop_queued("ring_full", str(e))  # each reported lost
        log.published_us[pieces] = self.env.now
        self.requests += 1
        yield self.env.timeout(0)


def run_realtime(cfg: Config, scenario: str = "", listen: str | None = None, progress: bool | None = None,
                 trace: int = 0) -> Run:
    """One run in real time against the soft PLC served at `listen` (default: S7 on a free
    loopback port, DB plc.db_number)."""
    s = prepare(cfg)
    layout = Layout.from_config(cfg)
    valves = ValveBank(cfg, s.rng["valves"])
    clock = {"offset": 0.0}  # the run's t = 0 on the soft PLC's clock (s)
    logged: dict[int, tuple[FireRecord, int]] = {}

    def t_us(t: float) -> int:
        return round((t - clock["offset"]) * US)

    try:
        url = parse_url(listen or f"s7://127.0.0.1:0?db={cfg.plc.db_number}", cfg.plc.db_number)
    except UrlError as e:
        raise UsageError(f"hil --listen: {e}") from None
    plc = PlcServer(layout, cfg, url, encoder=lambda t: s.belt.count(t_us(t)),
                    on_record=lambda t, rec: logged.__setitem__(rec.seq, (rec, t_us(t))),
                    on_valves=lambda t, ev: valves.switch(t_us(t), [ev]))
    transport = None
    try:
        try:
            url = plc.start()
        except (OSError, RuntimeError, ValueError) as e:  # as `plc emulate` reports a listen failure
            raise UsageError(f"hil --realtime: cannot serve the soft PLC on {url}: {e}") from None
        transport = open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s)
        dl = Downloader(transport, layout, cfg)
        dl.connect()
        env = simpy.rt.RealtimeEnvironment(factor=1.0 / US, strict=False)
        host = RealtimeHost(env, cfg, dl, layout, s.pieces.lane, s.det, s.depth)
        env.process(deliver(env, s.arrivals, host.frames))
        env.sync()
        clock["offset"] = env.real_start - plc.t0
        plc.scan_once(time.monotonic() - plc.t0)
        plc.start_scanning()
        advance(env, s.end_us, progress)
        for rec, _ in dl.poll():
            host.polled[rec.seq] = rec
    except (TransportError, DownloadError, OSError) as e:  # a runtime failure, not the user's (exit 1)
        raise Failure(f"hil --realtime: {e}") from None
    finally:
        plc.stop()
        if transport is not None:
            transport.close()
    fb = plc.fb
    counters = {"executed": fb.executed, "late": fb.late, "overflow": fb.overflow, "clamped": fb.clamped,
                "rejected": fb.rejected, "watchdog_trips": fb.watchdog_trips, "requests": host.requests,
                "lost_segments": 0, "plc_overruns": plc.overruns, "refused_writes": plc.refused,
                "fire_log_read": len(host.polled),
                "fire_log_mismatch": sum(host.polled.get(q) != r for q, (r, _) in logged.items()),
                "download_errors": len(host.errors)}
    return finish(s, scenario, host, Ledger.of_records(logged, host.seq_piece), valves, counters, plc.scans, trace)
