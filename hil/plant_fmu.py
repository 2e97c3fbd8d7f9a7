"""The plant as an FMU (`plant.model = fmu`): each piece's flight stepped through an FMI 2.0
co-simulation FMU (hil.fmu_load; fmpy's FMU2Slave), its input the jet force of the native plant's
nozzle array (`hil.plant_jets.jets` / `jet_force`: the same geometry, efficiency, decay, share, ramp, spin).

Up to POOL pieces fly at once, one FMU instance each (one when the FMU may be instantiated only once
per process; a landed piece's instance is reset for the next). Per round the jet force on every piece
in the air comes from one numpy call, then each instance takes its (Fx, Fz), one doStep and gives its
state (x, z, vx, vz). A piece's communication step is `plant.dt_s` while its own blows may act and
10× that in free flight; the FMU's `max_step` (when it has one) is `plant.dt_s`. The landing point is
interpolated within the step that crosses the landing level, as in the native plant.
"""
from __future__ import annotations

import ctypes

import numpy as np
from fmpy.fmi1 import FMICallException

from hil.fmu_load import INPUTS, OUTPUTS, PARAMETERS, load
from hil.plant_jets import G, Array, Flight, axis_crossing, drag_factor, jet_force, jets, landed_x
from hil.valves import Blows
from foundation.errors import Failure
from foundation.config import Config

POOL = 256  # pieces in the air at once (numpy rounds over this many)
GUARD_S = 10.0  # nothing flies this long: a piece blown upward forever lands where it is


