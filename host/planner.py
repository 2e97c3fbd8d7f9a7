"""Detections → blow plans, a whole batch at once (README "Planner": ports/time strategy, port
split, port mask, fire pulse, coil time).

Timing: the fire pulse aims the air at the moment the piece has thrown k1·x0 + x0_offset_m
(eq. (28)'s correction of the pre-blow throw, so calibration moves the blow as well as the landing), less the
belt's travel during `nozzles.open_latency_s` plus half a PLC scan (the PLC opens at the first
scan at or past the pulse). The coil time `blow_s` is the planned air time t_q (`air_s`) plus
open − close latency, less half a scan: the PLC closes at the first scan at or past it, so the air
lasts t_q within ± half a scan, t_q on average."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foundation.config import Config
from host.model import POSTURES, Model, mass, posture

INT32 = 2 ** 32


def wrap_int32(v: np.ndarray) -> np.ndarray:
    """Wrap integer counts into signed 32-bit (two's complement)."""
    v = np.asarray(v, dtype=np.int64)
    return ((v + 2 ** 31) % INT32) - 2 ** 31


def port_order(rows: int, cols: int) -> tuple[list[int], list[int]]:
    """The two fill orders of a lane's nozzle grid (bit = row·cols + col, row 0 the lowest).

    Vertical ports fill the centre column bottom-up, then the columns beside it (right, left,
    next right, ...). Horizontal ports fill the middle row from the centre outward (right,
    left, ...), then the rows beside it (above, below, ...)."""

    def outward(n: int) -> list[int]:
        centre = (n - 1) // 2
        out = [centre]
        for k in range(1, n):
            for c in (centre + k, centre - k):
                if 0 <= c < n and c not in out:
                    out.append(c)
        return out

    vertical = [r * cols + c for c in outward(cols) for r in range(rows)]
    horizontal = [r * cols + c for r in outward(rows) for c in outward(cols)]
    return vertical, horizontal


def mask_table(rows: int, cols: int, max_ports: int) -> np.ndarray:
    """table[i, j]: the port mask of i vertical and j horizontal ports (popcount i + j)."""
    vertical, horizontal = port_order(rows, cols)
    table = np.zeros((max_ports + 1, max_ports + 1), dtype=np.int64)
    for i in range(max_ports + 1):
        base = 0
        for bit in vertical[:i]:
            base |= 1 << bit
        mask = base
        free = [bit for bit in horizontal if not base >> bit & 1]
        for j in range(max_ports + 1 - i):
            table[i, j] = mask
            if j < len(free):
                mask |= 1 << free[j]
    return table


@dataclass
class Plans:
    """One batch of plans; `error[k]` is None for a planned gangue, else why not."""

    posture: np.ndarray
    mass_kg: np.ndarray
    theta_deg: float
    x0_m: np.ndarray
    force_n: np.ndarray
    ports_exact: np.ndarray
    ports: np.ndarray
    ports_vertical: np.ndarray
    ports_horizontal: np.ndarray
    blow_s: np.ndarray
    predicted_x_m: np.ndarray
    saturated: np.ndarray
    fire_pulse: np.ndarray
    port_mask: np.ndarray
    error: list
    air_s: np.ndarray  # planned air-on time t_q; blow_s is the coil time that delivers it

    def record(self, k: int) -> dict:
        """Plan k as the JSON fields of README "flexsort plan" (without id and lane)."""
        return {
            "posture": POSTURES[int(self.posture[k])],
            "mass_kg": float(self.mass_kg[k]),
            "theta_deg": float(self.theta_deg),
            "x0_m": float(self.x0_m[k]),
            "force_n": float(self.force_n[k]),
            "ports_exact": float(self.ports_exact[k]),
            "ports": int(self.ports[k]),
            "ports_vertical": int(self.ports_vertical[k]),
            "ports_horizontal": int(self.ports_horizontal[k]),
            "blow_s": float(self.blow_s[k]),
            "predicted_x_m": float(self.predicted_x_m[k]),
            "saturated": bool(self.saturated[k]),
            "fire_pulse": int(self.fire_pulse[k]),
            "port_mask": int(self.port_mask[k]),
        }


def coil_offset_s(cfg: Config) -> float:
    """Coil time − planned air time: the valve opens `open_latency_s` after the coil, closes
    `close_latency_s` after it, and the PLC rounds the coil time up to a scan (−half a scan)."""
    nz = cfg.nozzles
    return nz.open_latency_s - nz.close_latency_s - cfg.plc.scan_s / 2


def pulse_latency_s(cfg: Config) -> float:
    """Fire pulse → air on, as the planner compensates it: the valve and half a scan."""
    return cfg.nozzles.open_latency_s + cfg.plc.scan_s / 2


class Planner:
    """The flexible sorting model for one line configuration; `plan()` solves a batch."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.model = Model(cfg)
        n = cfg.nozzles
        self.masks = mask_table(n.grid_rows, n.grid_cols, n.max_ports)

    def plan(self, a: np.ndarray, b: np.ndarray, h: np.ndarray, x_m: np.ndarray,
             encoder: np.ndarray, force_ports: int | np.ndarray | None = None,
             force_blow_s: float | np.ndarray | None = None) -> Plans:
        """Plan gangue with box sides a (along), b (across), height h, centre x_m from the camera
        line and the encoder count at capture. `force_ports`/`force_blow_s` fix the ports or the
        blow time (the fixed-blow strategies of the HIL ablation) instead of solving them."""
        cfg, model = self.cfg, self.model
        nz = cfg.nozzles
        a, b, h, x_m = (np.asarray(v, dtype=float) for v in (a, b, h, x_m))
        target = cfg.geometry.target_m
        code, aspect = posture(a, b, h)
        m = mass(cfg, a, b, h)
        x0 = model.x0_corrected(h)  # the pre-blow throw, corrected (eq. 28): where the air should come on
        unreachable = model.xr_unblown(h) >= target
        with np.errstate(invalid="ignore", divide="ignore"):
            f_star = model.force_for(h, m, nz.default_blow_s, target)
            d_exact = f_star / model.port_force
            d = np.clip(np.ceil(np.nan_to_num(d_exact, nan=1.0)), 1, nz.max_ports).astype(np.int64)
            if force_ports is not None:
                d = np.broadcast_to(np.asarray(force_ports, dtype=np.int64), d.shape).copy()
            force = d * model.port_force
            t = model.blow_time_for(h, m, force, target)
            if force_blow_s is not None:
                t = np.broadcast_to(np.asarray(force_blow_s, dtype=float), d.shape)
                saturated = np.zeros(d.shape, dtype=bool)
            else:
                saturated = np.isnan(t) | (t < nz.min_blow_s) | (t > nz.max_blow_s)
                t = np.where(np.isnan(t), nz.max_blow_s, t)  # no blow time reaches it: blow longest
            t = np.clip(t, nz.min_blow_s, nz.max_blow_s)
            predicted = model.xr(h, m, force, t)
        i = np.rint(aspect / (aspect + 1.0) * d).astype(np.int64)
        j = d - i
        lead = cfg.geometry.camera_to_discharge_m - x_m + x0 - model.v0 * pulse_latency_s(cfg)
        coil = np.maximum(t + coil_offset_s(cfg), 1e-6)
        counts = lead * cfg.encoder.pulses_per_m
        far = ~(np.abs(counts) < 2 ** 31)  # no signed 32-bit count tells where it is
        pulse = wrap_int32(np.asarray(encoder, dtype=np.int64)
                           + np.rint(np.where(far, 0.0, counts)).astype(np.int64))
        error: list = [None] * len(a)
        for k in np.flatnonzero(far):
            error[k] = (f"x_m: {float(x_m[k])} m puts the fire pulse {float(counts[k]):.4g} counts "
                        "away, beyond a signed 32-bit encoder count")
        for k in np.flatnonzero(unreachable | np.isnan(f_star)):
            error[k] = (f"target {target} m is reached without a blow "
                        f"(unblown x_r = {float(model.xr_unblown(h[k])):.4f} m)")
        return Plans(code, m, model.theta_deg, x0, f_star, d_exact, d, i, j, coil, predicted,
                     saturated, pulse, self.masks[i, j], error, np.asarray(t, dtype=float))
