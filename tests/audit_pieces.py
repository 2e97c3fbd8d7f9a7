"""An independent audit of a `flexsort hil run --report DIR` directory, from its files only
(pieces.csv, metrics.json, config.json) and README's statement of the plant: nothing of hil/ or
host/ is imported. Usage: python tests/audit_pieces.py DIR  (exit 1 when a check fails).

- bookkeeping: every count and ratio of metrics.json recomputed from the rows, exactly; each row's
  hit and bin from its own Δv and landing;
- free flight: every piece no blow reached, flown again with its own RK4 integrator (gravity and
  drag ½·ρ·C_d·(π/4)·b·(a+h)/2·|v|·v) from its leaving speed to the landing level: within 2 mm;
- impulse: mass·Δv of every pushed piece at most what the blows of its lane that could reach it
  deliver at all: ports · P·M_q · jet_efficiency over the ramped air-on time (P drooped by the
  blow's ports; rise from air on, fall ending at air off);
- timing: each fired blow's air on/off = its scan + the valve's latency ± jitter, the PLC's coil
  time on the scan grid, the onset error within metrics' floor, the air-on time on plan on average.
"""
from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

G = 9.80665
US = 1e-6


def _num(row: dict, key: str) -> float:
    return float(row[key]) if row[key] != "" else math.nan


