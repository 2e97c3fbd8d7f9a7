"""The faults of a scenario's `[[faults]]` (README "HIL", "Faults") injected into one virtual-time
run, and the ledger that gives every piece its fate (`hil.fates`).

The recovery is the product's own: the host is `hil.host.Host` driving the one download core
(`host.download_core`: restart detection by `boot_epoch` and the indices, resend of what is
still ahead, reports of what is not), the PLC the reference function block (its watchdog cancel,
its `restart` records). This module only breaks things:

- `plc_restart`: the PLC goes off at `at_s` (outputs drop, no answers) for `for_s`, then starts a
  new function block instance on its retained data block (`retain = true`) or on a fresh one;
- `link_down`: nothing gets through from `at_s` for `for_s` (requests time out, `plc.timeout_s`);
- `link_delay`: every message sent meanwhile takes `delay_s` longer (in order);
- `host_restart`: the host dies at `at_s` (no heartbeat, its queued plans and the frames meanwhile
  are lost) and a new host session starts `for_s` later;
- `valve_stuck`: `port` (or "all") of `lane` blows all the time (`open`) or never (`closed`);
- `encoder_jump`, `belt_stop`: `hil.belt`;
- `vision_stall`: the `nir` or `depth` camera's frames of the window reach the host at its end.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Generator

import numpy as np
import simpy

from hil.belt import US, ScanGrid
from hil.host import Host
from hil.network import Link
from hil.plc import SoftPlc
from foundation.config import Config
from host.download_core import Event, Lost, Published, Resent
from plc_logic.codec import FireRecord

Window = tuple[int, int]  # [from µs, until µs)
Arrival = tuple[int, str, "np.ndarray | int"]  # ("nir", piece indices) per NIR frame, ("depth", encoder at capture)


def _window(f: dict[str, Any]) -> Window:
    a = round(f["at_s"] * US)
    return a, a + round(f["for_s"] * US)


def _inside(t: int, windows: list[Window]) -> bool:
    return any(a <= t < b for a, b in windows)


class FaultyLink(Link):
    """The link with `link_down` cuts, `link_delay` delays, and the PLC unreachable while off."""

    def __init__(self, cfg: Config, rng: np.random.Generator, cuts: list[Window],
                 delays: list[tuple[int, int, int]]):
        super().__init__(cfg, rng)
        self.cuts, self.delays = cuts, delays

    def one_way(self, now_us: int, direction: str = "up") -> int:
        t = super().one_way(now_us, direction)
        extra = sum(d for a, b, d in self.delays if a <= now_us < b)
        if extra:
            t += extra
            self._last[direction] = max(self._last[direction], t)
        return t

    def up(self, at_us: int) -> bool:
        return not _inside(at_us, self.cuts)


@dataclass
class Ledger:
    """What became of every plan: the PLC's fire-log records as it wrote them (across restarts:
    a fresh block reuses seqs, so a record is matched to its plan by seq and content), and what
    the host's download core reported (published, resent, lost)."""

    records: list[tuple[FireRecord, int]] = field(default_factory=list)  # (record, scan µs)
    pubs: dict[int, list[int]] = field(default_factory=dict)  # seq -> pieces published with it
    resent: set[int] = field(default_factory=set)
    lost: dict[int, str] = field(default_factory=dict)  # piece -> the core's reason
    missed: set[int] = field(default_factory=set)  # pieces whose detection reached no host

    def record(self, rec: FireRecord, t_us: int) -> None:
        self.records.append((rec, t_us))

    def on_events(self, events: list[Event]) -> None:
        for ev in events:
            if isinstance(ev, Published):
                self.pubs.setdefault(ev.plan.entry.seq, []).append(ev.plan.ident)
            elif isinstance(ev, Resent):
                self.resent.add(ev.plan.ident)
            elif isinstance(ev, Lost):
                self.lost[ev.plan.ident] = ev.reason

    @classmethod
    def of_records(cls, records: dict[int, tuple[FireRecord, int]], seq_piece: dict[int, int]) -> "Ledger":
        """A run without faults (the real-time rig): one record per seq, seqs never reused."""
        led = cls(records=sorted(records.values(), key=lambda r: r[1]))
        for seq, i in seq_piece.items():
            led.pubs[seq] = [i]
        return led

    def by_piece(self, lane: np.ndarray, fire_pulse: np.ndarray) -> dict[int, list[tuple[FireRecord, int]]]:
        """Each piece's records in time order: the seq's plans whose lane and pulse are the record's."""
        out: dict[int, list[tuple[FireRecord, int]]] = {}
        wrapped = ((fire_pulse + 0x80000000) & 0xFFFFFFFF) - 0x80000000
        for rec, t in self.records:
            for i in self.pubs.get(rec.seq, ()):
                if lane[i] == rec.lane and wrapped[i] == rec.fire_pulse:
                    out.setdefault(i, []).append((rec, t))
                    break
        return out


