"""The paper's Table 3 trials on the emulated rig, at any belt speeds: single gangue of three
postures and three sizes, each planned by the flexible model (the configuration's own k1, k2, b1
at that speed), switched on at the scan the PLC would fire it and off when its coil time has
elapsed on the scan grid, through the real valves (`hil.valves.ValveBank`) and flown through the
plant. Theory (the model: x0, x_q for the plan as issued) beside what the rig "measured":
x0 where the piece's centre crosses the jet axis with the jets off (what a high-speed camera on a
commissioning line films), x_q the blown landing beyond it. `flexsort calibrate` fits k1, k2, b1
(eqs. 29-31) from the CSV, per speed when it holds several.
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import IO, Iterable

import numpy as np

from foundation.errors import ConfigError, UsageError
from hil import plant
from hil.belt import US
from hil.feeder import boxes
from hil.valves import Blows, ValveBank
from host.calibrate import TRIAL_COLUMNS
from foundation.config import Config
from host.model import POSTURES, Model, port_force
from host.planner import Planner, pulse_latency_s
from plc_logic.function_block import ValveEvent

SPEEDS = (1.0, 1.2, 1.4, 1.6)  # the paper's Table 3
SIZES = (0.05, 0.10, 0.15)
SPACING_S = 5  # one piece at a time
COLUMNS = ["n", "speed_mps", "posture", "size_m", "a_m", "b_m", "h_m", "mass_kg", "ports", "blow_s", "air_s",
           "air_on_s", *TRIAL_COLUMNS, "theory_x_m"]


def _no_blows() -> Blows:
    e = np.zeros(0, dtype=np.int64)
    return Blows(e, e, e, e, np.zeros(0))


def trials(cfg: Config, per_cell: int = 3, speeds: Iterable[float] = SPEEDS, sizes: Iterable[float] = SIZES) -> list[dict]:
    """per_cell trials for every belt speed × posture × size (rows of the CSV). UsageError when
    the line's configuration does not hold at one of the speeds."""
    rng = np.random.default_rng(np.random.SeedSequence(cfg.sim.seed).spawn(6)[5])
    rows: list[dict] = []
    for v in speeds:
        try:
            c = cfg.with_values({"belt.speed_mps": float(v)})
        except ConfigError as e:
            raise UsageError(f"hil trials: at {v:g} m/s: {e}") from None
        cells = [(p, s) for p in range(len(POSTURES)) for s in sizes for _ in range(per_cell)]
        posture = np.array([p for p, _ in cells])
        size = np.array([s for _, s in cells]) * rng.uniform(0.95, 1.05, len(cells))
        _, a, b, h = boxes(c, rng, size, posture)
        n = len(cells)
        noisy = [x * (1 + c.vision.size_sigma * rng.standard_normal(n)) for x in (a, b, h)]
        plans = Planner(c).plan(noisy[0], noisy[1], noisy[2], np.zeros(n), np.zeros(n, dtype=np.int64))
        ok = np.array([e is None for e in plans.error])
        pl = c.plant
        rho = pl.gangue_density * (1 + pl.density_sigma * rng.standard_normal(n))
        kv = np.clip(pl.volume_factor * (1 + pl.volume_factor_sigma * rng.standard_normal(n)), 0.2, 0.9)
        mass = rho * kv * a * b * h
        t_edge = np.arange(n, dtype=np.int64) * SPACING_S * US
        v_belt = v * pl.belt_speed_factor
        v_leave = v_belt * pl.edge_speed_factor * (1 + pl.edge_speed_sigma * rng.standard_normal(n))
        # the PLC: on at the first scan at or past the pulse, off when the coil time has elapsed
        scan = max(1, round(c.plc.scan_s * US))
        t_pulse = t_edge + np.rint((plans.x0_m - v * pulse_latency_s(c)) / v_belt * US).astype(np.int64)
        on_scan = t_pulse + rng.integers(0, scan, n)
        coil = np.maximum(1, np.rint(plans.blow_s * US)).astype(np.int64)
        off_scan = on_scan + -(-coil // scan) * scan
        bank = ValveBank(c, rng)
        for k in np.flatnonzero(ok).tolist():
            m = int(plans.port_mask[k])
            bank.switch(int(on_scan[k]), [ValveEvent(0, m, 0, m)])
            bank.switch(int(off_scan[k]), [ValveEvent(0, 0, m, 0)])
        lane0, y0 = np.zeros(n, dtype=np.int64), np.zeros(n)
        free = plant.fly(c, t_edge, v_leave, lane0, a, b, h, y0, mass, _no_blows(), rng)
        fl = plant.fly(c, t_edge, v_leave, lane0, a, b, h, y0, mass, bank.blows(), rng)
        model = Model(c)
        x0_theory = model.x0(noisy[2])
        xq = model.xq(noisy[2], plans.mass_kg, plans.ports * port_force(c), plans.air_s)
        for k in range(n):
            if not ok[k] or not np.isfinite(fl.jet_x_m[k]) or not np.isfinite(free.axis_x_m[k]):
                continue  # the jet never reached it, or it never crossed the jet: no measurement
            air_on = bank.air_on.get((0, int(on_scan[k])), -1)
            rows.append({
                "n": len(rows) + 1, "speed_mps": v, "posture": POSTURES[posture[k]], "size_m": round(float(size[k]), 4),
                "a_m": round(float(a[k]), 4), "b_m": round(float(b[k]), 4), "h_m": round(float(h[k]), 4),
                "mass_kg": round(float(mass[k]), 4), "ports": int(plans.ports[k]), "blow_s": round(float(plans.blow_s[k]), 6),
                "air_s": round(float(plans.air_s[k]), 6), "air_on_s": round((air_on - t_edge[k]) / US, 6),
                "theory_x0_m": round(float(x0_theory[k]), 5), "theory_xq_m": round(float(xq[k]), 5),
                "actual_x0_m": round(float(free.axis_x_m[k]), 5),
                "actual_xq_m": round(float(fl.landing_m[k] - free.axis_x_m[k]), 5),
                "actual_x_m": round(float(fl.landing_m[k]), 5),
                "theory_x_m": round(float(x0_theory[k] + xq[k]), 5),
            })
    return rows


def write_csv(rows: list[dict], out: Path | IO[str]) -> None:
    """The trials as CSV into a path or an open text stream."""
    if isinstance(out, Path):
        with open(out, "w", newline="", encoding="utf-8") as fh:
            write_csv(rows, fh)
        return
    w = csv.DictWriter(out, fieldnames=COLUMNS)
    w.writeheader()
    w.writerows(rows)