def load(report: Path) -> tuple[list[dict], dict, dict]:
    with open(report / "pieces.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return rows, json.loads((report / "metrics.json").read_text()), json.loads((report / "config.json").read_text())


# -- bookkeeping ---------------------------------------------------------------------------------
def bookkeeping(rows: list[dict], m: dict, cfg: dict) -> list[str]:
    bins = cfg["bins"]
    bad = []
    gangue = [r for r in rows if r["class"] == "gangue"]
    coal = [r for r in rows if r["class"] == "coal"]

    def window(r: dict) -> bool:
        return bins["gangue_min_m"] <= float(r["landing_m"]) <= bins["gangue_max_m"]

    for r in rows:
        hit = float(r["jet_dv_mps"]) >= bins["hit_min_dv_mps"]
        x = float(r["landing_m"])
        want_bin = "coal" if x < bins["gangue_min_m"] else ("gangue" if x <= bins["gangue_max_m"] else "overshoot")
        if int(r["hit"]) != hit or r["bin"] != want_bin:
            bad.append(f"piece {r['id']}: hit {r['hit']} / bin {r['bin']} disagree with its Δv and landing")
    hit = [r for r in gangue if float(r["jet_dv_mps"]) >= bins["hit_min_dv_mps"]]
    sorted_ = [r for r in hit if window(r)]
    planned = [r for r in rows if r["plan_seq"] != ""]
    want = {"pieces": len(rows), "gangue": len(gangue), "coal": len(coal), "gangue_hit": len(hit),
            "gangue_sorted": len(sorted_), "coal_ejected": sum(window(r) for r in coal), "plans": len(planned),
            "sorting_performance": round(len(hit) / len(gangue), 4) if gangue else None,
            "sorting_accuracy": round(len(sorted_) / len(hit), 4) if hit else None,
            "gangue_not_planned": sum(r["plan_seq"] == "" for r in gangue),
            "plans_executed": sum(r["fire_outcome"] in ("fired", "clamped") for r in rows)}
    for k, v in want.items():
        if m[k] != v:
            bad.append(f"metrics.json {k} = {m[k]}, the rows give {v}")
    return bad


# -- free flight ---------------------------------------------------------------------------------
def fly_free(v0: np.ndarray, a: np.ndarray, b: np.ndarray, h: np.ndarray, mass: np.ndarray, cfg: dict,
             dt: float = 2e-4) -> np.ndarray:
    """Landing distances of unblown pieces (RK4 over all at once; the landing found on the cubic
    Hermite of the step that crosses the level)."""
    p = cfg["plant"]
    k = 0.5 * p["air_density"] * p["drag_coefficient"] * (math.pi / 4) * b * (a + h) / 2 / mass
    z_land = h / 2 - cfg["geometry"]["fall_height_m"]

    def f(s: np.ndarray) -> np.ndarray:
        sp = np.hypot(s[2], s[3])
        return np.array([s[2], s[3], -k * sp * s[2], -k * sp * s[3] - G])

    def hermite(u: np.ndarray, s: np.ndarray, n: np.ndarray, i: int, j: int) -> np.ndarray:
        return ((2 * u**3 - 3 * u**2 + 1) * s[i] + (u**3 - 2 * u**2 + u) * dt * s[j]
                + (-2 * u**3 + 3 * u**2) * n[i] + (u**3 - u**2) * dt * n[j])

    s = np.array([np.zeros_like(h), h / 2, v0, np.zeros_like(h)])
    landing = np.full(len(h), np.nan)
    while np.isnan(landing).any():
        k1 = f(s)
        k2 = f(s + dt / 2 * k1)
        k3 = f(s + dt / 2 * k2)
        k4 = f(s + dt * k3)
        n = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        down = np.isnan(landing) & (n[1] <= z_land)
        if down.any():
            sd, nd, zl = s[:, down], n[:, down], z_land[down]
            lo, hi = np.zeros(len(zl)), np.ones(len(zl))
            for _ in range(50):
                u = (lo + hi) / 2
                above = hermite(u, sd, nd, 1, 3) > zl
                lo, hi = np.where(above, u, lo), np.where(above, hi, u)
            landing[down] = hermite((lo + hi) / 2, sd, nd, 0, 2)
        s = n
    return landing


def free_flight(rows: list[dict], cfg: dict, tol_m: float = 0.002) -> tuple[list[str], float]:
    free = [r for r in rows if int(r["blows_reaching"]) == 0]
    if not free:
        return [], 0.0
    col = {k: np.array([float(r[k]) for r in free]) for k in ("leave_speed_mps", "a_m", "b_m", "h_m", "mass_kg",
                                                              "landing_m")}
    x = fly_free(col["leave_speed_mps"], col["a_m"], col["b_m"], col["h_m"], col["mass_kg"], cfg)
    err = np.abs(x - col["landing_m"])
    bad = [f"piece {r['id']}: landed at {r['landing_m']} m, free flight gives {xi:.4f} m"
           for r, xi, e in zip(free, x, err) if e > tol_m]
    return bad, float(err.max())


# -- impulse -------------------------------------------------------------------------------------
def ramped_time(on: float, off: float, rise: float, fall: float, n: int = 4001) -> float:
    """∫ max(0, up − down) dt: up from 0 to 1 over `rise` from air on, down over `fall` ending at air off."""
    t = np.linspace(on, off, n)
    up = np.clip((t - on) / rise, 0, 1) if rise > 0 else np.ones_like(t)
    down = np.clip((t - (off - fall)) / fall, 0, 1) if fall > 0 else (t >= off).astype(float)
    y = np.maximum(up - down, 0.0)
    return float(np.sum((y[1:] + y[:-1]) / 2 * np.diff(t)))


def impulse(rows: list[dict], cfg: dict) -> tuple[list[str], float]:
    """Pieces above their bound; the largest mass·Δv / bound seen."""
    p, nz, va = cfg["plant"], cfg["nozzles"], cfg["valves"]
    supply = va["supply_pressure_pa"] if va["supply_pressure_pa"] is not None else nz["pressure_pa"]
    area = math.pi * nz["bore_m"] ** 2 / 4
    n_ports = nz["grid_rows"] * nz["grid_cols"]
    blows: dict[int, list[tuple[float, float, float]]] = {}
    for r in rows:
        if r["valve_open_s"] != "" and r["valve_close_s"] != "":
            on, off = float(r["valve_open_s"]), float(r["valve_close_s"])
            ports = bin(int(r["port_mask"])).count("1")
            pressure = supply * (1 - va["pressure_droop"] * ports / n_ports)
            j = ports * pressure * area * p["jet_efficiency"] * ramped_time(on, off, p["valve_rise_s"], p["valve_fall_s"])
            blows.setdefault(int(r["lane"]), []).append((on, off, j))
    flight_s = math.sqrt(2 * cfg["geometry"]["fall_height_m"] / G) + 0.2
    bad, worst = [], 0.0
    for r in rows:
        dv = float(r["jet_dv_mps"])
        if dv <= 0:
            continue
        t0 = float(r["t_edge_s"])
        near = [j for on, off, j in blows.get(int(r["lane"]), []) if off > t0 and on < t0 + flight_s]
        bound = (max(near) if int(r["blows_reaching"]) == 1 else sum(near)) if near else 0.0
        got = (dv - 5e-7) * (float(r["mass_kg"]) - 5e-8)  # both rounded in the CSV
        worst = max(worst, got / bound if bound else math.inf)
        if got > bound * (1 + 1e-6):
            bad.append(f"piece {r['id']}: impulse {got:.5f} N·s above the bound {bound:.5f} N·s of its lane's blows")
    return bad, worst


# -- timing --------------------------------------------------------------------------------------
def timing(rows: list[dict], m: dict, cfg: dict) -> tuple[list[str], dict]:
    va, scan = cfg["valves"], cfg["plc"]["scan_s"]
    matched = (cfg["nozzles"]["open_latency_s"] == va["open_latency_s"]
               and cfg["nozzles"]["close_latency_s"] == va["close_latency_s"])
    bad, air = [], []
    floor = m["blow_onset_floor_mm"]
    for r in rows:
        if r["valve_open_s"] == "" or r["on_scan_s"] == "":
            continue
        on_scan, off_scan = float(r["on_scan_s"]), float(r["off_scan_s"])
        opened, closed = float(r["valve_open_s"]), float(r["valve_close_s"])
        if not abs(opened - on_scan - va["open_latency_s"]) <= va["jitter_s"] + 1e-6:
            bad.append(f"piece {r['id']}: air on {opened - on_scan:.6f} s after its scan, not the valve's latency")
        if not abs(closed - off_scan - va["close_latency_s"]) <= va["jitter_s"] + 1e-6:
            bad.append(f"piece {r['id']}: air off {closed - off_scan:.6f} s after its scan, not the valve's latency")
        coil = round(float(r["blow_s"]) * 1e6)
        held = round((off_scan - on_scan) * 1e6)
        if int(r["fire_duration_us"]) != held or not coil <= held < coil + round(scan * 1e6) + 1:
            bad.append(f"piece {r['id']}: coil held {held} µs for a plan of {coil} µs at a {scan} s scan")
        if matched and abs(float(r["onset_error_mm"])) > floor + 1e-4:
            bad.append(f"piece {r['id']}: onset error {r['onset_error_mm']} mm beyond the floor {floor} mm")
        air.append((closed - opened - float(r["air_s"])) * 1e3)
    mean = float(np.mean(air)) if air else 0.0
    if matched and air and abs(mean) > 0.25:
        bad.append(f"air-on time − plan: {mean:+.3f} ms on average (beyond ±0.25 ms)")
    return bad, {"blows": len(air), "air_time_error_mean_ms": round(mean, 4)}


def audit(report: Path) -> dict:
    rows, m, cfg = load(report)
    book = bookkeeping(rows, m, cfg)
    free, worst_free = free_flight(rows, cfg)
    imp, worst_imp = impulse(rows, cfg)
    tim, tinfo = timing(rows, m, cfg)
    return {"bookkeeping": book, "free_flight": free, "impulse": imp, "timing": tim,
            "free_flight_worst_mm": round(worst_free * 1e3, 4), "impulse_worst_ratio": round(worst_imp, 4),
            "free_pieces": sum(int(r["blows_reaching"]) == 0 for r in rows), **tinfo}


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: audit_pieces.py REPORT_DIR", file=sys.stderr)
        return 2
    out = audit(Path(argv[0]))
    failures = sum(len(out[k]) for k in ("bookkeeping", "free_flight", "impulse", "timing"))
    for k in ("bookkeeping", "free_flight", "impulse", "timing"):
        print(f"{k}: {'ok' if not out[k] else f'{len(out[k])} failures'}")
        for line in out[k][:10]:
            print(f"  {line}")
    print(json.dumps({k: v for k, v in out.items() if not isinstance(v, list)}))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