class Injector:
    """The faults of one run: the link, the frames' way to the host, the restarts, the valves."""

    def __init__(self, env: simpy.Environment, cfg: Config, plc: SoftPlc, ledger: Ledger):
        self.env, self.cfg, self.plc, self.ledger = env, cfg, plc, ledger
        self.faults = cfg.sim.faults
        self.grid = ScanGrid(cfg)
        self.hosts: list[Host] = []
        self.host: Host | None = None
        plc.on_record = ledger.record

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [f for f in self.faults if f["kind"] == kind]

    def link(self, rng: np.random.Generator) -> Link:
        cuts = [_window(f) for f in self.of("link_down")]
        # the PLC answers nothing while off and until its first scan after power-on
        cuts += [(a, self.grid.at_or_after(b) + 1) for a, b in map(_window, self.of("plc_restart"))]
        delays = [(*_window(f), round(f["delay_s"] * US)) for f in self.of("link_delay")]
        return FaultyLink(self.cfg, rng, cuts, delays) if cuts or delays else Link(self.cfg, rng)

    def arrivals(self, arrivals: list[Arrival]) -> list[Arrival]:
        """A stalled camera's frames of the window reach the host at its end, in order."""
        stalls = [(f["camera"], *_window(f)) for f in self.of("vision_stall")]
        if not stalls:
            return arrivals
        out = []
        for at, kind, item in arrivals:
            for cam, a, b in stalls:
                if kind == cam and a <= at < b:
                    at = b
            out.append((at, kind, item))
        out.sort(key=lambda x: (x[0], x[1] == "nir"))  # stable: a stalled camera's frames keep their order
        return out

    def start(self, make_host: Callable[[], Host]) -> None:
        """The first host session, and the processes of the restarts."""
        self._make = make_host
        self._session()
        for f in self.of("plc_restart"):
            self.env.process(self._plc_restart(f))
        for f in self.of("host_restart"):
            self.env.process(self._host_restart(f))

    def _session(self) -> None:
        host = self._make()
        if self.hosts:  # one plan log for the run: a new session goes on with it
            host.log, host.seq_piece = self.hosts[0].log, self.hosts[0].seq_piece
        host.on_events = self.ledger.on_events
        host.poll_fire_log = bool(self.faults)
        self.hosts.append(host)
        self.host = host

    def deliver(self, arrivals: list[Arrival]) -> Generator[simpy.Event, None, None]:
        """The cameras' output reaching the running host, in arrival order; none while it is down."""
        env = self.env
        for at, kind, item in arrivals:
            if at > env.now:
                yield env.timeout(at - env.now)
            if self.host is not None:
                self.host.frames.put((kind, item))
            elif kind == "nir":
                self.ledger.missed.update(np.asarray(item).tolist())

    def _plc_restart(self, f: dict[str, Any]) -> Generator[simpy.Event, None, None]:
        a, b = _window(f)
        yield self.env.timeout(max(0, a - self.env.now))
        self.plc.power_cycle(b, f["retain"])

    def _host_restart(self, f: dict[str, Any]) -> Generator[simpy.Event, None, None]:
        a, b = _window(f)
        yield self.env.timeout(max(0, a - self.env.now))
        if self.host is not None:
            for p in self.host.procs:
                if p.is_alive:
                    p.interrupt("host_restart")
                    p.defused = True  # the dead session's processes end there
            self.host = None
        yield self.env.timeout(max(0, b - self.env.now))
        if self.host is None:
            self._session()

    def rework_valves(self, segments: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
        """The air of stuck valves: a stuck-closed port's segments lose the window, a stuck-open
        port blows over the whole window (joined with its own blows)."""
        ports = self.cfg.nozzles.grid_rows * self.cfg.nozzles.grid_cols
        for f in self.of("valve_stuck"):
            a, b = _window(f)
            lane = f["lane"]
            which = range(ports) if f["port"] == "all" else [f["port"]]
            for port in which:
                mine = [s for s in segments if s[0] == lane and s[1] == port]
                rest = [s for s in segments if not (s[0] == lane and s[1] == port)]
                if f["state"] == "closed":
                    cut = []
                    for _, _, on, off in mine:
                        cut += [(lane, port, lo, hi) for lo, hi in ((on, min(off, a)), (max(on, b), off)) if lo < hi]
                    mine = cut
                else:
                    joined: list[tuple[int, int, int, int]] = []
                    for s in sorted(mine + [(lane, port, a, b)], key=lambda s: s[2]):
                        if joined and s[2] <= joined[-1][3]:
                            joined[-1] = (lane, port, joined[-1][2], max(joined[-1][3], s[3]))
                        else:
                            joined.append(s)
                    mine = joined
                segments = rest + mine
        return segments
