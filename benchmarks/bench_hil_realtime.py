"""HIL harness: real-time factor of one simulated hour at 1.4 m/s, and the blow-onset error there
against its analytic floor.

Figures, each beside its baseline measured in this run:
- real-time factor of the fast mode (idle scans skipped) over `--hours` of the paper scenario,
  with the cameras emulated directly (`vision.depth_frames=false`) and through the real fusion
  path (depth frames rendered and segmented, NIR lines fused); baseline: the same scenario
  scanning every 1 ms scan (`sim.every_scan`) over `--every-s` simulated seconds, and the fast mode
  over the same short span; target >= 200x real time.
- blow-onset error p50/p99/max (mm) over every blow of the hour; floor: belt speed x half a
  scan + one encoder count + belt speed x valve jitter; target p99 <= 1.5 mm.
- where the wall time goes: the event loop, the plant's flights; in the fusion-path hour, the
  depth frames' rendering, their segmentation, the fuser's matching and decisions, the NIR lines
  (CPU time per part and per frame; the budget is about 1 ms a frame for render + fuse).

    .venv/bin/python benchmarks/bench_hil_realtime.py [--hours 1] [--every-s 60] [--scenario paper]
"""
from __future__ import annotations

import argparse
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from hil import plant  # noqa: E402
from hil.cli import resolve_scenario  # noqa: E402
from hil.harness import run  # noqa: E402
from hil.metrics import metrics, onset_floor_mm  # noqa: E402
from foundation.config import load_config  # noqa: E402


