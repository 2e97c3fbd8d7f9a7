"""One HIL run: the feed, the cameras, the host (real planner), the link, the PLC (real function
block on the real byte image), the valves, then every piece's flight through the plant.

Every random draw comes from `sim.seed`, one stream per part (the feed does not change with the
strategy, so the three strategies of Table 5 sort the very same pieces).
"""
from __future__ import annotations

import sys
import time
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
import simpy

from hil import fates, feeder, plant, vision
from hil.belt import US, Belt
from hil.depth_path import DepthPath
from hil.faults import Arrival, Injector, Ledger
from hil.feeder import Pieces
from hil.host import Host, PlanLog
from hil.plc import SoftPlc
from hil.valves import Blows, ValveBank
from foundation.config import Config
from plc_logic.layout import FLAG

TAIL_S = 1.5  # after the last piece leaves the edge: every blow is over, every piece has landed


@dataclass
class Run:
    """Everything a run produced, per piece (arrays indexed by piece id) and in total."""

    cfg: Config
    scenario: str
    pieces: Pieces
    det: vision.Detections
    plans: PlanLog
    t_edge_us: np.ndarray
    v_leave: np.ndarray
    flight: plant.Flight
    blows: Blows
    fire_flags: np.ndarray  # -1: no record
    on_pulse: np.ndarray
    off_pulse: np.ndarray
    fire_duration_us: np.ndarray
    on_scan_us: np.ndarray  # -1: never opened
    off_scan_us: np.ndarray
    air_on_us: np.ndarray  # -1: no air of its own
    air_off_us: np.ndarray
    onset_error_mm: np.ndarray  # NaN: not fired
    sim_us: int
    wall_s: float
    scans: int
    counters: dict
    air_nl: float
    belt: Belt
    fate: np.ndarray  # one of hil.fates.FATES per piece
    fired_twice: int  # plans with more than one blow (must be 0)


def _streams(seed: int) -> dict[str, np.random.Generator]:
    names = ("feed", "vision", "network", "valves", "plant", "depth")
    return {n: np.random.default_rng(s) for n, s in zip(names, np.random.SeedSequence(seed).spawn(len(names)))}


def deliver(env: simpy.Environment, arrivals: list[Arrival], store: simpy.Store) -> Generator[simpy.Event, None, None]:
    """The cameras' output reaching the host, in arrival order: ("nir", piece ids) per NIR frame,
    ("depth", encoder at capture) per depth frame."""
    for at, kind, item in arrivals:
        if at > env.now:
            yield env.timeout(at - env.now)
        store.put((kind, item))


@dataclass
class Setup:
    """What a run is made of before the event loop: the feed, what the cameras will report, when."""

    cfg: Config
    rng: dict[str, np.random.Generator]
    belt: Belt
    pieces: Pieces
    det: vision.Detections
    t_edge: np.ndarray  # µs at which each piece's centre passes the discharge edge
    end_us: int
    arrivals: list[Arrival]
    depth: DepthPath | None
    wall0: float


def prepare(cfg: Config) -> Setup:
    wall0 = time.perf_counter()
    if cfg.plant.model == "fmu":  # a bad FMU fails now, not after the event loop; a first use builds it
        from hil import fmu_load

        fmu_load.load(cfg)
    rng = _streams(cfg.sim.seed)
    belt = Belt(cfg)
    pieces = feeder.generate(cfg, rng["feed"])
    det = vision.observe(cfg, belt, pieces, rng["vision"])
    t_edge = belt.time_at_travel(pieces.s_cam_m + cfg.geometry.camera_to_discharge_m)
    end_us = int(max(cfg.sim.duration_s * US, float(np.max(t_edge, initial=0.0))) + TAIL_S * US)
    arrivals: list[Arrival] = [(at, "nir", idx) for at, idx in vision.frame_batches(det)]
    depth = None
    if cfg.vision.depth_frames and cfg.host.strategy != "nir-fixed":
        depth = DepthPath(cfg, belt, pieces, det, rng["depth"])
        arrivals += [(at, "depth", enc) for at, enc in depth.frame_arrivals(end_us, rng["depth"])]
        arrivals.sort(key=lambda a: (a[0], a[1] == "nir"))
    return Setup(cfg, rng, belt, pieces, det, t_edge, end_us, arrivals, depth, wall0)


