"""The belt and its encoder, and the PLC's scan grid, in integer time.

Time is an int of microseconds from the start of the run. The belt's true speed is
v(t) = V·(1 + A·cos ωt) (drive speed V = belt.speed_mps · plant.belt_speed_factor, ripple A at
plant.belt_ripple_hz), so its travel X(t) = V·t + (V·A/ω)·sin ωt has a closed form and a
monotone inverse. The encoder count is `encoder_start + floor(X · pulses_per_m)`, kept
unwrapped here (a Python int); it is wrapped to signed 32 bits only where it meets the PLC image
or the camera's report.
"""
from __future__ import annotations

import math

import numpy as np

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

    # -- travel and speed (scalars or arrays of µs) -----------------------------------------
    def travel_m(self, t_us):
        """Belt travel X(t) since t = 0 (m)."""
        t = np.asarray(t_us, dtype=float) / US
        return self.V * t + (self.V * self.A / self.w) * np.sin(self.w * t)

    def speed_mps(self, t_us):
        t = np.asarray(t_us, dtype=float) / US
        return self.V * (1.0 + self.A * np.cos(self.w * t))

    def time_at_travel(self, x_m):
        """t (µs, float) at which the belt has travelled x_m (Newton on the closed form)."""
        x = np.asarray(x_m, dtype=float)
        t = x / self.V
        for _ in range(6):
            f = self.V * t + (self.V * self.A / self.w) * np.sin(self.w * t) - x
            t = t - f / (self.V * (1.0 + self.A * np.cos(self.w * t)))
        return t * US

    # -- the encoder (scalar: the event loop's hot path) -------------------------------------
    def travel_at(self, t_us: float) -> float:
        t = t_us / US
        return self.V * t + (self.V * self.A / self.w) * math.sin(self.w * t)

    def count(self, t_us: int) -> int:
        """Unwrapped encoder count at t (µs)."""
        t = t_us / US
        return self.start + math.floor((self.V * t + (self.V * self.A / self.w) * math.sin(self.w * t)) * self.ppm)

    def counts(self, t_us: np.ndarray) -> np.ndarray:
        return self.start + np.floor(self.travel_m(t_us) * self.ppm).astype(np.int64)

    def time_at_count(self, n: int) -> float:
        """The instant (µs, float) at which the count reaches n."""
        x = (n - self.start) / self.ppm
        V, k, w = self.V, self.V * self.A / self.w, self.w
        t = x / V
        for _ in range(4):
            t -= (V * t + k * math.sin(w * t) - x) / (V + V * self.A * math.cos(w * t))
        return t * US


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
