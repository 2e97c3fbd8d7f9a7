"""The solenoid valves: the PLC's output words (per lane, one bit a port) become air at the nozzles.

A port whose coil switches on at a scan blows from `valves.open_latency_s` later, until
`valves.close_latency_s` after its coil switches off; every switching of a lane in a scan draws its
latency within ± `valves.jitter_s` (uniform). The result is a list of blows: air on/off instants
and the ports that blew together, for the plant, plus the air drawn (normal litres): choked flow
through each open port's bore with discharge coefficient DISCHARGE_COEFFICIENT = 0.8 at the blow's
drooped supply pressure, from air on to air off (the whole time the air flows; the jet's fall
lies within the close).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hil.belt import US
from foundation.config import Config
from plc_logic.function_block import ValveEvent

# choked flow of air through a nozzle: ṁ = Cd·A·p0·sqrt(γ/(R·T))·(2/(γ+1))^((γ+1)/(2(γ−1)))
_GAMMA, _R_AIR, _T_SUPPLY, _P_ATM, _RHO_NORMAL = 1.4, 287.05, 293.15, 101325.0, 1.2922
_CHOKE = math.sqrt(_GAMMA / (_R_AIR * _T_SUPPLY)) * (2 / (_GAMMA + 1)) ** ((_GAMMA + 1) / (2 * (_GAMMA - 1)))
DISCHARGE_COEFFICIENT = 0.8  # of a short sharp-edged nozzle bore (ISO 6358-like flow tests give 0.6-0.85)


def normal_litres_per_port_s(cfg: Config, pressure_pa: np.ndarray) -> np.ndarray:
    """Air one open port draws at gauge supply pressure `pressure_pa` (NL/s; scalar or array)."""
    area = math.pi * cfg.nozzles.bore_m ** 2 / 4
    mdot = DISCHARGE_COEFFICIENT * area * (pressure_pa + _P_ATM) * _CHOKE
    return mdot / _RHO_NORMAL * 1000.0


@dataclass
class Blows:
    """Blows of the run (arrays): lane, port mask, air on/off (µs), supply pressure (Pa)."""

    lane: np.ndarray
    mask: np.ndarray
    on_us: np.ndarray
    off_us: np.ndarray
    pressure_pa: np.ndarray


class ValveBank:
    """Every lane's valves: coil switchings in, air segments out."""

    def __init__(self, cfg: Config, rng: np.random.Generator):
        v = cfg.valves
        self.open_us = v.open_latency_s * US
        self.close_us = v.close_latency_s * US
        self.jitter_us = v.jitter_s * US
        self.rng = rng
        self.supply_pa = v.supply_pressure_pa if v.supply_pressure_pa is not None else cfg.nozzles.pressure_pa
        self.droop = v.pressure_droop
        self.ports = cfg.nozzles.grid_rows * cfg.nozzles.grid_cols
        self.cfg = cfg
        self._open_since: list[dict[int, int]] = [dict() for _ in range(cfg.belt.lanes)]
        self.air_on: dict[tuple[int, int], int] = {}  # (lane, scan µs) -> air-on instant of ports opened then
        self.air_off: dict[tuple[int, int], int] = {}
        self._segments: list[tuple[int, int, int, int]] = []  # lane, port, on, off

    def _latency(self, base: float) -> int:
        j = self.jitter_us * (2.0 * self.rng.random() - 1.0) if self.jitter_us else 0.0
        return max(0, round(base + j))

    def switch(self, scan_us: int, events: list[ValveEvent]) -> None:
        """Coil changes of one scan."""
        for ev in events:
            lane = ev.lane
            if ev.off:
                t_off = scan_us + self._latency(self.close_us)
                self.air_off[(lane, scan_us)] = t_off
                since = self._open_since[lane]
                bits = ev.off
                while bits:
                    low = bits & -bits
                    port = low.bit_length() - 1
                    t_on = since.pop(port)
                    if t_off > t_on:
                        self._segments.append((lane, port, t_on, t_off))
                    bits ^= low
            if ev.on:
                t_on = scan_us + self._latency(self.open_us)
                self.air_on[(lane, scan_us)] = t_on
                bits = ev.on
                while bits:
                    low = bits & -bits
                    self._open_since[lane][low.bit_length() - 1] = t_on
                    bits ^= low

    def rework(self, fn: Callable[[list[tuple[int, int, int, int]]], list[tuple[int, int, int, int]]]) -> None:
        """Replace the air segments (lane, port, on µs, off µs) by fn(segments): a stuck valve
        (`hil.faults`) blows when its coil is off or not when it is on; the air follows."""
        self._segments = fn(self._segments)
        self.port_us = sum(off - on for _, _, on, off in self._segments)

    def air_nl(self) -> float:
        """Air drawn by every blow: its ports × its air-on time × the flow at its drooped pressure."""
        b = self.blows()
        n_open = np.array([bin(m).count("1") for m in b.mask.tolist()], dtype=float)
        flow = normal_litres_per_port_s(self.cfg, b.pressure_pa)
        return float(np.sum(n_open * (b.off_us - b.on_us) / US * flow))

    def blows(self) -> Blows:
        """Ports that blew over the same interval, grouped into one blow each, at the supply
        pressure drooped by its open ports."""
        groups: dict[tuple[int, int, int], int] = {}
        for seg in self._segments:
            key = (seg[0], seg[2], seg[3])  # lane, on, off
            groups[key] = groups.get(key, 0) | (1 << seg[1])
        keys = sorted(groups, key=lambda k: (k[1], k[0]))
        lanes = np.array([k[0] for k in keys], dtype=np.int64)
        on_us = np.array([k[1] for k in keys], dtype=np.int64)
        off_us = np.array([k[2] for k in keys], dtype=np.int64)
        mask = np.array([groups[k] for k in keys], dtype=np.int64)
        n_open = np.array([bin(m).count("1") for m in mask.tolist()], dtype=float)
        pressure = self.supply_pa * (1.0 - self.droop * n_open / self.ports)
        return Blows(lanes, mask, on_us, off_us, pressure)
