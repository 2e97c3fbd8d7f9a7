"""The FMU plant (plant.model = fmu) against the native plant, on the flights of one paper run.

Figures, each beside its baseline measured in this run:
- building the bundled PieceFlight FMU from its sources into an empty cache (cmake + C compiler),
  and loading it from the cache;
- one fmpy FMU2Slave.doStep (a 2 ms communication step, 0.2 ms internal steps) and, for scale,
  one `hil.plant.jet_force` call;
- the flights of a paper run: native (numpy, all pieces at once; baseline) vs through the FMU,
  median of `--repeat`, interleaved; doStep calls; the largest landing difference (mm).

    .venv/bin/python -m benchmarks.bench_hil_fmu [--duration-s 200] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hil import fmu_load, harness, plant
from foundation.config import load_config

PAPER = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "paper.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=200.0, help="simulated feed of the paper run (default 200)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as cache:
        os.environ["FLEXSORT_CACHE_DIR"] = cache
        cfg = load_config(PAPER, [f"sim.duration_s={args.duration_s}", "vision.depth_frames=false"])
        fcfg = cfg.with_values({"plant.model": "fmu"})
        t = time.perf_counter()
        fmu = fmu_load.load(fcfg)
        cold = time.perf_counter() - t
        fmu_load._loaded.clear()
        t = time.perf_counter()
        fmu = fmu_load.load(fcfg)
        warm = time.perf_counter() - t
        print(f"build, empty cache: {cold:.2f} s    load from cache (baseline): {warm * 1e3:.1f} ms")

        # -- one doStep --------------------------------------------------------------------------------
        s, vr = fmu.slave, fmu.vr
        s.setReal([vr["mass"], vr["z0"], vr["vx0"], vr["max_step"]], [0.5, 0.05, 1.4, cfg.plant.dt_s])
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        n, dt, tau = 100_000, 10 * cfg.plant.dt_s, 0.0
        t = time.perf_counter()
        for _ in range(n):
            s.doStep(tau, dt)
            tau += dt
        step_us = (time.perf_counter() - t) / n * 1e6
        s.reset()

        # -- the flights of one run ---------------------------------------------------------------------
        r = harness.run(cfg, "paper", progress=False)
        p = r.pieces
        fa = (r.t_edge_us, r.v_leave, p.lane, p.a_m, p.b_m, p.h_m, p.y_m, p.mass_kg, r.blows)

        def fly(c):
            rng = harness._streams(c.sim.seed)["plant"]
            rng.standard_normal(len(p))
            t0 = time.perf_counter()
            f = plant.fly(c, *fa, rng)
            return f, time.perf_counter() - t0

        jt = plant.jets(cfg, plant.Array(cfg), r.t_edge_us, p.lane, p.a_m, p.b_m, p.h_m, p.y_m, r.blows,
                        np.random.default_rng(0))
        act = np.arange(min(64, len(jt.blown)))
        t = time.perf_counter()
        for _ in range(2000):
            plant.jet_force(jt, act, np.zeros(len(act)), np.zeros(len(act)), 0.1, cfg.plant.dt_s)
        jf_us = (time.perf_counter() - t) / 2000 * 1e6
        print(f"FMU2Slave.doStep: {step_us:.2f} µs    jet_force on {len(act)} pieces: {jf_us:.0f} µs")

        calls = 0
        real = s.fmi2DoStep

        def counting(*a):
            nonlocal calls
            calls += 1
            return real(*a)

        s.fmi2DoStep = counting
        fmu_fl, _ = fly(fcfg)
        s.fmi2DoStep = real
        native_t, fmu_t = [], []
        for _ in range(args.repeat):
            native_fl, tn = fly(cfg)
            _, tf = fly(fcfg)
            native_t.append(tn)
            fmu_t.append(tf)
        d = np.abs(fmu_fl.landing_m - native_fl.landing_m) * 1e3
        mn, mf = statistics.median(native_t), statistics.median(fmu_t)
        print(f"flights of {len(p)} pieces ({int((native_fl.blows > 0).sum())} reached by a blow), "
              f"{r.sim_us / 1e6:.0f} simulated s:")
        print(f"  native (baseline): {mn:.3f} s    FMU: {mf:.3f} s  ({mf / mn:.1f}x)    "
              f"{calls} doSteps, {mf / calls * 1e6:.2f} µs per piece-step all in")
        print(f"  landing native vs FMU: max {d.max():.3f} mm, p99 {np.percentile(d, 99):.3f} mm")


if __name__ == "__main__":
    main()
