"""The three blow strategies of the paper's Table 5, over the real planner.

- `nir-fixed`: NIR only. The NIR box (a, b) and centre, no height (`host.assumed_height_m` stands
  in), and the same blow for every gangue (`host.fixed_ports` ports for `host.fixed_blow_s`).
- `depth-fixed`: NIR class + the depth camera's a, b, h and centre; the same fixed blow.
- `flexible`: NIR class + depth; ports and blow time from the flexible model (Fig. 14).
The timing (fire pulse) always comes from the planner, from what the strategy knows. With
`vision.depth_frames` the depth strategies take the fused detections of the real fusion path
(`hil.depth_path`); else the depth camera's measurement is emulated directly (`hil.vision`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.vision import Detections
from foundation.config import Config
from host.planner import Planner, Plans


@dataclass
class Batch:
    """What the host knows of some gangue: piece ids, box, height, centre, encoder (wrapped)."""

    idx: np.ndarray
    a_m: np.ndarray
    b_m: np.ndarray
    h_m: np.ndarray
    x_m: np.ndarray
    encoder: np.ndarray

    @classmethod
    def of_records(cls, records: list[dict]) -> "Batch":
        """From fused detection records (`host.fusion.Fuser` output)."""
        col = lambda k, t=float: np.array([r[k] for r in records], dtype=t)  # noqa: E731
        return cls(col("id", np.int64), col("a_m"), col("b_m"), col("h_m"), col("x_m"), col("encoder", np.int64))


class Strategy:
    """Plans batches of gangue with the real planner."""

    def __init__(self, cfg: Config, det: Detections):
        self.name = cfg.host.strategy
        self.cfg = cfg
        self.det = det
        self.planner = Planner(cfg)
        self.uses_depth = self.name != "nir-fixed"

    def direct(self, idx: np.ndarray) -> Batch:
        """The emulated cameras' reports of pieces `idx`, as this strategy sees them."""
        d = self.det
        if self.uses_depth:
            return Batch(idx, d.a_m[idx], d.b_m[idx], d.h_m[idx], d.x_m[idx], d.wrapped_encoder(idx))
        return Batch(idx, d.nir_a_m[idx], d.nir_b_m[idx], np.full(len(idx), self.cfg.host.assumed_height_m),
                     d.nir_x_m[idx], d.wrapped_encoder(idx))

    def plan(self, b: Batch) -> Plans:
        h = self.cfg.host
        if self.name == "flexible":
            return self.planner.plan(b.a_m, b.b_m, b.h_m, b.x_m, b.encoder)
        return self.planner.plan(b.a_m, b.b_m, b.h_m, b.x_m, b.encoder,
                                 force_ports=h.fixed_ports, force_blow_s=h.fixed_blow_s)