def fly(cfg: Config, t_edge_us: np.ndarray, v_leave: np.ndarray, lane: np.ndarray, a: np.ndarray,
        b: np.ndarray, h: np.ndarray, y: np.ndarray, mass: np.ndarray, blows: Blows,
        rng: np.random.Generator, trace: tuple[int, ...] = ()) -> Flight:
    """`hil.plant.fly` through the FMU of `plant.fmu_path` (same arguments, same Flight)."""
    fmu = load(cfg)
    arr = Array(cfg)
    jt = jets(cfg, arr, t_edge_us, lane, a, b, h, y, blows, rng)
    n = len(t_edge_us)
    z_land = h / 2 - cfg.geometry.fall_height_m
    row = np.full(n, -1, dtype=np.int64)
    row[jt.blown] = np.arange(len(jt.blown))
    win_lo = np.full(n, np.inf)
    win_hi = np.full(n, -np.inf)
    win_lo[jt.blown], win_hi[jt.blown] = jt.win_lo, jt.win_hi
    dt_fine, dt_coarse = cfg.plant.dt_s, 10 * cfg.plant.dt_s
    # per piece: its parameters (and zero inputs), set before its initialization
    names = list(INPUTS) + list(PARAMETERS) + (["max_step"] if "max_step" in fmu.vr else [])
    start = np.column_stack([np.zeros(n), np.zeros(n), mass, drag_factor(cfg, a, b, h), np.full(n, G),
                             np.zeros(n), h / 2, v_leave.astype(float), np.zeros(n)]
                            + ([np.full(n, dt_fine)] if "max_step" in fmu.vr else []))
    comps = fmu.pool(min(n, POOL))
    P = len(comps)
    s_ = fmu.slave
    vr_start = (ctypes.c_uint * len(names))(*[fmu.vr[k] for k in names])
    vr_in = (ctypes.c_uint * 2)(*[fmu.vr[k] for k in INPUTS])
    vr_out = (ctypes.c_uint * 4)(*[fmu.vr[k] for k in OUTPUTS])
    par = (ctypes.c_double * len(names))()
    par_np = np.ctypeslib.as_array(par)
    inp = (ctypes.c_double * (2 * P))()
    inp_np = np.ctypeslib.as_array(inp).reshape(P, 2)
    out = (ctypes.c_double * (4 * P))()
    out_np = np.ctypeslib.as_array(out).reshape(P, 4)  # the FMU's outputs are the state: x, z, vx, vz
    dp = ctypes.POINTER(ctypes.c_double)
    in_ref = [ctypes.cast(ctypes.addressof(inp) + 16 * k, dp) for k in range(P)]
    out_ref = [ctypes.cast(ctypes.addressof(out) + 32 * k, dp) for k in range(P)]
    piece = np.full(P, -1, dtype=np.int64)
    tau = np.zeros(P)
    landing = np.full(n, np.nan)
    dvx, dvz = np.zeros(n), np.zeros(n)
    jet_x = np.full(n, np.nan)
    axis_x = np.full(n, np.nan)
    traced: dict[int, tuple[list[float], list[float], list[float]]] = {int(i): ([], [], []) for i in trace if 0 <= i < n}
    nxt = 0

    def begin(k: int, i: int) -> None:
        c = comps[k]
        s_.fmi2Reset(c)  # whatever it flew before (in this call or an earlier one)
        par_np[:] = start[i]
        s_.fmi2SetReal(c, vr_start, len(names), par)
        s_.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
        s_.fmi2EnterInitializationMode(c)
        s_.fmi2ExitInitializationMode(c)
        s_.fmi2GetReal(c, vr_out, 4, out_ref[k])
        inp_np[k] = 0.0
        piece[k], tau[k] = i, 0.0
        if i in traced:
            for lst, v in zip(traced[i], (0.0, out_np[k, 0], out_np[k, 1])):
                lst.append(float(v))

    try:
        while True:
            for k in np.flatnonzero(piece < 0).tolist():
                if nxt >= n:
                    break
                begin(k, nxt)
                nxt += 1
            live = np.flatnonzero(piece >= 0)
            if not len(live):
                break
            pc, t = piece[live], tau[live]
            lo, hi = win_lo[pc], win_hi[pc]
            dt = np.where((lo - dt_coarse <= t) & (t <= hi), dt_fine, dt_coarse)
            act = (lo <= t + dt) & (hi >= t)
            f = np.zeros(len(live))
            x0, z0 = out_np[live, 0].copy(), out_np[live, 1].copy()
            if act.any():
                f[act] = jet_force(jt, row[pc[act]], x0[act], z0[act], t[act], dt[act])
            new_in = np.column_stack([f * arr.u[0], f * arr.u[1]])
            changed = np.any(new_in != inp_np[live], axis=1)
            inp_np[live] = new_in
            for k, tk, dk, ch in zip(live.tolist(), t.tolist(), dt.tolist(), changed.tolist()):
                c = comps[k]
                if ch:
                    s_.fmi2SetReal(c, vr_in, 2, in_ref[k])
                s_.fmi2DoStep(c, tk, dk, 1)
                s_.fmi2GetReal(c, vr_out, 4, out_ref[k])
            if act.any():  # what the jets did, as the native plant books it
                ia = pc[act]
                acc = f[act] / mass[ia]
                dvx[ia] += acc * arr.u[0] * dt[act]
                dvz[ia] += acc * arr.u[1] * dt[act]
                first = (acc > 0) & np.isnan(jet_x[ia])
                jet_x[ia[first]] = x0[act][first]
            xn, zn = out_np[live, 0], out_np[live, 1]
            t_new = t + dt
            open_axis = np.isnan(axis_x[pc])
            if open_axis.any():
                axis_x[pc[open_axis]] = axis_crossing(arr, x0[open_axis], z0[open_axis], xn[open_axis], zn[open_axis])
            down = zn <= z_land[pc]
            landing[pc[down]] = landed_x(x0[down], z0[down], xn[down], zn[down], z_land[pc[down]])
            stuck = ~down & (t_new > GUARD_S)
            landing[pc[stuck]] = xn[stuck]
            for j in np.flatnonzero(np.isin(pc, list(traced))).tolist():
                ts, xs, zs = traced[int(pc[j])]
                ts.append(float(t_new[j]))
                xs.append(float(landing[pc[j]] if down[j] else xn[j]))
                zs.append(float(z_land[pc[j]] if down[j] else zn[j]))
            tau[live] = t_new
            piece[live[down | stuck]] = -1
    except FMICallException as e:
        raise Failure(fmu.failed(e)) from None
    paths = {i: tuple(np.array(v) for v in tr) for i, tr in traced.items()}
    return Flight(landing, np.hypot(dvx, dvz), jet_x, jt.counts, paths, axis_x)
