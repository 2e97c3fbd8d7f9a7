"""Range frames of a pinhole depth camera looking at TruthPieces (the rig's synthetic truth).

Each pixel's ray (from `host.fusion.pinhole.rays`, the calibration the host back-projects with)
is cast against the belt plane and each piece in view: a piece is the shape the height-map
renderer draws (an ellipsoid's upper half on a vertical wall down to the belt, yawed), so a
camera off to the side sees its wall, and the belt behind a tall piece is hidden. The reading
is the distance along the optical axis, with Gaussian noise `noise_m`, in counts of
`depth_camera.unit_m` (16-bit mm by default; no reading: 0, or NaN for a float camera).

    cam = PinholeRenderer(cfg, noise_m=0.001, seed=1)
    frame = cam.render(pieces, encoder)        # raw layout of the camera
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from hil.scene_render import NOISE_BANK_FRAMES, DepthRenderer, TruthPiece
from foundation.config import Config
from host.fusion.camera import DepthCamera
from host.fusion.pinhole import PinholeView, project, rays


class PinholeRenderer:
    """Renders range frames of TruthPieces as the configured pinhole camera delivers them.
    `cam` is the belt grid the host measures on (its view: for scene culling and frame steps)."""

    def __init__(self, cfg: Config, noise_m: float = 0.001, dropout: float = 0.0, seed: int = 0,
                 dtype: type = np.uint16) -> None:
        self.camera = DepthCamera.from_config(cfg)
        if not self.camera.pinhole:
            raise ValueError("PinholeRenderer needs depth_camera.model = \"pinhole\"")
        self.cam = PinholeView(self.camera).grid
        self.noise_m, self.dropout = noise_m, dropout
        self.rng = np.random.default_rng(seed)
        self.dtype = np.dtype(dtype)
        c = self.camera
        self._k = rays(c)
        self._ground = -c.height_m / self._k[2]  # range to the belt plane, per pixel
        self._bank: np.ndarray | None = None

    def ranges(self, pieces: Sequence[TruthPiece], encoder: int) -> np.ndarray:
        """Noise-free ranges along the optical axis (m, float64, canonical layout)."""
        c = self.camera
        kx, ky, kz = self._k
        d = self._ground.copy()
        ppm = c.pulses_per_m
        for p in pieces:
            xc, yc = p.x_at(encoder, ppm), p.y_m
            ha, hb = p.box_a_m / 2, p.box_b_m / 2
            cx = np.array([xc - ha, xc + ha] * 4)
            cy = np.array([yc - hb, yc - hb, yc + hb, yc + hb] * 2)
            cz = np.array([0.0] * 4 + [p.h_m] * 4)
            r, col, rng = project(c, cx, cy, cz)
            if (rng <= 0).any():
                continue
            i0, i1 = max(int(math.floor(r.min())), 0), min(int(math.ceil(r.max())) + 1, c.rows)
            j0, j1 = max(int(math.floor(col.min())), 0), min(int(math.ceil(col.max())) + 1, c.cols)
            if i0 >= i1 or j0 >= j1:
                continue
            win = (slice(i0, i1), slice(j0, j1))
            t = _hit(p, xc, yc, c, kx[win], ky[win], kz[win])
            np.fmin(d[win], t, out=d[win])
        return d

    def _noise(self) -> np.ndarray:
        c = self.camera
        n = c.rows * c.cols
        if self._bank is None:
            self._bank = self.rng.standard_normal(NOISE_BANK_FRAMES * n).astype(np.float32)
        o = int(self.rng.integers(0, len(self._bank) - n + 1))
        return self._bank[o:o + n].reshape(c.rows, c.cols)

    def render(self, pieces: Sequence[TruthPiece], encoder: int, reuse: bool = False) -> np.ndarray:
        """One raw range frame at `encoder` in the camera's units, dtype and layout (`reuse`:
        accepted for the height-map renderer's interface; every frame is a fresh array)."""
        c = self.camera
        counts = self.ranges(pieces, encoder) / c.unit_m
        if self.noise_m > 0:
            counts += self._noise() * (self.noise_m / c.unit_m)
        if self.dropout > 0:
            counts[self.rng.random(counts.shape) < self.dropout] = np.nan
        if self.dtype.kind == "f":
            out = counts.astype(self.dtype)
        else:
            top = float(np.iinfo(self.dtype.type).max)  # type: ignore[type-var]
            out = np.nan_to_num(np.clip(np.rint(counts), 0, top), nan=0).astype(self.dtype)
        return np.ascontiguousarray(c.raw(out))


def _hit(p: TruthPiece, xc: float, yc: float, c: DepthCamera, kx: np.ndarray, ky: np.ndarray,
         kz: np.ndarray) -> np.ndarray:
    """Range at which each ray (optical centre + t·k) first meets the piece (inf: it misses):
    the dome (upper half-ellipsoid) or the vertical wall below its equator."""
    cs, sn = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
    ia, ib, ih = 2 / p.a_m, 2 / p.b_m, 2 / p.h_m
    ox, oy, oz = c.offset_m - xc, c.across_origin_m - yc, c.height_m - p.h_m / 2
    u0, du = (ox * cs + oy * sn) * ia, (kx * cs + ky * sn) * ia
    v0, dv = (-ox * sn + oy * cs) * ib, (-kx * sn + ky * cs) * ib
    w0, dw = oz * ih, kz * ih
    inf = np.full(kx.shape, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        a2 = du * du + dv * dv
        b2 = u0 * du + v0 * dv
        c2 = u0 * u0 + v0 * v0 - 1
        a3 = a2 + dw * dw
        b3 = b2 + w0 * dw
        c3 = c2 + w0 * w0
        t_dome = (-b3 - np.sqrt(b3 * b3 - a3 * c3)) / a3
        dome = np.where(w0 + t_dome * dw >= 0, t_dome, inf)
        t_wall = (-b2 - np.sqrt(b2 * b2 - a2 * c2)) / a2
        w_wall = w0 + t_wall * dw
        wall = np.where((w_wall <= 0) & (w_wall >= -1), t_wall, inf)
    return np.fmin(np.nan_to_num(dome, nan=np.inf), np.nan_to_num(wall, nan=np.inf))


def renderer_for(cfg: Config, noise_m: float = 0.001, dropout: float = 0.0, seed: int = 0,
                 dtype: type = np.float32) -> "DepthRenderer | PinholeRenderer":
    """The renderer of the configured depth camera: a height map, or a pinhole's range frames."""
    if cfg.depth_camera.model == "pinhole":
        return PinholeRenderer(cfg, noise_m, dropout, seed, dtype)
    return DepthRenderer(cfg, noise_m, dropout, seed, dtype)
