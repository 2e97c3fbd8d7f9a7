"""The nozzle array of the plant and what its jets do to a piece: shared by the native plant
(`hil.plant`) and the FMU plant (`hil.plant_fmu`). The plant's own truth: its mounting comes from
`plant.nozzle_x_m`, `plant.nozzle_z_m` and `plant.angle_error_deg`, never from the planner's model.

The array of a lane (rows across the jet axis at `plant.row_pitch_m`, columns across the lane) is
aimed at (`plant.nozzle_x_m`, `plant.nozzle_z_m`) — horizontal distance downstream of the
discharge edge, height from the belt top — and blows at the angle the line sets (eq. (4) or
`nozzles.angle_deg`, a machine setting) plus `plant.angle_error_deg`. Each open port pushes along
the jet axis with

    P·M_q · jet_efficiency · 0.5^(s / jet_decay_m) · share · ramp(t)

P the drooped supply pressure of the blow, s the distance from the nozzle face to the piece along
the jet, `share` the part of the jet's spot (bore + 2·s·tan(half-angle)) that the piece's
silhouette covers, ramp(t) the valve's rise (`plant.valve_rise_s` from air on) and fall
(`plant.valve_fall_s`, ending at air off: within the documented close). A push off the piece's
centre spins it: the force is scaled by max(0, 1 + plant.spin_sigma · ecc · ξ), ξ ~ N(0, 1) once
per piece, and capped at what the open ports can deliver at all (ports · P·M_q · jet_efficiency ·
ramp): no piece gets more impulse than that, whatever its spin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.belt import US
from hil.valves import Blows
from host.blow_angle import blow_angle_deg
from foundation.config import Config

G = 9.80665  # standard gravity (m/s²): the plant's own
REACH_M = 0.25  # a jet may touch a piece whose centre is within this height of the aim point


@dataclass
class Flight:
    """Per piece: where it landed, what the jets did to it."""

    landing_m: np.ndarray  # horizontal distance of the landing point from the discharge edge
    jet_dv_mps: np.ndarray  # |velocity change| the jets gave it (= impulse / mass: they push along the axis)
    jet_x_m: np.ndarray  # centre's x when a jet first acted on it (NaN: never)
    blows: np.ndarray  # how many blows reached it
    paths: dict  # piece index -> (t_s, x_m, z_m) arrays, for the pieces asked for
    axis_x_m: np.ndarray  # centre's x where it first crossed its lane's jet axis (NaN: never)


class Array:
    """The nozzle array of one lane, as mounted (geometry in the x-z plane)."""

    def __init__(self, cfg: Config):
        p, nz = cfg.plant, cfg.nozzles
        th = math.radians(blow_angle_deg(cfg) + p.angle_error_deg)
        self.theta_deg = math.degrees(th)
        self.u = np.array([math.cos(th), math.sin(th)])  # along the jet
        self.n = np.array([-math.sin(th), math.cos(th)])  # across the jet, upward
        self.z_blow = p.nozzle_z_m
        self.aim = np.array([p.nozzle_x_m, p.nozzle_z_m])
        self.rows, self.cols = nz.grid_rows, nz.grid_cols
        self.row_t = (np.arange(self.rows) - (self.rows - 1) / 2) * p.row_pitch_m + p.array_offset_m
        # column (cols-1)//2, the one the planner fills first, sits on the lane's centre line
        self.col_y = (np.arange(self.cols) - (self.cols - 1) // 2) * p.col_pitch_m
        self.bore = nz.bore_m
        self.area = math.pi * nz.bore_m ** 2 / 4
        self.tan = math.tan(math.radians(p.jet_half_angle_deg))
        self.standoff = p.jet_standoff_m
        self.eff = p.jet_efficiency
        self.decay = p.jet_decay_m
        self.sin, self.cos = math.sin(th), math.cos(th)

    def mask_matrix(self, masks: np.ndarray) -> np.ndarray:
        """(n,) port masks -> (n, rows, cols) 0/1 (bit = row·cols + col)."""
        bits = np.arange(self.rows * self.cols, dtype=np.int64)
        on = (masks[:, None] >> bits[None, :]) & 1
        return on.reshape(len(masks), self.rows, self.cols).astype(float)

    def spot(self, s: np.ndarray) -> np.ndarray:
        return self.bore + 2.0 * np.maximum(s, 0.0) * self.tan

    def across(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Signed distance of centres (x, z) from the jet axis, across it (positive: above)."""
        return (x - self.aim[0]) * self.n[0] + (z - self.aim[1]) * self.n[1]


