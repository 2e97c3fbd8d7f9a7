"""`--report DIR`: metrics.json, pieces.csv (one row per piece), config.json (the effective
configuration, for an independent audit) and the plots (matplotlib, Agg)."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hil.harness import Run
from hil.metrics import BINS, bin_of, hit_of, onset_floor_mm
from host.model import POSTURES
from host.planner import coil_offset_s, wrap_int32
from plc_logic.layout import FLAG

if TYPE_CHECKING:  # matplotlib is imported when plotting only
    from matplotlib.figure import Figure

COLUMNS = [
    # truth
    "id", "lane", "class", "size_m", "a_m", "b_m", "h_m", "posture", "mass_kg", "density", "y_m", "t_camera_s",
    # the cameras
    "nir_class", "det_a_m", "det_b_m", "det_h_m", "det_x_m", "nir_x_m", "det_encoder", "det_at_host_s",
    # the plan
    "plan_from", "plan_a_m", "plan_b_m", "plan_h_m", "plan_x_m", "plan_seq", "plan_error", "ports", "port_mask", "blow_s", "air_s", "fire_pulse", "predicted_x_m", "saturated", "dropped",
    # the PLC's fire log
    "fire_flags", "fire_outcome", "fire_on_pulse", "fire_off_pulse", "fire_duration_us", "on_scan_s", "off_scan_s",
    # the valves and the flight
    "valve_open_s", "valve_close_s", "onset_error_mm", "t_edge_s", "leave_speed_mps", "blows_reaching",
    "jet_dv_mps", "hit", "landing_m", "bin",
    # what became of it (README "HIL", "Faults")
    "fate",
]


def _outcome(flags: int) -> str:
    if flags < 0:
        return ""
    if flags == 0:
        return "fired"
    return "+".join(name for name, bit in FLAG.items() if flags & bit)


def _s(us: int) -> str:
    return "" if us < 0 else f"{us / 1e6:.6f}"


def _f(v: float, nd: int = 5) -> str:
    return "" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def write_pieces_csv(run: Run, path: Path) -> None:
    p, d, pl = run.pieces, run.det, run.plans
    hit, bins = hit_of(run), bin_of(run)
    enc = wrap_int32(d.encoder)
    t_cam = run.belt.time_at_travel(p.s_cam_m)
    offset = coil_offset_s(run.cfg)  # blow_s is the coil time; air_s the air time it was planned for
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for i in range(len(p)):
            planned = pl.seq[i] >= 0
            w.writerow([
                i, int(p.lane[i]), "gangue" if p.gangue[i] else "coal", _f(p.size_m[i]), _f(p.a_m[i]), _f(p.b_m[i]),
                _f(p.h_m[i]), POSTURES[int(p.posture[i])], _f(p.mass_kg[i], 7), _f(p.density[i], 1), _f(p.y_m[i]),
                _f(t_cam[i] / 1e6, 6),
                "gangue" if d.nir_gangue[i] else "coal", _f(d.a_m[i]), _f(d.b_m[i]), _f(d.h_m[i]), _f(d.x_m[i]),
                _f(d.nir_x_m[i]), int(enc[i]), _s(int(d.deliver_us[i])),
                pl.source.get(i, ""), *(_f(v) for v in pl.inputs[i]),
                int(pl.seq[i]) if planned else "", pl.error.get(i, ""),
                int(pl.ports[i]) if planned else "", int(pl.port_mask[i]) if planned else "",
                _f(pl.blow_s[i], 6) if planned else "", _f(pl.blow_s[i] - offset, 6) if planned else "",
                int(pl.fire_pulse[i]) if planned else "",
                _f(pl.predicted_x_m[i]) if planned else "", int(pl.saturated[i]) if planned else "", int(pl.dropped[i]),
                int(run.fire_flags[i]) if run.fire_flags[i] >= 0 else "", _outcome(int(run.fire_flags[i])),
                int(run.on_pulse[i]) if run.fire_flags[i] >= 0 else "", int(run.off_pulse[i]) if run.fire_flags[i] >= 0 else "",
                int(run.fire_duration_us[i]) if run.fire_flags[i] >= 0 else "",
                _s(int(run.on_scan_us[i])), _s(int(run.off_scan_us[i])),
                _s(int(run.air_on_us[i])), _s(int(run.air_off_us[i])), _f(run.onset_error_mm[i], 4),
                _s(int(run.t_edge_us[i])), _f(run.v_leave[i]), int(run.flight.blows[i]),
                _f(run.flight.jet_dv_mps[i], 6), int(hit[i]), _f(run.flight.landing_m[i], 4), BINS[int(bins[i])],
                run.fate[i],
            ])


def write_report(run: Run, metrics: dict, out: Path) -> list[Path]:
    """Everything into `out` (created); the files written."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "metrics.json", out / "pieces.csv", out / "config.json"]
    files[0].write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    files[2].write_text(run.cfg.to_json() + "\n", encoding="utf-8")  # what an independent audit needs
    write_pieces_csv(run, files[1])
    files += _plots(run, metrics, out)
    return files


