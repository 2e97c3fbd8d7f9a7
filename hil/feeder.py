"""The feed: every piece's truth (class, lane, box, posture, density, mass, place on the belt).

Pieces lie still on the belt, so each is placed by the belt travel `s_cam_m` at which its centre
crosses the camera's view line. Per lane the gaps along the belt are the clear gap
`feeder.min_gap_m` plus an exponential share, so that the mean rate is `feeder.rate_per_lane_hz`
(times `feeder.burst_factor` inside a burst). Sizes (the largest side of the box) are log-normal
cut to [size_min_m, size_max_m]; the posture sets the other sides (Table 1's ratio q = min(a,b)/h:
flat q > 1.3, oblate 0.6..1.3, vertical < 0.6). Everything is drawn at once with numpy.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.special import ndtr, ndtri

from foundation.errors import ConfigError
from foundation.config import Config
from host.model import FLAT, OBLATE, VERTICAL


@dataclass
class Pieces:
    """One array per attribute, index = piece id (sorted by the time it reaches the camera)."""

    lane: np.ndarray
    gangue: np.ndarray  # bool: the truth
    size_m: np.ndarray
    a_m: np.ndarray  # along the belt
    b_m: np.ndarray  # across
    h_m: np.ndarray  # height
    posture: np.ndarray  # FLAT / OBLATE / VERTICAL
    y_m: np.ndarray  # centre across the belt, from the lane's centre line
    density: np.ndarray
    mass_kg: np.ndarray
    s_cam_m: np.ndarray  # belt travel at which the centre crosses the view line

    def __len__(self) -> int:
        return len(self.lane)

    def take(self, idx: np.ndarray) -> "Pieces":
        return Pieces(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})


def _sizes(cfg: Config, rng: np.random.Generator, n: int) -> np.ndarray:
    f = cfg.feeder
    if f.size_log_sigma == 0:
        return np.clip(np.full(n, f.size_median_m), f.size_min_m, f.size_max_m)
    mu, sig = np.log(f.size_median_m), f.size_log_sigma
    lo, hi = ndtr((np.log(f.size_min_m) - mu) / sig), ndtr((np.log(f.size_max_m) - mu) / sig)
    if hi - lo < 1e-9:
        return np.clip(np.full(n, f.size_median_m), f.size_min_m, f.size_max_m)
    return np.exp(mu + sig * ndtri(rng.uniform(lo, hi, n)))


def boxes(cfg: Config, rng: np.random.Generator, size: np.ndarray,
          posture: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Posture (drawn by the feeder's mix unless given) and box sides (a along, b across, h) with
    `size` the largest side."""
    f = cfg.feeder
    n = len(size)
    u = rng.uniform(0, 1, n)
    if posture is None:
        posture = np.where(u < f.flat_fraction, FLAT,
                           np.where(u < f.flat_fraction + f.oblate_fraction, OBLATE, VERTICAL))
    second = size * rng.uniform(0.65, 1.0, n)  # the other horizontal side of a lying piece
    along_first = rng.uniform(0, 1, n) < 0.5
    a = np.where(along_first, size, second)
    b = np.where(along_first, second, size)
    q = np.where(posture == FLAT, rng.uniform(1.4, 2.6, n), rng.uniform(0.65, 1.25, n))
    h = np.minimum(np.minimum(a, b) / q, size)
    # a standing piece: its height is the size, its foot a small box
    va, vb = size * rng.uniform(0.3, 0.55, n), size * rng.uniform(0.3, 0.55, n)
    vertical = posture == VERTICAL
    a, b, h = np.where(vertical, va, a), np.where(vertical, vb, b), np.where(vertical, size, h)
    return posture, a, b, h


def generate(cfg: Config, rng: np.random.Generator, duration_s: float | None = None) -> Pieces:
    """Every piece that reaches the camera line within the run (sim.duration_s)."""
    f, plant = cfg.feeder, cfg.plant
    duration = cfg.sim.duration_s if duration_s is None else duration_s
    v = cfg.belt.speed_mps * plant.belt_speed_factor
    length = v * duration  # belt travel of the run
    lanes = cfg.belt.lanes
    parts = []
    for lane in range(lanes):
        n = int(f.rate_per_lane_hz * duration * max(1.0, f.burst_factor if f.burst_every_s else 1.0) * 1.5) + 50
        size = _sizes(cfg, rng, n)
        posture, a, b, h = boxes(cfg, rng, size)
        clear = (np.concatenate(([0.0], a[:-1])) + a) / 2 + f.min_gap_m
        mean_gap = v / f.rate_per_lane_hz
        free = mean_gap - float(np.mean(clear))
        if free <= 0:
            raise ConfigError(f"feeder.rate_per_lane_hz: {f.rate_per_lane_hz} pieces/s do not fit on a lane "
                              f"at {v:.2f} m/s with pieces of {np.mean(a) * 1e3:.0f} mm and feeder.min_gap_m")
        expo = rng.exponential(1.0, n)
        s_nominal = np.cumsum(clear + expo * free)
        if f.burst_every_s > 0:
            t = s_nominal / v
            in_burst = (t % f.burst_every_s) < f.burst_s
            expo = np.where(in_burst, expo / f.burst_factor, expo)
        s = np.cumsum(clear + expo * free) + rng.uniform(0, mean_gap)
        keep = s < length
        y_room = np.maximum(cfg.belt.lane_width_m - b, 0.0) / 2
        y = np.clip(rng.normal(0.0, f.lateral_sigma_m, n), -y_room, y_room)
        gangue = rng.uniform(0, 1, n) < f.gangue_fraction
        rho = np.where(gangue, plant.gangue_density, plant.coal_density) * (1 + plant.density_sigma * rng.standard_normal(n))
        vf = np.clip(plant.volume_factor * (1 + plant.volume_factor_sigma * rng.standard_normal(n)), 0.2, 0.9)
        rho = np.clip(rho, 500.0, 4000.0)
        mass = rho * vf * a * b * h
        parts.append(dict(lane=np.full(n, lane), gangue=gangue, size_m=size, a_m=a, b_m=b, h_m=h,
                          posture=posture, y_m=y, density=rho, mass_kg=mass, s_cam_m=s)
                     | {"_keep": keep})
    cols = {k: np.concatenate([p[k][p["_keep"]] for p in parts]) for k in parts[0] if k != "_keep"}
    order = np.argsort(cols["s_cam_m"], kind="stable")
    return Pieces(**{k: v[order] for k, v in cols.items()})
