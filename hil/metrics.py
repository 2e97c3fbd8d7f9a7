"""The run's figures, as the paper defines them (Table 5) and as a rig engineer reads them.

- sorting_performance = gangue hit by the jet / all gangue; a piece is hit when the jets changed
  its speed by at least `bins.hit_min_dv_mps`;
- sorting_accuracy = gangue hit and landed in [bins.gangue_min_m, bins.gangue_max_m] / gangue hit;
- coal_ejected: coal that landed in the gangue window; late_plans: entries the PLC skipped as late
  plus plans the host had to drop (full ring); missed_plans: every plan that never blew (late,
  dropped, skipped by the watchdog, rejected);
- blow_onset_error_mm: |belt travel between the moment the air reached the nozzle and the moment
  the plan meant it to| (p50, p99, max), and its bound `onset_floor_mm` when the planner's
  latencies are the valves' (README "Metrics");
- air_time_error_ms: measured air-on time − the planned air time t_q, over every fired blow
  (mean, p99 of |·|);
- air_nl: air drawn by the valves (normal litres; `hil.valves`: choked flow, discharge
  coefficient 0.8, the drooped pressure, from air on to air off).
- fates: how many pieces had each fate (`hil.fates.FATES`), fired_twice: plans that blew twice (0).
"""
from __future__ import annotations

import numpy as np

from hil.fates import counts as fate_counts
from hil.harness import Run
from hil.valves import DISCHARGE_COEFFICIENT
from foundation.config import Config
from host.planner import coil_offset_s
from plc_logic.layout import FLAG

BINS = ("coal", "gangue", "overshoot")
# the paper's Table 5 at 1.4 m/s, 450 gangue: (sorting performance, sorting accuracy)
PAPER_TABLE5 = {"nir-fixed": (0.8467, 0.8058), "depth-fixed": (0.9356, 0.8646), "flexible": (0.9578, 0.9466)}


def bin_of(run: Run) -> np.ndarray:
    """0 coal bin (short of the window), 1 gangue window, 2 beyond it."""
    b = run.cfg.bins
    x = run.flight.landing_m
    return np.where(x < b.gangue_min_m, 0, np.where(x <= b.gangue_max_m, 1, 2))


def hit_of(run: Run) -> np.ndarray:
    return run.flight.jet_dv_mps >= run.cfg.bins.hit_min_dv_mps


def onset_floor_mm(cfg: Config) -> float:
    """The most the blow onset can be off when the planner's latencies are the valves' (mm):
    1.5 encoder counts (the camera's count is floored, the pulse's lead rounded), v·scan/2 (the
    PLC opens at the first scan at or past the pulse; half a scan is compensated), v·jitter (the
    valve), and the belt's ripple over the scan and the opening latency, v·A·(scan + open + jitter)."""
    v = cfg.belt.speed_mps * cfg.plant.belt_speed_factor
    scan, va = cfg.plc.scan_s, cfg.valves
    return (1.5 / cfg.encoder.pulses_per_m + v * scan / 2 + v * va.jitter_s
            + v * cfg.plant.belt_ripple * (scan + va.open_latency_s + va.jitter_s)) * 1e3


def air_time_error_ms(run: Run) -> np.ndarray:
    """Per fired blow of its own: measured air-on time − planned air time (ms)."""
    own = (run.air_on_us >= 0) & (run.air_off_us >= 0) & (run.plans.seq >= 0)
    planned = run.plans.blow_s[own] - coil_offset_s(run.cfg)
    return ((run.air_off_us[own] - run.air_on_us[own]) / 1e6 - planned) * 1e3


def _stats(v: np.ndarray) -> dict:
    if not len(v):
        return {"p50": None, "p99": None, "max": None}
    a = np.abs(v)
    return {"p50": round(float(np.percentile(a, 50)), 4), "p99": round(float(np.percentile(a, 99)), 4),
            "max": round(float(a.max()), 4)}


