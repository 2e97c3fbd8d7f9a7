"""The real fusion path in the loop (issue 5, item 4): the depth camera's frames are rendered from
the pieces the feeder put on the belt (ellipsoids in their posture, by
`hil.scene_render.DepthRenderer`, with pixel noise `vision.depth_noise_m`, as 16-bit counts of
`depth_camera.unit_m`, the way a depth camera delivers them), the NIR camera's detections are JSON
objects as the line's NIR camera sends them, and the host's `host.fusion.Fuser` matches them into
the detections the planner takes.

The depth camera is triggered by the encoder once per view length (its rows tile the belt) and
each frame reaches the host `vision.depth_latency_s` after capture; the NIR detections arrive as
the direct camera emulation delivers them (`hil.vision`).
"""
from __future__ import annotations

import math

import numpy as np

from hil.belt import US, Belt
from hil.feeder import Pieces
from hil.vision import Detections
from foundation.config import Config
from hil.pinhole_render import renderer_for
from hil.scene_render import TruthPiece
from host.fusion.fuser import Fuser
from host.fusion.keys import view_camera
from host.planner import wrap_int32


class DepthPath:
    """Depth frames and NIR lines of one run, through the real fuser."""

    def __init__(self, cfg: Config, belt: Belt, pieces: Pieces, det: Detections, rng: np.random.Generator):
        self.cfg, self.belt, self.pieces, self.det = cfg, belt, pieces, det
        self.cam = view_camera(cfg)  # the view the host measures (a pinhole camera's belt grid)
        self.ppm = cfg.encoder.pulses_per_m
        # the renderer's pixel noise is a fresh window of a bank drawn once per run
        self.renderer = renderer_for(cfg, noise_m=cfg.vision.depth_noise_m, seed=int(rng.integers(2 ** 63)),
                                      dtype=np.uint16)
        self.errors: list[str] = []
        self.fuser = Fuser(cfg, on_error=self.errors.append)
        w = cfg.belt.lane_width_m
        self.y_belt = (pieces.lane + 0.5) * w + pieces.y_m  # from the belt's left edge
        self.nir_y = self.y_belt + cfg.vision.nir_lateral_sigma_m * rng.standard_normal(len(pieces))
        x0 = -pieces.s_cam_m - belt.start / self.ppm  # centre's x when the (unwrapped) count reads 0
        self.truth = [TruthPiece(str(i), "gangue" if g else "coal", float(x), float(y), float(a), float(b), float(h))
                      for i, (g, x, y, a, b, h) in enumerate(zip(pieces.gangue, x0, self.y_belt, pieces.a_m,
                                                                  pieces.b_m, pieces.h_m))]
        self.step = max(1, math.floor(self.cam.length_m * self.ppm))  # one view length of counts
        # pieces a little beyond the view are drawn too (a pinhole camera sees past its view's edges)
        self.lo, self.hi = self.cam.upstream_edge_m - 0.15, self.cam.upstream_edge_m + self.cam.length_m + 0.15
        self.reach = float(np.max(np.maximum(pieces.a_m, pieces.b_m), initial=0.0))
        self.frames = 0
        # every piece's NIR line fields as Python values (made once, not per line)
        self.nir_fields = list(zip(wrap_int32(det.encoder).tolist(),
                                   np.where(det.nir_gangue, "gangue", "coal").tolist(), det.nir_x_m.tolist(),
                                   self.nir_y.tolist(), det.nir_a_m.tolist(), det.nir_b_m.tolist(),
                                   pieces.lane.tolist()))

    def frame_arrivals(self, end_us: int, rng: np.random.Generator) -> list[tuple[int, int]]:
        """(arrival at the host µs, unwrapped encoder at capture) of every frame until `end_us`."""
        v = self.cfg.vision
        first = self.belt.start
        last = self.belt.count(end_us)
        encoders = np.arange(first, last, self.step, dtype=np.int64)
        t = np.array([math.ceil(self.belt.time_at_count(int(e))) for e in encoders], dtype=np.int64)
        lat = v.depth_latency_s + v.latency_jitter_s * rng.uniform(-1, 1, len(t))
        arrive = np.maximum.accumulate(t + np.rint(lat * US).astype(np.int64))
        return list(zip(arrive.tolist(), encoders.tolist()))

    def feed_frame(self, encoder: int) -> list[dict]:
        """Render the view at `encoder` (unwrapped) and feed it, as the camera reports it."""
        seen = self.belt.unjump(encoder)  # what is in view: the belt's own count (hil.belt: encoder_jump)
        travel = (seen - self.belt.start) / self.ppm
        s = self.pieces.s_cam_m  # sorted
        lo = np.searchsorted(s, travel - self.hi - self.reach, "left")
        hi = np.searchsorted(s, travel - self.lo + self.reach, "right")
        frame = self.renderer.render(self.truth[lo:hi], seen, reuse=True)  # (the fuser keeps no frame)
        self.frames += 1
        return self.fuser.feed_frame(frame, int(wrap_int32(np.asarray(encoder))), frame_id=self.frames)

    def feed_nir(self, idx: np.ndarray) -> list[dict]:
        """The NIR camera's detections of pieces `idx` (one frame of the NIR camera)."""
        fields = self.nir_fields
        out: list[dict] = []
        for i in idx.tolist():
            enc, cls, x, y, a, b, lane = fields[i]
            out += self.fuser.feed_nir({"id": i, "encoder": enc, "class": cls, "x_m": x, "y_m": y,
                                        "a_m": a, "b_m": b, "lane": lane})
        return out
