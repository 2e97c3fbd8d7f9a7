"""HIL timing: the event-skipping PLC scans exactly like a PLC scanning every scan, the encoder
and scan grid are exact, late plans are skipped (never fired late), the watchdog closes the
valves, and the blow-onset error sits at its analytic floor."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hil.belt import Belt, ScanGrid
from hil.harness import run
from hil.metrics import metrics, onset_floor_mm
from foundation.config import REPO_CONFIG, load_config

PAPER = REPO_CONFIG / "scenarios" / "paper.toml"


def cfg(*sets: str):
    return load_config(PAPER, ["sim.duration_s=12", *sets])


FIELDS = ("fire_flags", "on_pulse", "off_pulse", "fire_duration_us", "on_scan_us", "off_scan_us",
          "air_on_us", "air_off_us")


@pytest.mark.parametrize("sets", [
    # ripple, a wrap of the encoder inside the run, an uneven scan phase
    ("plant.belt_ripple=0.03", "sim.encoder_start=2147400000", "sim.scan_phase_s=0.00037"),
    # late plans, lost segments, a host that hangs (watchdog), a burst that fills the pending table
    ("vision.latency_s=1.0", "vision.latency_jitter_s=0.12", "network.loss=0.05", "host.stall_at_s=5",
     "host.stall_s=1.1", "plc.pending_capacity=2", "feeder.rate_per_lane_hz=5"),
])
def test_fast_mode_equals_scanning_every_scan(sets):
    fast = run(cfg(*sets), progress=False)
    every = run(cfg(*sets, "sim.every_scan=true"), progress=False)
    assert every.scans >= fast.sim_us // 1000  # the reference really scanned every 1 ms
    assert fast.scans * 5 < every.scans  # and the fast mode skipped the idle scans
    assert fast.counters["executed"] > 10
    for name in FIELDS:
        assert np.array_equal(getattr(fast, name), getattr(every, name)), name
    # `overflow` counts scans (in which an entry waited for a pending slot), so it depends on how
    # many scans ran; everything that happened to an entry is the same
    same = lambda c: {k: v for k, v in c.items() if k != "overflow"}  # noqa: E731
    assert same(fast.counters) == same(every.counters)
    assert (fast.counters["overflow"] > 0) == (every.counters["overflow"] > 0)
    assert np.array_equal(fast.flight.landing_m, every.flight.landing_m, equal_nan=True)


def test_the_hard_case_really_has_late_watchdog_and_overflow():
    r = run(cfg("vision.latency_s=1.0", "vision.latency_jitter_s=0.12", "network.loss=0.05", "host.stall_at_s=5",
                "host.stall_s=1.1", "plc.pending_capacity=2", "feeder.rate_per_lane_hz=5"), progress=False)
    c = r.counters
    assert c["late"] > 0 and c["watchdog_trips"] >= 1 and c["overflow"] > 0 and c["lost_segments"] > 0


def test_late_plans_are_skipped_never_fired_late():
    # the cameras take longer than the belt needs from the view line to the nozzle for some pieces
    r = run(cfg("vision.latency_s=1.25", "vision.latency_jitter_s=0.08"), progress=False)
    m = metrics(r)
    late = (r.fire_flags >= 0) & ((r.fire_flags & 1) != 0)
    assert late.sum() > 0 and m["late_plans"] == r.counters["late"] == late.sum()
    assert np.all(r.air_on_us[late] < 0)  # no air for a late entry
    fired = r.air_on_us >= 0
    tol_mm = r.cfg.plc.late_tolerance_s * r.cfg.belt.speed_mps * 1e3 + 2.0
    assert np.all(r.onset_error_mm[fired] < tol_mm)  # what did fire, fired on time


def test_watchdog_closes_the_valves_while_the_host_hangs():
    r = run(cfg("host.stall_at_s=4", "host.stall_s=1.5", "feeder.rate_per_lane_hz=4"), progress=False)
    assert r.counters["watchdog_trips"] == 1
    wd = 0.5e6
    # no air from (last heartbeat + watchdog + a scan) until the host is back
    quiet_from, quiet_to = 4e6 + wd + 2e3, 5.5e6
    on = r.blows.on_us
    assert not np.any((on > quiet_from) & (on < quiet_to))
    skipped = (r.fire_flags >= 0) & ((r.fire_flags & 4) != 0)  # flag watchdog
    assert skipped.sum() >= 1


def test_blow_onset_error_sits_at_its_floor_and_the_half_scan_compensation_centres_it():
    centred = metrics(run(cfg("sim.duration_s=25"), progress=False))
    # the planner adds half a scan to nozzles.open_latency_s: 3.5 ms here cancels it
    plain = metrics(run(cfg("sim.duration_s=25", "nozzles.open_latency_s=0.0035"), progress=False))
    c = load_config(PAPER)
    floor = onset_floor_mm(c)
    # 1.5 counts + v·scan/2 + v·jitter + v·ripple·(scan + open latency + jitter)
    assert floor == pytest.approx((1.5e-4 + 1.4 * 0.0005 + 1.4 * 1e-4 + 1.4 * 0.005 * (0.001 + 0.004 + 1e-4)) * 1e3)
    assert centred["blow_onset_error_mm"]["max"] <= floor
    assert abs(centred["blow_onset_bias_mm"]) < 0.15
    # without the half scan in the planner's latency the FB's scan delay shows as a bias of v·scan/2
    assert plain["blow_onset_bias_mm"] == pytest.approx(0.7, abs=0.15)
    assert plain["blow_onset_error_mm"]["p99"] > floor


@settings(max_examples=60, deadline=None)
@given(n=st.integers(-2 ** 31, 2 ** 31 - 1 - 30000), ripple=st.sampled_from([0.0, 0.02, 0.2]),
       phase=st.integers(0, 999), not_before=st.integers(0, 4000))
def test_first_scan_at_count_matches_stepping_the_grid(n, ripple, phase, not_before):
    c = load_config(PAPER, [f"plant.belt_ripple={ripple}", "sim.encoder_start=-2147483648",
                            f"sim.scan_phase_s={phase * 1e-6}"])
    belt, grid = Belt(c), ScanGrid(c)
    target = belt.count(not_before) + (n % 30000)
    got = grid.first_at_count(belt, target, not_before)
    t = grid.at_or_after(not_before)
    while belt.count(t) < target:
        t += grid.scan_us
    assert got == t
    assert (got - grid.phase_us) % grid.scan_us == 0


def test_belt_inverse_and_integer_count():
    belt = Belt(load_config(PAPER, ["plant.belt_ripple=0.05", "sim.encoder_start=7"]))
    for t in (0, 1, 123457, 10 ** 9 + 3):
        n = belt.count(t)
        assert isinstance(n, int)
        tc = belt.time_at_count(n)
        assert tc <= t + 1e-6 and belt.count(math.ceil(tc)) >= n
    v = np.asarray(belt.speed_mps(np.arange(0, 2_000_000, 1000)))
    assert v.max() == pytest.approx(1.4 * 1.05, rel=1e-3) and v.min() == pytest.approx(1.4 * 0.95, rel=1e-3)