def metrics(run: Run) -> dict:
    cfg = run.cfg
    g = run.pieces.gangue
    hit = hit_of(run)
    in_window = bin_of(run) == 1
    gangue, coal = int(g.sum()), int((~g).sum())
    gangue_hit = int((g & hit).sum())
    gangue_sorted = int((g & hit & in_window).sum())
    onset = run.onset_error_mm[~np.isnan(run.onset_error_mm)]
    air_err = air_time_error_ms(run)
    c = run.counters
    planned = run.plans.seq >= 0
    return {
        "scenario": run.scenario,
        "strategy": cfg.host.strategy,
        "belt_speed_mps": cfg.belt.speed_mps,
        "sim_seconds": round(run.sim_us / 1e6, 3),
        "wall_seconds": round(run.wall_s, 3),
        "real_time_factor": round(run.sim_us / 1e6 / max(run.wall_s, 1e-9), 1),
        "pieces": len(g),
        "gangue": gangue,
        "gangue_hit": gangue_hit,
        "gangue_sorted": gangue_sorted,
        "sorting_performance": round(gangue_hit / gangue, 4) if gangue else None,
        "sorting_accuracy": round(gangue_sorted / gangue_hit, 4) if gangue_hit else None,
        "coal": coal,
        "coal_ejected": int((~g & in_window).sum()),
        "coal_ejected_fraction": round(float((~g & in_window).sum()) / coal, 4) if coal else None,
        "late_plans": int(c["late"] + c["dropped"]),
        "plans": int(planned.sum()),
        "plans_executed": int(c["executed"]),
        "missed_plans": int((planned & ((run.fire_flags < 0) | ((run.fire_flags & FLAG["not_fired"]) != 0))).sum()
                            + c["dropped"]),
        "gangue_not_planned": int((g & ~planned).sum()),
        "blow_onset_error_mm": _stats(onset),
        "blow_onset_floor_mm": round(onset_floor_mm(cfg), 4),
        "blow_onset_bias_mm": round(float(np.mean(onset)), 4) if len(onset) else None,
        "air_time_error_ms": {"mean": round(float(np.mean(air_err)), 4) if len(air_err) else None,
                              "p99": _stats(air_err)["p99"]},
        "air_nl": round(run.air_nl, 2),
        "air_discharge_coefficient": DISCHARGE_COEFFICIENT,
        "plc_scans": run.scans,
        "plc_scans_every": int(run.sim_us // max(1, round(cfg.plc.scan_s * 1e6))),
        "watchdog_trips": int(c["watchdog_trips"]),
        "clamped": int(c["clamped"]),
        "rejected": int(c["rejected"]),
        "network_requests": int(c["requests"]),
        "network_lost": int(c["lost_segments"]),
        "fates": fate_counts(run.fate),  # README "HIL", "Faults": one per piece
        "fired_twice": run.fired_twice,
    }


SUMMARY_ROWS = [
    ("strategy", "strategy", "{}"),
    ("belt speed (m/s)", "belt_speed_mps", "{:.2f}"),
    ("simulated / wall (s)", None, None),
    ("gangue / hit / sorted", None, None),
    ("sorting performance", "sorting_performance", "{:.4f}"),
    ("sorting accuracy", "sorting_accuracy", "{:.4f}"),
    ("coal / ejected", None, None),
    ("late plans / missed plans", None, None),
    ("blow onset error p50/p99/max (mm)", None, None),
    ("air-on time − plan, mean / p99 (ms)", None, None),
    ("air used (NL)", "air_nl", "{:.1f}"),
    ("PLC scans run / on the grid", None, None),
]


def summary(m: dict) -> str:
    """A readable table of one run's metrics."""
    def fmt(v: float | None, f: str) -> str:
        return "-" if v is None else f.format(v)

    o = m["blow_onset_error_mm"]
    special = {
        "simulated / wall (s)": f"{m['sim_seconds']:.1f} / {m['wall_seconds']:.2f}  ({m['real_time_factor']:.0f}x real time)",
        "gangue / hit / sorted": f"{m['gangue']} / {m['gangue_hit']} / {m['gangue_sorted']}",
        "coal / ejected": f"{m['coal']} / {m['coal_ejected']}",
        "late plans / missed plans": f"{m['late_plans']} / {m['missed_plans']}",
        "blow onset error p50/p99/max (mm)": f"{fmt(o['p50'], '{:.2f}')} / {fmt(o['p99'], '{:.2f}')} / "
                                             f"{fmt(o['max'], '{:.2f}')}  (floor {m['blow_onset_floor_mm']:.2f})",
        "PLC scans run / on the grid": f"{m['plc_scans']} / {m['plc_scans_every']}",
        "air-on time − plan, mean / p99 (ms)": f"{fmt(m['air_time_error_ms']['mean'], '{:+.3f}')} / "
                                               f"{fmt(m['air_time_error_ms']['p99'], '{:.3f}')}",
    }
    rows = [("scenario", m["scenario"] or "-")]
    for label, key, f in SUMMARY_ROWS:
        rows.append((label, special[label] if key is None else fmt(m[key], f or "{}")))
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