def axis_crossing(arr: Array, x: np.ndarray, z: np.ndarray, xn: np.ndarray, zn: np.ndarray) -> np.ndarray:
    """x where the step (x, z) -> (xn, zn) crosses the jet axis downward (linear within the step);
    NaN where it does not."""
    t0, t1 = arr.across(x, z), arr.across(xn, zn)
    crossed = (t0 > 0) & (t1 <= 0)
    frac = t0 / np.where(crossed, t0 - t1, 1.0)
    return np.where(crossed, x + frac * (xn - x), np.nan)


def _overlap(c1: np.ndarray, h1: np.ndarray | float, c2: np.ndarray, h2: np.ndarray | float) -> np.ndarray:
    """Length of [c1 ± h1] ∩ [c2 ± h2] (broadcasting)."""
    return np.maximum(np.minimum(c1 + h1, c2 + h2) - np.maximum(c1 - h1, c2 - h2), 0.0)


def drag_factor(cfg: Config, a: np.ndarray, b: np.ndarray, h: np.ndarray) -> np.ndarray:
    """½·ρ_air·C_d·A (kg/m) of each piece: its drag force is -drag_factor·|v|·v."""
    p = cfg.plant
    return 0.5 * p.air_density * p.drag_coefficient * (math.pi / 4) * b * (a + h) / 2


def landed_x(x: np.ndarray, z: np.ndarray, xn: np.ndarray, zn: np.ndarray, z_land: np.ndarray) -> np.ndarray:
    """Where the step (x, z) -> (xn, zn) crosses the level z_land (linear within the step)."""
    frac = (z - z_land) / np.maximum(z - zn, 1e-12)
    return x + frac * (xn - x)


@dataclass
class Jets:
    """The blows that can reach each piece, laid out for `jet_force`: row r is piece `blown[r]`,
    times in s since the piece left the edge, K blows per row (padded)."""

    arr: Array
    counts: np.ndarray  # (n,) blows that can reach each piece
    blown: np.ndarray  # (nb,) the pieces some blow can reach
    on_l: np.ndarray  # (nb, K) air on (inf: padding)
    off_l: np.ndarray  # (nb, K) air off
    W: np.ndarray  # (nb, K, rows) N per unit transverse share, per row of ports
    cap: np.ndarray  # (nb, K) N: every open port's full thrust P·M_q·jet_efficiency (the bound)
    half_along: np.ndarray  # (nb,) half the piece's extent along the jet
    e_half: np.ndarray  # (nb,) half its extent across the jet
    win_lo: np.ndarray  # (nb,) a jet may act from here ...
    win_hi: np.ndarray  # ... to here (s)
    xi: np.ndarray  # (nb,) how the piece happens to turn when pushed off its centre
    rise: float
    fall: float
    spin: float


def jets(cfg: Config, arr: Array, t_edge_us: np.ndarray, lane: np.ndarray, a: np.ndarray, b: np.ndarray,
         h: np.ndarray, y: np.ndarray, blows: Blows, rng: np.random.Generator) -> Jets:
    """Which blows can reach which piece (those of its lane while it passes the array)."""
    p = cfg.plant
    n = len(t_edge_us)
    t_in = np.sqrt(2 * np.maximum(h / 2 - (arr.z_blow + REACH_M), 0.0) / G)
    t_out = np.sqrt(2 * np.maximum(h / 2 - (arr.z_blow - REACH_M), 0.0) / G)
    w_lo = t_edge_us + t_in * US
    w_hi = t_edge_us + t_out * US
    slots: list[list[int]] = [[] for _ in range(n)]
    for ln in np.unique(lane):
        sel = np.flatnonzero(blows.lane == ln)
        if not len(sel):
            continue
        on, off = blows.on_us[sel], blows.off_us[sel]
        order = np.argsort(on)
        sel, on, off = sel[order], on[order], off[order]
        longest = float(np.max(off - on))
        mine = np.flatnonzero(lane == ln)
        lo = np.searchsorted(on, w_lo[mine] - longest, "left")
        hi = np.searchsorted(on, w_hi[mine], "right")
        for i, l0, h0 in zip(mine.tolist(), lo.tolist(), hi.tolist()):
            for k in range(l0, h0):
                if off[k] > w_lo[i] and on[k] < w_hi[i]:
                    slots[i].append(int(sel[k]))
    blown = np.array([i for i in range(n) if slots[i]], dtype=np.int64)
    counts = np.array([len(s) for s in slots], dtype=np.int64)
    nb = len(blown)
    K = max((len(slots[i]) for i in blown), default=0)
    sl = np.full((nb, K), -1, dtype=np.int64)
    for r, i in enumerate(blown.tolist()):
        sl[r, :len(slots[i])] = slots[i]
    valid = sl >= 0
    s_idx = np.where(valid, sl, 0)
    on_l = np.where(valid, (blows.on_us[s_idx] - t_edge_us[blown, None]) / US, np.inf)
    off_l = np.where(valid, (blows.off_us[s_idx] - t_edge_us[blown, None]) / US, np.inf)
    force0 = np.where(valid, blows.pressure_pa[s_idx] * arr.area * arr.eff, 0.0)  # N per port, full share
    M = arr.mask_matrix(blows.mask[s_idx].reshape(-1)).reshape(nb, K, arr.rows, arr.cols)
    cap = M.sum(axis=(2, 3)) * force0
    # across the lane the share is fixed (no sideways motion): spot at the aim's distance
    half_along = (a[blown] * arr.cos + h[blown] * arr.sin) / 2
    d_nom = arr.spot(np.maximum(arr.standoff - half_along, 0.0))
    ov_y = _overlap(y[blown, None], b[blown, None] / 2, arr.col_y[None, :], d_nom[:, None] / 2) / d_nom[:, None]
    W = np.einsum("nkrc,nc->nkr", M, ov_y) * force0[:, :, None]  # N per unit transverse share
    e_half = (a[blown] * arr.sin + h[blown] * arr.cos) / 2
    win_lo = np.min(on_l, axis=1, initial=np.inf)
    win_hi = np.max(np.where(valid, off_l, -np.inf), axis=1, initial=-np.inf)
    xi = rng.standard_normal(nb) if nb else np.zeros(0)
    return Jets(arr, counts, blown, on_l, off_l, W, cap, half_along, e_half, win_lo, win_hi, xi,
                p.valve_rise_s, p.valve_fall_s, p.spin_sigma)


