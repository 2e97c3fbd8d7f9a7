"""The three blow strategies of the paper's Table 5, over the real planner.

- `nir-fixed`: NIR only. The NIR box (a, b) and centre, no height (`host.assumed_height_m` stands in), and
  the same blow for every gangue (`host.fixed_ports` ports for `host.fixed_blow_s`).
- `depth-fixed`: NIR class + the depth camera's a, b, h; the same fixed blow.
- `flexible`: NIR class + depth; ports and blow time from the flexible model (Fig. 14).
The timing (fire pulse) always comes from the planner, from what the strategy knows.
"""
from __future__ import annotations

import numpy as np

from hil.vision import Detections
from host.config import Config
from host.planner import Planner, Plans


class Strategy:
    """Plans one frame's gangue detections (piece indices) with the real planner."""

    def __init__(self, cfg: Config, det: Detections):
        self.name = cfg.host.strategy
        self.cfg = cfg
        self.det = det
        self.planner = Planner(cfg)

    def plan(self, idx: np.ndarray) -> Plans:
        d, h = self.det, self.cfg.host
        enc = d.wrapped_encoder(idx)
        if self.name == "nir-fixed":
            return self.planner.plan(d.nir_a_m[idx], d.nir_b_m[idx], np.full(len(idx), h.assumed_height_m),
                                     d.nir_x_m[idx], enc, force_ports=h.fixed_ports, force_blow_s=h.fixed_blow_s)
        if self.name == "depth-fixed":
            return self.planner.plan(d.a_m[idx], d.b_m[idx], d.h_m[idx], d.x_m[idx], enc,
                                     force_ports=h.fixed_ports, force_blow_s=h.fixed_blow_s)
        return self.planner.plan(d.a_m[idx], d.b_m[idx], d.h_m[idx], d.x_m[idx], enc)

    def x_m(self, idx: np.ndarray) -> np.ndarray:
        """The centre position the plan was made from."""
        return (self.det.nir_x_m if self.name == "nir-fixed" else self.det.x_m)[idx]
