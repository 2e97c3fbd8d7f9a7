"""The host ↔ PLC link: one TCP connection (S7 or Modbus TCP), so requests arrive in order.

One way takes `network.latency_s` ± `network.jitter_s` (uniform); a request whose segment is lost
(probability `network.loss`) arrives `network.retransmit_s` later (the TCP retransmission), and
everything behind it waits (in-order delivery).
"""
from __future__ import annotations

import numpy as np

from hil.belt import US
from foundation.config import Config


class Link:
    """Delivery times of the requests of one connection (µs, ints)."""

    def __init__(self, cfg: Config, rng: np.random.Generator):
        n = cfg.network
        self.latency_us = n.latency_s * US
        self.jitter_us = n.jitter_s * US
        self.loss = n.loss
        self.retransmit_us = round(n.retransmit_s * US)
        self.rng = rng
        self._last = {"up": 0, "down": 0}
        self.sent = 0
        self.lost = 0

    def one_way(self, now_us: int, direction: str = "up") -> int:
        """Arrival instant of a message sent at `now_us` (in order behind earlier ones)."""
        dt = self.latency_us + (self.jitter_us * (2.0 * self.rng.random() - 1.0) if self.jitter_us else 0.0)
        t = now_us + max(0, round(dt))
        if self.loss and self.rng.random() < self.loss:
            t += self.retransmit_us
            self.lost += 1
        t = max(t, self._last[direction])
        self._last[direction] = t
        self.sent += 1
        return t

    def up(self, at_us: int) -> bool:
        """Whether a message arriving at `at_us` gets through (`hil.faults.FaultyLink` cuts it)."""
        return True
