"""The belt and its encoder, and the PLC's scan grid, in integer time.

Time is an int of microseconds from the start of the run. The belt's true speed is
v(t) = V·(1 + A·cos ωt) (drive speed V = belt.speed_mps · plant.belt_speed_factor, ripple A at
plant.belt_ripple_hz), so its travel X(t) = V·t + (V·A/ω)·sin ωt has a closed form and a
monotone inverse. The encoder count is `encoder_start + floor(X · pulses_per_m)`, kept
unwrapped here (a Python int); it is wrapped to signed 32 bits only where it meets the PLC image
or the camera's report.

Two faults of the scenario's `[[faults]]` (README "HIL", "Faults") live here: a `belt_stop`
holds the belt (speed 0, travel and count frozen) from `at_s` for `for_s`, after which it runs on
where it stopped (the ripple's phase runs on belt time τ, the time the belt has been moving); an
`encoder_jump` adds `pulses` to the count from `at_s` on (a glitch of the encoder input: every
reader of the count, the PLC and the cameras' stamps, sees it; the belt itself does not move).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from foundation.config import Config

US = 1_000_000  # µs per s


class Belt:
    """True belt travel, speed and encoder count as functions of time (µs)."""

    def __init__(self, cfg: Config):
        self.nominal_mps = cfg.belt.speed_mps
        self.V = cfg.belt.speed_mps * cfg.plant.belt_speed_factor
        self.A = cfg.plant.belt_ripple
        self.w = 2.0 * math.pi * cfg.plant.belt_ripple_hz
        self.ppm = cfg.encoder.pulses_per_m
        self.start = cfg.sim.encoder_start
        self.vmax = self.V * (1.0 + self.A)
        stops: list[tuple[int, int]] = []
        for a, b in sorted((round(f["at_s"] * US), round((f["at_s"] + f["for_s"]) * US))
                           for f in cfg.sim.faults if f["kind"] == "belt_stop" and f["for_s"] > 0):
            if stops and a <= stops[-1][1]:
                stops[-1] = (stops[-1][0], max(b, stops[-1][1]))
            else:
                stops.append((a, b))
        self.stops = stops  # (from µs, until µs), disjoint, in order
        before = np.cumsum([0] + [b - a for a, b in stops[:-1]])
        self._stop_a = np.array([a for a, _ in stops], dtype=float)
        self._stop_len = np.array([b - a for a, b in stops], dtype=float)
        self._stop_tau = self._stop_a - before  # belt time τ at which each stop begins
        jumps = sorted((round(f["at_s"] * US), f["pulses"]) for f in cfg.sim.faults if f["kind"] == "encoder_jump")
        self.jumps = jumps  # (at µs, pulses)
        self._jump_t = np.array([t for t, _ in jumps], dtype=float)
        self._jump_cum = np.cumsum([p for _, p in jumps]).astype(np.int64)
        self._plain = not stops and not jumps

    # -- belt time: real time less the time the belt stood still ------------------------------
    def tau(self, t_us: ArrayLike) -> np.ndarray:
        """Belt time τ(t) (µs, float or array): t less the stopped time before t."""
        if not self.stops:
            return np.asarray(t_us, dtype=float)
        t = np.asarray(t_us, dtype=float)
        return t - np.sum(np.clip(t[..., None] - self._stop_a, 0.0, self._stop_len), axis=-1)

    def untau(self, u_us: ArrayLike) -> np.ndarray:
        """The earliest t (µs, float) with τ(t) = u: a stop's start, not its end."""
        if not self.stops:
            return np.asarray(u_us, dtype=float)
        u = np.asarray(u_us, dtype=float)
        return u + np.sum(self._stop_len * (u[..., None] > self._stop_tau), axis=-1)

    def offset(self, t_us: ArrayLike) -> Any:
        """Pulses added to the count by the encoder jumps at or before t (int or array)."""
        if not self.jumps:
            return np.zeros(np.shape(t_us), dtype=np.int64) if np.ndim(t_us) else 0
        k = np.searchsorted(self._jump_t, np.asarray(t_us, dtype=float), side="right")
        out = np.where(k > 0, self._jump_cum[np.maximum(k - 1, 0)], 0)
        return out if np.ndim(t_us) else int(out)

    # -- travel and speed (scalars or arrays of µs) -----------------------------------------
    def travel_m(self, t_us: ArrayLike) -> np.ndarray:
        """Belt travel X(t) since t = 0 (m)."""
        t = self.tau(t_us) / US
        return self.V * t + (self.V * self.A / self.w) * np.sin(self.w * t)

    def speed_mps(self, t_us: ArrayLike) -> np.ndarray:
        t = self.tau(t_us) / US
        v = self.V * (1.0 + self.A * np.cos(self.w * t))
        if self.stops:
            r = np.asarray(t_us, dtype=float)
            v = np.where(np.any((r[..., None] >= self._stop_a) & (r[..., None] < self._stop_a + self._stop_len),
                                axis=-1), 0.0, v)
        return v

    def time_at_travel(self, x_m: ArrayLike) -> np.ndarray:
        """t (µs, float) at which the belt has travelled x_m (Newton on the closed form)."""
        x = np.asarray(x_m, dtype=float)
        t = x / self.V
        for _ in range(6):
            f = self.V * t + (self.V * self.A / self.w) * np.sin(self.w * t) - x
            t = t - f / (self.V * (1.0 + self.A * np.cos(self.w * t)))
        return self.untau(t * US)

    # -- the encoder (scalar: the event loop's hot path) -------------------------------------
    def travel_at(self, t_us: float) -> float:
        if not self._plain:
            return float(self.travel_m(t_us))
        t = t_us / US
        return self.V * t + (self.V * self.A / self.w) * math.sin(self.w * t)

    def count(self, t_us: int) -> int:
        """Unwrapped encoder count at t (µs)."""
        if not self._plain:
            return self.start + math.floor(float(self.travel_m(t_us)) * self.ppm) + self.offset(t_us)
        t = t_us / US
        return self.start + math.floor((self.V * t + (self.V * self.A / self.w) * math.sin(self.w * t)) * self.ppm)

    def counts(self, t_us: np.ndarray) -> np.ndarray:
        return self.start + np.floor(self.travel_m(t_us) * self.ppm).astype(np.int64) + self.offset(t_us)

    def time_at_count(self, n: int) -> float:
        """The first instant (µs, float) at which the count reads >= n (after a backward
        jump it may read less again: the first time is meant)."""
        if not self.jumps:
            return self._time_at_travel_count(n)
        edges = [0.0, *self._jump_t.tolist(), math.inf]
        offsets = [0, *self._jump_cum.tolist()]
        for k in range(len(offsets)):  # between two jumps the count is the smooth one plus an offset
            lo, hi = edges[k], edges[k + 1]
            t = max(lo, self._time_at_travel_count(n - offsets[k]))
            if t < hi:
                return t
        return math.inf

    def unjump(self, n: int) -> int:
        """The belt's own count when the encoder first reads `n` (n less the jumps before then)."""
        if not self.jumps:
            return n
        t = self.time_at_count(n)
        return n - self.offset(math.ceil(t)) if math.isfinite(t) else n

    def _time_at_travel_count(self, n: int) -> float:
        """When start + floor(travel · ppm) reaches n (no jumps)."""
        x = (n - self.start) / self.ppm
        V, k, w = self.V, self.V * self.A / self.w, self.w
        t = x / V
        for _ in range(4):
            t -= (V * t + k * math.sin(w * t) - x) / (V + V * self.A * math.cos(w * t))
        return float(self.untau(t * US)) if self.stops else t * US


class ScanGrid:
    """PLC scan instants t_k = phase + k·scan (µs, ints)."""

    def __init__(self, cfg: Config):
        self.scan_us = max(1, round(cfg.plc.scan_s * US))
        self.phase_us = round(cfg.sim.scan_phase_s * US) % self.scan_us

    def at_or_after(self, t_us: float) -> int:
        """The first scan instant >= t."""
        k = math.ceil((t_us - self.phase_us) / self.scan_us)
        return self.phase_us + max(k, 0) * self.scan_us

    def after(self, t_us: int) -> int:
        """The first scan instant > t (an int)."""
        return self.at_or_after(t_us + 1)

    def first_at_count(self, belt: Belt, n: int, not_before_us: int) -> int:
        """The first scan instant >= not_before_us at which the encoder reads >= n: exact,
        found from the inverse of the belt travel and checked against the count itself."""
        t = self.at_or_after(max(float(not_before_us), belt.time_at_count(n)))
        step = self.scan_us
        while t - step >= not_before_us and belt.count(t - step) >= n:
            t -= step
        while belt.count(t) < n:
            t += step
        return t