@contextmanager
def cpu_parts(parts: dict[str, list[float]]):
    """Collect the CPU time of each call of the fusion path's parts (render, fuse = a frame into
    the fuser, segment = the segmenter's share of it, match, nir = a NIR line into the fuser)."""
    from hil import scene_render as render
    from host.fusion import fuser
    from host.fusion.segment import DepthSegmenter

    targets = [(render.DepthRenderer, "render", "render"), (fuser.Fuser, "feed_frame", "fuse"),
               (DepthSegmenter, "feed", "segment"), (fuser, "match", "match"), (fuser.Fuser, "feed_nir", "nir")]
    saved = []
    for owner, name, key in targets:
        real = getattr(owner, name)
        times = parts.setdefault(key, [])

        def timed(*a, _real=real, _times=times, **k):
            t = time.process_time()
            try:
                return _real(*a, **k)
            finally:
                _times.append(time.process_time() - t)

        saved.append((owner, name, real))
        setattr(owner, name, timed)
    try:
        yield parts
    finally:
        for owner, name, real in saved:
            setattr(owner, name, real)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours of the long run (default 1)")
    ap.add_argument("--every-s", type=float, default=60.0, help="simulated seconds of the every-scan baseline")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--no-fusion-hour", action="store_true", help="skip the long run through the fusion path")
    args = ap.parse_args()
    path = resolve_scenario(args.scenario)

    # -- baseline: scanning every scan, and the fast mode over the same short span -------------------
    direct = ["vision.depth_frames=false"]
    short = [f"sim.duration_s={args.every_s}", *direct]
    every = run(load_config(path, short + ["sim.every_scan=true"]), progress=False)
    fast_short = run(load_config(path, short), progress=False)
    same = all((getattr(every, f) == getattr(fast_short, f)).all() for f in ("fire_flags", "air_on_us", "air_off_us"))

    # -- the long runs ------------------------------------------------------------------------------------
    import hil.harness as harness

    real_fly = plant.fly
    fly_wall = [0.0]

    def timed_fly(*a, **k):
        t = time.perf_counter()
        try:
            return real_fly(*a, **k)
        finally:
            fly_wall[0] += time.perf_counter() - t

    harness.plant.fly = timed_fly
    hours = [f"sim.duration_s={args.hours * 3600}"]
    cfg = load_config(path, hours + direct)
    long = run(cfg, args.scenario, progress=None)
    fly_direct = fly_wall[0]
    fused = None
    parts: dict[str, list[float]] = {}
    if not args.no_fusion_hour:
        with cpu_parts(parts):
            fused = run(load_config(path, hours), args.scenario, progress=None)
    harness.plant.fly = real_fly
    m = metrics(long)

    def rtf(r) -> float:
        return r.sim_us / 1e6 / r.wall_s

    o = m["blow_onset_error_mm"]
    floor = onset_floor_mm(cfg)
    print(f"scenario {args.scenario}: {cfg.belt.speed_mps} m/s, {cfg.belt.lanes} lanes, "
          f"{cfg.feeder.rate_per_lane_hz} pieces/s/lane, scan {cfg.plc.scan_s * 1e3:g} ms")
    print()
    print(f"{'run':<46} {'sim s':>8} {'wall s':>8} {'x real time':>12} {'FB scans':>10}")
    rows = [(f"every scan (baseline), {args.every_s:g} s, direct cameras", every),
            (f"fast mode, same {args.every_s:g} s, direct cameras", fast_short),
            (f"fast mode, {args.hours:g} h, direct cameras", long)]
    if fused is not None:
        rows.append((f"fast mode, {args.hours:g} h, fusion path", fused))
    for label, r in rows:
        print(f"{label:<46} {r.sim_us / 1e6:>8.0f} {r.wall_s:>8.2f} {rtf(r):>12.0f} {r.scans:>10}")
    print(f"  fast vs every-scan over the same span: {fast_short.scans / max(every.scans, 1):.3f} of the scans, "
          f"{rtf(fast_short) / rtf(every):.1f}x faster, same fire log and valve times: {same}")
    print(f"  target >= 200x real time, direct cameras: {'met' if rtf(long) >= 200 else 'NOT met'}"
          + ("" if fused is None else f"; fusion path: {'met' if rtf(fused) >= 200 else 'NOT met'}"))
    print(f"  direct-camera hour: wall in the plant's flights {fly_direct:.2f} s, the rest (event loop, planner, "
          f"FB) {long.wall_s - fly_direct:.2f} s")
    if fused is not None:
        fm = metrics(fused)
        print(f"  fusion-path hour: {fused.counters['fusion']['frames']} depth frames, "
              f"{fused.counters['fusion']['nir']} NIR lines; extra wall {fused.wall_s - long.wall_s:.2f} s; "
              f"performance {fm['sorting_performance']}, accuracy {fm['sorting_accuracy']}")
        n_frames = max(len(parts["render"]), 1)
        cpu = {k: sum(v) for k, v in parts.items()}
        decide = cpu["fuse"] - cpu["segment"]
        print(f"  fusion-path hour, CPU: render {cpu['render']:.2f} s, segmentation {cpu['segment']:.2f} s, "
              f"decisions after a frame {decide:.2f} s, NIR lines in {cpu['nir']:.2f} s (matching, in the "
              f"last two: {cpu['match']:.2f} s); per frame: render + fuse "
              f"{(cpu['render'] + cpu['fuse']) / n_frames * 1e3:.2f} ms (budget ~1 ms), "
              f"median {np.median(np.add(parts['render'], parts['fuse'])) * 1e3:.2f} ms")
    print(f"  direct-camera hour: pieces {m['pieces']}, gangue {m['gangue']}, blows {m['plans_executed']}, "
          f"performance {m['sorting_performance']}, accuracy {m['sorting_accuracy']}, late {m['late_plans']}")
    print()
    print(f"{'blow-onset error (mm)':<46} {'p50':>8} {'p99':>8} {'max':>8}")
    print(f"{'measured over the ' + f'{args.hours:g} h':<46} {o['p50']:>8.3f} {o['p99']:>8.3f} {o['max']:>8.3f}")
    print(f"{'analytic floor v·scan/2 + 1 count + v·jitter':<46} {'':>8} {floor:>8.3f}")
    print(f"  signed bias {m['blow_onset_bias_mm']:+.3f} mm; target p99 <= 1.5 mm: "
          f"{'met' if o['p99'] <= 1.5 else 'NOT met'}")


if __name__ == "__main__":
    main()