def _mean_ramp(t0: np.ndarray, t1: np.ndarray, start: np.ndarray, length: float) -> np.ndarray:
    """Mean over [t0, t1] of clip((t − start) / length, 0, 1) (a step when length is 0), exactly."""
    def F(t: np.ndarray) -> np.ndarray:  # its antiderivative, 0 before `start`
        d = t - start
        if length <= 0:
            return np.maximum(d, 0.0)
        return np.where(d <= 0, 0.0, np.where(d < length, d * d / (2 * length), d - length / 2))

    with np.errstate(invalid="ignore"):
        m = (F(t1) - F(t0)) / (t1 - t0)
    return np.nan_to_num(m, nan=0.0)


def ramp(j: Jets, act: np.ndarray, tau: float | np.ndarray, dt: float | np.ndarray) -> np.ndarray:
    """(len(act), K): the mean of each blow's rise-and-fall over the step [tau, tau + dt]; the
    rise starts at air on, the fall ends at air off."""
    t0 = np.reshape(np.asarray(tau, dtype=float), (-1, 1))
    t1 = t0 + np.reshape(np.asarray(dt, dtype=float), (-1, 1))
    up = _mean_ramp(t0, t1, j.on_l[act], j.rise)
    down = _mean_ramp(t0, t1, j.off_l[act] - j.fall, j.fall)
    return np.maximum(up - down, 0.0)


def jet_force(j: Jets, act: np.ndarray, x: np.ndarray, z: np.ndarray, tau: float | np.ndarray,
              dt: float | np.ndarray) -> np.ndarray:
    """Mean force (N, along the jet axis) of every blow on the pieces of rows `act` at centres
    (x, z), over the step [tau, tau + dt] (s since each left the edge; scalars or one per row)."""
    arr = j.arr
    dx, dz = x - arr.aim[0], z - arr.aim[1]
    t_p = dx * arr.n[0] + dz * arr.n[1]
    s = dx * arr.u[0] + dz * arr.u[1] + arr.standoff - j.half_along[act]
    D = arr.spot(s)
    ov_t = _overlap(t_p[:, None], j.e_half[act, None], arr.row_t[None, :], D[:, None] / 2) / D[:, None]
    rmp = ramp(j, act, tau, dt)
    f_row = np.einsum("nkr,nr,nk->nr", j.W[act], ov_t, rmp)  # force per row of ports
    f = f_row.sum(axis=1)
    if j.spin:  # an off-centre push spins the piece: its share of the jet turns random
        arm = (f_row @ arr.row_t) / np.maximum(f, 1e-12) - t_p
        ecc = np.minimum(np.abs(arm) / j.e_half[act], 1.0)
        f = f * np.maximum(1.0 + j.spin * ecc * j.xi[act], 0.0)
    f = f * np.power(0.5, np.maximum(s, 0) / arr.decay)
    return np.minimum(f, np.einsum("nk,nk->n", j.cap[act], rmp))
