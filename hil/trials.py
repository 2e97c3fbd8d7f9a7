"""The paper's Table 3 trials on the emulated rig: single gangue at several belt speeds, postures and
sizes, each planned by the flexible model, blown at its planned moment through the real valve
and flown through the plant; theory (the model: x0, x_q for the plan as issued) beside what the
rig "measured" (x0: the centre's distance when the jet first acts; x_q: the landing beyond it).
`flexsort calibrate` fits k1, k2, b1 (eqs. 29-31) from the CSV.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from hil import plant
from hil.belt import US
from hil.feeder import boxes
from hil.valves import Blows
from host.calibrate import TRIAL_COLUMNS
from foundation.config import Config
from host.model import POSTURES, Model, port_force
from host.planner import Planner

SPEEDS = (1.0, 1.2, 1.4, 1.6)
SIZES = (0.05, 0.10, 0.15)
COLUMNS = ["n", "speed_mps", "posture", "size_m", "a_m", "b_m", "h_m", "mass_kg", "ports", "blow_s",
           *TRIAL_COLUMNS, "theory_x_m"]


def trials(cfg: Config, per_cell: int = 3, speeds=SPEEDS, sizes=SIZES) -> list[dict]:
    """per_cell trials for every belt speed × posture × size (rows of the CSV)."""
    rng = np.random.default_rng(np.random.SeedSequence(cfg.sim.seed).spawn(6)[5])
    rows: list[dict] = []
    for v in speeds:
        c = cfg.with_values({"belt.speed_mps": float(v)})
        cells = [(p, s) for p in range(len(POSTURES)) for s in sizes for _ in range(per_cell)]
        posture = np.array([p for p, _ in cells])
        size = np.array([s for _, s in cells]) * rng.uniform(0.95, 1.05, len(cells))
        _, a, b, h = boxes(c, rng, size, posture)
        n = len(cells)
        vis = c.vision
        noisy = [x * (1 + vis.size_sigma * rng.standard_normal(n)) for x in (a, b, h)]
        plans = Planner(c).plan(*noisy, np.zeros(n), np.zeros(n, dtype=np.int64))
        ok = np.array([e is None for e in plans.error])
        pl = c.plant
        rho = pl.gangue_density * (1 + pl.density_sigma * rng.standard_normal(n))
        mass = rho * np.clip(pl.volume_factor * (1 + pl.volume_factor_sigma * rng.standard_normal(n)), 0.2, 0.9) * a * b * h
        t_edge = np.arange(n, dtype=np.int64) * 5 * US  # one at a time
        v_leave = v * pl.belt_speed_factor * pl.edge_speed_factor * (1 + pl.edge_speed_sigma * rng.standard_normal(n))
        va = c.valves
        jitter = va.jitter_s * rng.uniform(-1, 1, n)
        on = t_edge + np.rint((plans.x0_m / v + va.open_latency_s - c.nozzles.open_latency_s + jitter) * US).astype(np.int64)
        off = on + np.rint(plans.blow_s * US).astype(np.int64) + round((va.close_latency_s - va.open_latency_s) * US)
        supply = va.supply_pressure_pa if va.supply_pressure_pa is not None else c.nozzles.pressure_pa
        n_open = np.array([bin(int(m)).count("1") for m in plans.port_mask])
        blows = Blows(np.zeros(n, dtype=np.int64)[ok], plans.port_mask.astype(np.int64)[ok], on[ok], off[ok],
                      (supply * (1 - va.pressure_droop * n_open / (c.nozzles.grid_rows * c.nozzles.grid_cols)))[ok])
        fl = plant.fly(c, t_edge, v_leave, np.zeros(n, dtype=np.int64), a, b, h, np.zeros(n), mass, blows, rng)
        model = Model(c)
        xq = model.xq(noisy[2], plans.mass_kg, plans.ports * port_force(c), plans.blow_s)
        for k in range(n):
            if not ok[k] or not np.isfinite(fl.jet_x_m[k]):
                continue  # the jet never reached it: no measurement
            rows.append({
                "n": len(rows) + 1, "speed_mps": v, "posture": POSTURES[posture[k]], "size_m": round(float(size[k]), 4),
                "a_m": round(float(a[k]), 4), "b_m": round(float(b[k]), 4), "h_m": round(float(h[k]), 4),
                "mass_kg": round(float(mass[k]), 4), "ports": int(plans.ports[k]), "blow_s": round(float(plans.blow_s[k]), 5),
                "theory_x0_m": round(float(plans.x0_m[k]), 5), "theory_xq_m": round(float(xq[k]), 5),
                "actual_x0_m": round(float(fl.jet_x_m[k]), 5),
                "actual_xq_m": round(float(fl.landing_m[k] - fl.jet_x_m[k]), 5),
                "actual_x_m": round(float(fl.landing_m[k]), 5),
                "theory_x_m": round(float(plans.x0_m[k] + xq[k]), 5),
            })
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