def run(cfg: Config, scenario: str = "", progress: bool | None = None, trace: int = 0) -> Run:
    """Run the scenario `cfg` in virtual time; `progress` None: a bar on a terminal only;
    `trace`: keep the flight paths of that many gangue for the plots."""
    s = prepare(cfg)
    env = simpy.Environment()
    valves = ValveBank(cfg, s.rng["valves"])
    plc = SoftPlc(env, cfg, s.belt, valves)
    ledger = Ledger()
    faults = Injector(env, cfg, plc, ledger)  # README "HIL", "Faults"; none: it changes nothing
    link = faults.link(s.rng["network"])
    faults.start(lambda: Host(env, cfg, plc, link, s.pieces.lane, s.det, s.depth))
    env.process(faults.deliver(faults.arrivals(s.arrivals)))
    advance(env, s.end_us, progress)
    fbs = [*plc.previous, plc.fb]  # a restart on a fresh block starts its counters from 0
    counters = {k: sum(getattr(fb, k) for fb in fbs)
                for k in ("executed", "late", "overflow", "clamped", "rejected", "watchdog_trips", "stale_writes")}
    counters |= {"requests": sum(h.requests for h in faults.hosts), "lost_segments": link.lost,
                 "host_sessions": len(faults.hosts), "plc_restarts": len(faults.of("plc_restart"))}
    if faults.of("valve_stuck"):
        valves.rework(faults.rework_valves)
    return finish(s, scenario, faults.hosts[0], ledger, valves, counters, plc.scans, trace)


def finish(s: Setup, scenario: str, host: Host, ledger: Ledger, valves: ValveBank,
           counters: dict, scans: int, trace: int) -> Run:
    """The fire log per piece, the blow onsets, the flights: the Run of an event loop."""
    cfg, belt, pieces, det = s.cfg, s.belt, s.pieces, s.det
    n = len(pieces)
    flags = np.full(n, -1, dtype=np.int64)
    on_pulse = np.zeros(n, dtype=np.int64)
    off_pulse = np.zeros(n, dtype=np.int64)
    duration = np.zeros(n, dtype=np.int64)
    on_scan = np.full(n, -1, dtype=np.int64)
    off_scan = np.full(n, -1, dtype=np.int64)
    air_on = np.full(n, -1, dtype=np.int64)
    air_off = np.full(n, -1, dtype=np.int64)
    fate, final, twice = fates.fates(host.log, ledger)
    for i, (rec, t_log) in final.items():
        flags[i], on_pulse[i], off_pulse[i], duration[i] = rec.flags, rec.on_pulse, rec.off_pulse, rec.duration_us
        if not rec.flags & FLAG["not_fired"]:
            on_scan[i], off_scan[i] = t_log - rec.duration_us, t_log
            air_on[i] = valves.air_on.get((rec.lane, int(on_scan[i])), -1)
            air_off[i] = valves.air_off.get((rec.lane, t_log), -1)
    # -- blow onset vs the ideal moment (as belt travel) ----------------------------------------
    onset = np.full(n, np.nan)
    fired = air_on >= 0
    ideal = det.travel_m[fired] + host.log.lead_m[fired]
    onset[fired] = (belt.travel_m(air_on[fired]) - ideal) * 1e3
    # -- the flights ----------------------------------------------------------------------------
    r = s.rng["plant"]
    v_leave = belt.speed_mps(s.t_edge) * cfg.plant.edge_speed_factor * (1 + cfg.plant.edge_speed_sigma * r.standard_normal(n))
    blows = valves.blows()
    g = np.flatnonzero(pieces.gangue & (air_on >= 0))[:trace]
    flight = plant.fly(cfg, s.t_edge, v_leave, pieces.lane, pieces.a_m, pieces.b_m, pieces.h_m, pieces.y_m,
                       pieces.mass_kg, blows, r, trace=tuple(g.tolist()))
    counters = dict(counters, dropped=int(host.log.dropped.sum()), plan_errors=len(host.log.error))
    if s.depth is not None:
        counters["fusion"] = s.depth.fuser.stats.as_dict() | {"frames_rendered": s.depth.frames,
                                                               "errors": len(s.depth.errors)}
    return Run(cfg, scenario, pieces, det, host.log, s.t_edge.astype(np.int64), v_leave, flight, blows, flags,
               on_pulse, off_pulse, duration, on_scan, off_scan, air_on, air_off, onset, s.end_us,
               time.perf_counter() - s.wall0, scans, counters, valves.air_nl(), belt, fate, twice)


def advance(env: simpy.Environment, end_us: int, progress: bool | None) -> None:
    """env.run to `end_us`, with a progress bar (simulated seconds) on a terminal."""
    show = sys.stderr.isatty() if progress is None else progress
    if not show:
        env.run(until=end_us)
        return
    from tqdm import tqdm

    total = end_us / US
    with tqdm(total=round(total, 1), unit="sim s", file=sys.stderr, leave=False, dynamic_ncols=True) as bar:
        step = max(US, end_us // 200)
        t = 0
        while t < end_us:
            t = min(end_us, t + step)
            env.run(until=t)
            bar.update(round(step / US, 3))
