"""The plant, the truth of every flight: richer than the planner's model, and never read by it.

A piece leaves the discharge edge at its belt's speed times a slip factor, its centre h/2 above
the belt, and flies under gravity and air drag (½·ρ_air·C_d·A·|v|·v) until its bottom reaches the
landing level `geometry.fall_height_m` below the belt. The nozzle array of its lane (rows across
the jet axis at `plant.row_pitch_m`, columns across the lane) is aimed at the point where a piece
of `plant.aim_height_m` crosses the blow level of the line's geometry, at the line's blow angle.
Each open port pushes along the jet axis with

    P·M_q · jet_efficiency · 0.5^(s / jet_decay_m) · share · ramp(t)

where P is the supply pressure at the valves (with droop), s the distance from the nozzle face to
the piece along the jet, `share` the part of the jet's spot (diameter bore + 2·s·tan(half-angle))
that the piece's silhouette covers, and ramp(t) the valve's rise and fall. A push off the piece's
centre (the jet's force centre away from the piece's, relative to its half-extent: `ecc` in 0..1)
spins it, and the share it then presents is random: the force is scaled by
max(0, 1 + plant.spin_sigma · ecc · ξ), ξ ~ N(0, 1) once per piece. Every blow on a lane
acts on every piece of that lane it reaches (a neighbour's blow can push a coal piece).

Integration: fixed steps with numpy over all pieces at once (`plant.dt_s` while a jet may act,
ten times coarser in free flight), landing interpolated within the step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.belt import US
from hil.valves import Blows
from foundation.config import Config
from host.model import G, Model, blow_angle_deg

REACH_M = 0.25  # a jet may touch a piece whose centre is within this height of the blow level


@dataclass
class Flight:
    """Per piece: where it landed, what the jets did to it."""

    landing_m: np.ndarray  # horizontal distance of the landing point from the discharge edge
    jet_dv_mps: np.ndarray  # |velocity change| the jets gave it
    jet_x_m: np.ndarray  # centre's x when a jet first acted on it (NaN: never)
    blows: np.ndarray  # how many blows reached it
    paths: dict  # piece index -> (t_s, x_m, z_m) arrays, for the pieces asked for


class Array:
    """The nozzle array of one lane, as the plant sees it (geometry in the x-z plane)."""

    def __init__(self, cfg: Config):
        p, nz = cfg.plant, cfg.nozzles
        model = Model(cfg)  # the line's mounting: blow level, angle and aim from the line config
        th = math.radians(blow_angle_deg(cfg))
        self.u = np.array([math.cos(th), math.sin(th)])  # along the jet
        self.n = np.array([-math.sin(th), math.cos(th)])  # across the jet, upward
        self.z_blow = -model.h0_base
        self.aim = np.array([float(model.x0(np.array(p.aim_height_m))), self.z_blow])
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


def _overlap(c1, h1, c2, h2):
    """Length of [c1 ± h1] ∩ [c2 ± h2] (broadcasting)."""
    return np.maximum(np.minimum(c1 + h1, c2 + h2) - np.maximum(c1 - h1, c2 - h2), 0.0)


def drag_factor(cfg: Config, a: np.ndarray, b: np.ndarray, h: np.ndarray) -> np.ndarray:
    """½·ρ_air·C_d·A (kg/m) of each piece: its drag force is -drag_factor·|v|·v."""
    p = cfg.plant
    return 0.5 * p.air_density * p.drag_coefficient * (math.pi / 4) * b * (a + h) / 2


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
    """Which blows can reach which piece (those of its lane while it crosses the blow level)."""
    p = cfg.plant
    n = len(t_edge_us)
    t_in = np.sqrt(2 * np.maximum(h / 2 - (arr.z_blow + REACH_M), 0.0) / G)
    t_out = np.sqrt(2 * (h / 2 - (arr.z_blow - REACH_M)) / G)
    w_lo = t_edge_us + t_in * US
    w_hi = t_edge_us + t_out * US
    fall_us = p.valve_fall_s * US
    slots: list[list[int]] = [[] for _ in range(n)]
    for ln in np.unique(lane):
        sel = np.flatnonzero(blows.lane == ln)
        if not len(sel):
            continue
        on, off = blows.on_us[sel], blows.off_us[sel] + fall_us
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
    counts = np.array([len(s) for s in slots])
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
    # across the lane the share is fixed (no sideways motion): spot at the aim's distance
    half_along = (a[blown] * arr.cos + h[blown] * arr.sin) / 2
    d_nom = arr.spot(np.maximum(arr.standoff - half_along, 0.0))
    ov_y = _overlap(y[blown, None], b[blown, None] / 2, arr.col_y[None, :], d_nom[:, None] / 2) / d_nom[:, None]
    W = np.einsum("nkrc,nc->nkr", M, ov_y) * force0[:, :, None]  # N per unit transverse share
    e_half = (a[blown] * arr.sin + h[blown] * arr.cos) / 2
    win_lo = np.min(on_l, axis=1, initial=np.inf)
    win_hi = np.max(np.where(valid, off_l, -np.inf), axis=1, initial=-np.inf) + p.valve_fall_s
    xi = rng.standard_normal(nb) if nb else np.zeros(0)
    return Jets(arr, counts, blown, on_l, off_l, W, half_along, e_half, win_lo, win_hi, xi,
                p.valve_rise_s, p.valve_fall_s, p.spin_sigma)


def jet_force(j: Jets, act: np.ndarray, x: np.ndarray, z: np.ndarray, tau, dt) -> np.ndarray:
    """Force (N, along the jet axis) of every blow on the pieces of rows `act` at centres (x, z),
    over the step [tau, tau + dt] (s since each left the edge; scalars or one per row)."""
    arr = j.arr
    dx, dz = x - arr.aim[0], z - arr.aim[1]
    t_p = dx * arr.n[0] + dz * arr.n[1]
    s = dx * arr.u[0] + dz * arr.u[1] + arr.standoff - j.half_along[act]
    D = arr.spot(s)
    ov_t = _overlap(t_p[:, None], j.e_half[act, None], arr.row_t[None, :], D[:, None] / 2) / D[:, None]
    tm = np.reshape(tau + dt / 2, (-1, 1))
    up = np.clip((tm - j.on_l[act]) / j.rise, 0, 1) if j.rise > 0 else (tm >= j.on_l[act]).astype(float)
    down = np.clip((tm - j.off_l[act]) / j.fall, 0, 1) if j.fall > 0 else (tm >= j.off_l[act]).astype(float)
    ramp = np.maximum(up - down, 0.0)
    f_row = np.einsum("nkr,nr,nk->nr", j.W[act], ov_t, ramp)  # force per row of ports
    f = f_row.sum(axis=1)
    if j.spin:  # an off-centre push spins the piece: its share of the jet turns random
        arm = (f_row @ arr.row_t) / np.maximum(f, 1e-12) - t_p
        ecc = np.minimum(np.abs(arm) / j.e_half[act], 1.0)
        f = f * np.maximum(1.0 + j.spin * ecc * j.xi[act], 0.0)
    return f * np.power(0.5, np.maximum(s, 0) / arr.decay)


def landed_x(x: np.ndarray, z: np.ndarray, xn: np.ndarray, zn: np.ndarray, z_land: np.ndarray) -> np.ndarray:
    """Where the step (x, z) -> (xn, zn) crosses the level z_land (linear within the step)."""
    frac = (z - z_land) / np.maximum(z - zn, 1e-12)
    return x + frac * (xn - x)


def fly(cfg: Config, t_edge_us: np.ndarray, v_leave: np.ndarray, lane: np.ndarray, a: np.ndarray,
        b: np.ndarray, h: np.ndarray, y: np.ndarray, mass: np.ndarray, blows: Blows,
        rng: np.random.Generator, trace: tuple[int, ...] = ()) -> Flight:
    """Fly pieces (arrays, one entry each) that leave the edge at `t_edge_us` with speed
    `v_leave`, through the blows of their lanes, to the landing level: natively, or through the
    FMU of `plant.fmu_path` when `plant.model` is fmu."""
    if cfg.plant.model == "fmu":
        from hil import plant_fmu

        return plant_fmu.fly(cfg, t_edge_us, v_leave, lane, a, b, h, y, mass, blows, rng, trace)
    p = cfg.plant
    arr = Array(cfg)
    n = len(t_edge_us)
    z_land = h / 2 - cfg.geometry.fall_height_m
    jt = jets(cfg, arr, t_edge_us, lane, a, b, h, y, blows, rng)
    blown = jt.blown
    # -- state --------------------------------------------------------------------------
    x = np.zeros(n)
    z = h / 2
    vx = v_leave.astype(float).copy()
    vz = np.zeros(n)
    dvx = np.zeros(n)
    dvz = np.zeros(n)
    jet_x = np.full(n, np.nan)
    landing = np.full(n, np.nan)
    drag_k = drag_factor(cfg, a, b, h) / mass
    nb = len(blown)
    m_b = mass[blown]
    jet_lo, jet_hi = (float(np.min(jt.win_lo)), float(np.max(jt.win_hi))) if nb else (0.0, 0.0)
    dt_fine = p.dt_s
    dt_coarse = 10 * p.dt_s
    tau = 0.0
    flying = np.ones(n, dtype=bool)
    traced = {i: ([0.0], [0.0], [float(z[i])]) for i in trace if 0 <= i < n}
    while flying.any():
        fine = nb and jet_lo - dt_coarse <= tau <= jet_hi
        dt = dt_fine if fine else dt_coarse
        # drag (explicit) and gravity (exact within the step)
        speed = np.hypot(vx, vz)
        ax = -drag_k * speed * vx
        az = -drag_k * speed * vz - G
        if fine:
            act = np.flatnonzero((jt.win_lo <= tau + dt) & (jt.win_hi >= tau) & flying[blown])
            if len(act):
                gi = blown[act]
                acc = jet_force(jt, act, x[gi], z[gi], tau, dt) / m_b[act]
                jx, jz = acc * arr.u[0], acc * arr.u[1]
                ax[gi] += jx
                az[gi] += jz
                dvx[gi] += jx * dt
                dvz[gi] += jz * dt
                first = (acc > 0) & np.isnan(jet_x[gi])
                jet_x[gi[first]] = x[gi[first]]
        xn = x + vx * dt + 0.5 * ax * dt * dt
        zn = z + vz * dt + 0.5 * az * dt * dt
        vx = vx + ax * dt
        vz = vz + az * dt
        down_now = flying & (zn <= z_land)
        if down_now.any():
            landing[down_now] = landed_x(x[down_now], z[down_now], xn[down_now], zn[down_now], z_land[down_now])
            flying &= ~down_now
        for i, (ts, xs, zs) in traced.items():
            if flying[i]:
                ts.append(tau + dt), xs.append(float(xn[i])), zs.append(float(zn[i]))
            elif down_now[i]:
                ts.append(tau + dt), xs.append(float(landing[i])), zs.append(float(z_land[i]))
        x = np.where(flying, xn, x)
        z = np.where(flying, zn, z)
        tau += dt
        if tau > 10.0:  # nothing flies this long: guard against a piece blown upward forever
            landing[flying] = x[flying]
            break
    paths = {i: tuple(np.array(v) for v in tr) for i, tr in traced.items()}
    return Flight(landing, np.hypot(dvx, dvz), jet_x, jt.counts, paths)
