"""The plant, the truth of every flight: richer than the planner's model, and never read by it.

A piece leaves the discharge edge at its belt's speed times a slip factor, its centre h/2 above
the belt, and flies under gravity and air drag (½·ρ_air·C_d·A·|v|·v) until its bottom reaches the
landing level `geometry.fall_height_m` below the belt, pushed on the way by the jets of its lane's
nozzle array (`hil.plant_jets`: the array's own mounting, the jets' force and its bound). Every
blow on a lane acts on every piece of that lane it reaches (a neighbour's blow can push a coal
piece).

Integration: fixed steps with numpy over all pieces at once (`plant.dt_s` while a jet may act,
ten times coarser in free flight; the jets' force averaged exactly over each step's ramp),
landing and jet-axis crossing interpolated within the step. `plant.model = fmu` flies them
through an FMU instead (`hil.plant_fmu`).
"""
from __future__ import annotations

import numpy as np

from hil.plant_jets import G, Array, Flight, axis_crossing, drag_factor, jet_force, jets, landed_x
from hil.valves import Blows
from foundation.config import Config

__all__ = ["Array", "Flight", "drag_factor", "fly", "jet_force", "jets", "landed_x"]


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
    axis_x = np.full(n, np.nan)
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
        open_axis = flying & np.isnan(axis_x)
        if open_axis.any():
            axis_x[open_axis] = axis_crossing(arr, x[open_axis], z[open_axis], xn[open_axis], zn[open_axis])
        down_now = flying & (zn <= z_land)
        if down_now.any():
            landing[down_now] = landed_x(x[down_now], z[down_now], xn[down_now], zn[down_now], z_land[down_now])
            flying &= ~down_now
        for i, (ts, xs, zs) in traced.items():
            if flying[i] or down_now[i]:
                ts.append(tau + dt)
                xs.append(float(xn[i] if flying[i] else landing[i]))
                zs.append(float(zn[i] if flying[i] else z_land[i]))
        x = np.where(flying, xn, x)
        z = np.where(flying, zn, z)
        tau += dt
        if tau > 10.0:  # nothing flies this long: guard against a piece blown upward forever
            landing[flying] = x[flying]
            break
    paths = {i: tuple(np.array(v) for v in tr) for i, tr in traced.items()}
    return Flight(landing, np.hypot(dvx, dvz), jet_x, jt.counts, paths, axis_x)