def _plots(run: Run, metrics: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = run.cfg
    files = []
    # -- trajectories (paper Fig. 7, 13): blown gangue against the free fall ------------------------
    fig, ax = plt.subplots(figsize=(8, 5))
    for k, (i, (t, x, z)) in enumerate(sorted(run.flight.paths.items())):
        ax.plot(x, z, lw=1, color=f"C{k % 10}", label=f"piece {i} ({POSTURES[int(run.pieces.posture[i])]}, "
                                                       f"{run.pieces.mass_kg[i] * 1e3:.0f} g)")
    v = run.cfg.belt.speed_mps
    tt = np.linspace(0, np.sqrt(2 * cfg.geometry.fall_height_m / 9.80665), 100)
    ax.plot(v * tt, -9.80665 * tt ** 2 / 2, "k--", lw=1, label="free fall, no blow")
    b = cfg.bins
    ax.axvspan(b.gangue_min_m, min(b.gangue_max_m, ax.get_xlim()[1] + 0.5), color="0.9", zorder=0, label="gangue chute")
    ax.axvline(cfg.geometry.target_m, color="r", lw=0.8, ls=":", label="target x_r")
    ax.set_xlabel("distance from the discharge edge (m)")
    ax.set_ylabel("height from the belt top (m)")
    ax.set_title(f"trajectories at {v:.2f} m/s ({metrics['strategy']})")
    ax.legend(fontsize=7, loc="lower left")
    files.append(_save(fig, out / "trajectories.png"))
    # -- landing distance per class and bin ---------------------------------------------------------
    fig, ax = plt.subplots(figsize=(8, 4))
    x = run.flight.landing_m
    g = run.pieces.gangue
    hi = np.nanpercentile(x, 99.5) if np.isfinite(x).any() else 3.0
    edges = np.linspace(0.0, max(hi, b.gangue_min_m) * 1.05, 80)
    ax.hist(x[~g], bins=edges.tolist(), alpha=0.6, label=f"coal ({int((~g).sum())})")
    ax.hist(x[g], bins=edges.tolist(), alpha=0.6, label=f"gangue ({int(g.sum())})")
    ax.axvline(b.gangue_min_m, color="k", lw=1)
    ax.axvline(b.gangue_max_m, color="k", lw=1)
    ax.axvline(cfg.geometry.target_m, color="r", lw=0.8, ls=":", label="target")
    ax.set_xlabel("landing distance from the discharge edge (m)")
    ax.set_ylabel("pieces")
    ax.set_title("landing: coal bin | gangue chute | overshoot")
    ax.legend()
    files.append(_save(fig, out / "landing.png"))
    # -- blow-onset error against its floor -------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(7, 4))
    e = run.onset_error_mm[~np.isnan(run.onset_error_mm)]
    floor = onset_floor_mm(cfg)
    if len(e):
        ax.hist(e, bins=60, color="C2")
    for s in (-1, 1):
        ax.axvline(s * floor, color="r", ls="--", lw=1)
    ax.set_xlabel("blow onset − ideal moment, as belt travel (mm)")
    ax.set_ylabel("blows")
    o = metrics["blow_onset_error_mm"]
    ax.set_title(f"blow onset error: p99 {o['p99']} mm, floor ±{floor:.2f} mm (1.5 counts + v·scan/2 + v·jitter + ripple)")
    files.append(_save(fig, out / "onset_error.png"))
    # -- a timeline of the valves ------------------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(10, 3.5))
    bl = run.blows
    t0 = float(bl.on_us[0]) / 1e6 if len(bl.on_us) else 0.0
    window = 5.0
    sel = (bl.on_us / 1e6 >= t0) & (bl.on_us / 1e6 < t0 + window)
    for lane in range(cfg.belt.lanes):
        m = sel & (bl.lane == lane)
        spans = [(on / 1e6, (off - on) / 1e6) for on, off in zip(bl.on_us[m], bl.off_us[m])]
        ax.broken_barh(spans, (lane - 0.4, 0.8), color=f"C{lane}")
    ax.set_yticks(range(cfg.belt.lanes), [f"lane {k}" for k in range(cfg.belt.lanes)])
    ax.set_xlabel("time (s)")
    ax.set_title(f"valves: air on, {window:.0f} s from the first blow")
    files.append(_save(fig, out / "valves.png"))
    return files


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
