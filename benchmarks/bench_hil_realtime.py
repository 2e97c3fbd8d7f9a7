"""HIL harness: real-time factor of one simulated hour at 1.4 m/s, and the blow-onset error there
against its analytic floor.

Figures, each beside its baseline measured in this run:
- real-time factor of the fast mode (idle scans skipped) over `--hours` of the paper scenario;
  baseline: the same scenario scanning every 1 ms scan (`sim.every_scan`) over `--every-s`
  simulated seconds, and the fast mode over the same short span; target >= 200x real time.
- blow-onset error p50/p99/max (mm) over every blow of the hour; floor: belt speed x half a
  scan + one encoder count + belt speed x valve jitter; target p99 <= 1.5 mm.
- where the wall time goes: the event loop, the plant's flights.

    .venv/bin/python benchmarks/bench_hil_realtime.py [--hours 1] [--every-s 60] [--scenario paper]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from hil import plant  # noqa: E402
from hil.cli import resolve_scenario  # noqa: E402
from hil.harness import run  # noqa: E402
from hil.metrics import metrics, onset_floor_mm  # noqa: E402
from host.config import load_config  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours of the long run (default 1)")
    ap.add_argument("--every-s", type=float, default=60.0, help="simulated seconds of the every-scan baseline")
    ap.add_argument("--scenario", default="paper")
    args = ap.parse_args()
    path = resolve_scenario(args.scenario)

    # -- baseline: scanning every scan, and the fast mode over the same short span -------------------
    short = [f"sim.duration_s={args.every_s}"]
    every = run(load_config(path, short + ["sim.every_scan=true"]), progress=False)
    fast_short = run(load_config(path, short), progress=False)
    same = all((getattr(every, f) == getattr(fast_short, f)).all() for f in ("fire_flags", "air_on_us", "air_off_us"))

    # -- the long run -------------------------------------------------------------------------------------
    fly_wall = [0.0]
    real_fly = plant.fly

    def timed_fly(*a, **k):
        t = time.perf_counter()
        try:
            return real_fly(*a, **k)
        finally:
            fly_wall[0] += time.perf_counter() - t

    plant.fly = timed_fly
    import hil.harness as harness

    harness.plant.fly = timed_fly
    cfg = load_config(path, [f"sim.duration_s={args.hours * 3600}"])
    long = run(cfg, args.scenario, progress=None)
    plant.fly = harness.plant.fly = real_fly
    m = metrics(long)

    def rtf(r) -> float:
        return r.sim_us / 1e6 / r.wall_s

    o = m["blow_onset_error_mm"]
    floor = onset_floor_mm(cfg)
    print(f"scenario {args.scenario}: {cfg.belt.speed_mps} m/s, {cfg.belt.lanes} lanes, "
          f"{cfg.feeder.rate_per_lane_hz} pieces/s/lane, scan {cfg.plc.scan_s * 1e3:g} ms")
    print()
    print(f"{'run':<40} {'sim s':>8} {'wall s':>8} {'x real time':>12} {'FB scans':>10}")
    print(f"{'every scan (baseline), ' + str(args.every_s) + ' s':<40} {every.sim_us / 1e6:>8.0f} {every.wall_s:>8.2f} "
          f"{rtf(every):>12.0f} {every.scans:>10}")
    print(f"{'fast mode, same ' + str(args.every_s) + ' s':<40} {fast_short.sim_us / 1e6:>8.0f} {fast_short.wall_s:>8.2f} "
          f"{rtf(fast_short):>12.0f} {fast_short.scans:>10}")
    print(f"{'fast mode, ' + f'{args.hours:g} h':<40} {long.sim_us / 1e6:>8.0f} {long.wall_s:>8.2f} "
          f"{rtf(long):>12.0f} {long.scans:>10}")
    print(f"  fast vs every-scan over the same span: {fast_short.scans / max(every.scans, 1):.3f} of the scans, "
          f"{rtf(fast_short) / rtf(every):.1f}x faster, same fire log and valve times: {same}")
    print(f"  target >= 200x real time: {'met' if rtf(long) >= 200 else 'NOT met'}; "
          f"wall in the plant's flights {fly_wall[0]:.2f} s, the rest (event loop, planner, FB) "
          f"{long.wall_s - fly_wall[0]:.2f} s")
    print(f"  pieces {m['pieces']}, gangue {m['gangue']}, blows {m['plans_executed']}, "
          f"performance {m['sorting_performance']}, accuracy {m['sorting_accuracy']}, late {m['late_plans']}")
    print()
    print(f"{'blow-onset error (mm)':<40} {'p50':>8} {'p99':>8} {'max':>8}")
    print(f"{'measured over the ' + f'{args.hours:g} h':<40} {o['p50']:>8.3f} {o['p99']:>8.3f} {o['max']:>8.3f}")
    print(f"{'analytic floor v·scan/2 + 1 count + v·jitter':<40} {'':>8} {floor:>8.3f}")
    print(f"  signed bias {m['blow_onset_bias_mm']:+.3f} mm; target p99 <= 1.5 mm: "
          f"{'met' if o['p99'] <= 1.5 else 'NOT met'}")


if __name__ == "__main__":
    main()
