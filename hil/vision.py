"""The cameras: what the NIR and depth cameras report of each piece, and when the host has it.

A piece is captured in the first frame (period `vision.frame_s`) after its centre crosses the
view line; the report carries the encoder count at that frame (wrapped to signed 32 bits, as the
camera reads it) and the centre's distance past the view line `x_m` (noise
`vision.position_sigma_m` for the depth camera, `vision.nir_position_sigma_m` for the NIR camera). The NIR camera names the class (wrong with probability
`vision.nir_error_rate`) and a 2-D box (noise `vision.nir_size_sigma`); the depth camera measures
a, b, h (noise `vision.size_sigma`). A frame's detections reach the host together, after the
processing latency with its jitter, in frame order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.belt import US, Belt
from hil.feeder import Pieces
from foundation.config import Config
from host.planner import wrap_int32


@dataclass
class Detections:
    """Per piece (same index as Pieces): the cameras' reports."""

    frame_us: np.ndarray  # capture instant
    encoder: np.ndarray  # unwrapped count at capture (the report carries it wrapped)
    travel_m: np.ndarray  # true belt travel at capture
    x_m: np.ndarray  # reported centre past the view line (depth camera)
    nir_x_m: np.ndarray  # the NIR camera's centre
    nir_gangue: np.ndarray  # the NIR class
    a_m: np.ndarray  # depth camera
    b_m: np.ndarray
    h_m: np.ndarray
    nir_a_m: np.ndarray  # NIR 2-D box
    nir_b_m: np.ndarray
    deliver_us: np.ndarray  # when the host has the frame's detections

    def wrapped_encoder(self, idx: np.ndarray) -> np.ndarray:
        return wrap_int32(self.encoder[idx])


def observe(cfg: Config, belt: Belt, pieces: Pieces, rng: np.random.Generator) -> Detections:
    """The cameras' view of every piece (vectorized)."""
    v = cfg.vision
    n = len(pieces)
    frame_us = max(1, round(v.frame_s * US))
    t_cross = belt.time_at_travel(pieces.s_cam_m)
    frame = np.ceil(t_cross / frame_us).astype(np.int64) * frame_us
    travel = belt.travel_m(frame)
    x_true = travel - pieces.s_cam_m
    noise = lambda sigma: 1.0 + sigma * rng.standard_normal(n)  # noqa: E731
    flip = rng.uniform(0, 1, n) < v.nir_error_rate
    # one latency per frame, in frame order (a FIFO pipeline)
    frames, first = np.unique(frame, return_index=True)
    lat = v.latency_s + v.latency_jitter_s * rng.uniform(-1, 1, len(frames))
    deliver = np.maximum.accumulate(frames + np.rint(lat * US).astype(np.int64))
    deliver_of = deliver[np.searchsorted(frames, frame)]
    return Detections(
        frame_us=frame,
        encoder=belt.counts(frame),
        travel_m=travel,
        x_m=x_true + v.position_sigma_m * rng.standard_normal(n),
        nir_x_m=x_true + v.nir_position_sigma_m * rng.standard_normal(n),
        nir_gangue=pieces.gangue ^ flip,
        a_m=pieces.a_m * noise(v.size_sigma),
        b_m=pieces.b_m * noise(v.size_sigma),
        h_m=pieces.h_m * noise(v.size_sigma),
        nir_a_m=pieces.a_m * noise(v.nir_size_sigma),
        nir_b_m=pieces.b_m * noise(v.nir_size_sigma),
        deliver_us=deliver_of,
    )


def frame_batches(det: Detections) -> list[tuple[int, np.ndarray]]:
    """(delivery instant, piece indices) per frame, in delivery order."""
    order = np.lexsort((np.arange(len(det.deliver_us)), det.deliver_us))
    d = det.deliver_us[order]
    cuts = np.flatnonzero(np.diff(d)) + 1
    return [(int(d[g[0]]), order[g]) for g in np.split(np.arange(len(d)), cuts) if len(g)]
