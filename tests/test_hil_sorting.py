"""HIL sorting: the strategies of Table 5 order as in the paper on a short seeded run, a run is
reproducible by its seed, and the plant is the truth, not the planner's model."""
from __future__ import annotations

import numpy as np
import pytest

from hil import feeder
from hil.harness import run
from hil.metrics import metrics
from foundation.config import REPO_CONFIG, load_config
from host.model import FLAT, OBLATE, VERTICAL, Model, port_force, posture

PAPER = REPO_CONFIG / "scenarios" / "paper.toml"
# a short, dense run: ~4·3·40·0.6 ≈ 290 gangue
SHORT = ["sim.duration_s=40", "feeder.rate_per_lane_hz=3", "feeder.gangue_fraction=0.6"]


@pytest.fixture(scope="module")
def three():
    return {s: metrics(run(load_config(PAPER, SHORT + [f"host.strategy={s}"]), progress=False))
            for s in ("nir-fixed", "depth-fixed", "flexible")}


def test_strategies_order_as_in_table5(three):
    n, d, f = three["nir-fixed"], three["depth-fixed"], three["flexible"]
    assert n["gangue"] == d["gangue"] == f["gangue"] > 250  # the very same feed
    assert n["sorting_performance"] < d["sorting_performance"] < f["sorting_performance"]
    assert n["sorting_accuracy"] < d["sorting_accuracy"] < f["sorting_accuracy"]
    assert f["sorting_performance"] >= 0.97 and f["sorting_accuracy"] >= 0.96
    assert f["coal_ejected"] <= 0.02 * f["coal"]
    assert f["late_plans"] == 0


def test_same_seed_same_run_other_seed_other_run():
    a = run(load_config(PAPER, ["sim.duration_s=15"]), progress=False)
    b = run(load_config(PAPER, ["sim.duration_s=15"]), progress=False)
    c = run(load_config(PAPER, ["sim.duration_s=15", "sim.seed=2"]), progress=False)
    ma, mb = metrics(a), metrics(b)
    for m in (ma, mb):
        m.pop("wall_seconds"), m.pop("real_time_factor")
    assert ma == mb
    assert np.array_equal(a.flight.landing_m, b.flight.landing_m, equal_nan=True)
    assert np.array_equal(a.air_on_us, b.air_on_us)
    assert len(a.pieces) != len(c.pieces) or not np.array_equal(a.pieces.size_m, c.pieces.size_m)


def test_the_planner_never_reads_the_plant():
    """Changing the plant (truth) changes where pieces land, never what the host planned."""
    base = run(load_config(PAPER, ["sim.duration_s=15"]), progress=False)
    other = run(load_config(PAPER, ["sim.duration_s=15", "plant.jet_efficiency=0.4", "plant.drag_coefficient=2.5",
                                    "plant.gangue_density=2300", "plant.jet_decay_m=0.05"]), progress=False)
    for name in ("seq", "fire_pulse", "port_mask", "blow_s", "predicted_x_m"):
        assert np.array_equal(getattr(base.plans, name), getattr(other.plans, name), equal_nan=True), name
    blown = base.pieces.gangue & (base.air_on_us >= 0)
    assert blown.sum() > 20
    # weaker jets, heavier gangue: blown gangue land nearer
    assert np.median(other.flight.landing_m[blown]) < np.median(base.flight.landing_m[blown]) - 0.05


def test_the_plant_is_not_the_model():
    """The model's prediction and the plant's landing differ piece by piece (drag, jet efficiency,
    decay, footprint share, valve rise, density and shape spread), more than vision noise explains."""
    r = run(load_config(PAPER, ["sim.duration_s=30"]), progress=False)
    blown = r.pieces.gangue & (r.air_on_us >= 0)
    predicted = r.plans.predicted_x_m[blown]
    landed = r.flight.landing_m[blown]
    assert np.allclose(predicted, r.cfg.geometry.target_m, atol=0.05)  # the model aims every one at the target
    err = landed - predicted
    assert np.std(err) > 0.02  # ... the truth scatters around it
    # the unblown coal: the plant's free flight is not the model's drag-free x0 + x_q
    coal = ~r.pieces.gangue & (r.flight.blows == 0)
    m = Model(r.cfg)
    h = r.pieces.h_m[coal]
    drag_free = r.v_leave[coal] * np.sqrt(2 * r.cfg.geometry.fall_height_m / 9.80665)
    assert np.all(r.flight.landing_m[coal] < drag_free)  # drag shortens every flight
    assert not np.allclose(r.flight.landing_m[coal], m.x0(h) + m.xq(h, np.ones_like(h), 0 * h, 0 * h), atol=0.01)


def test_jet_force_follows_the_open_ports_and_the_supply():
    base = run(load_config(PAPER, ["sim.duration_s=15"]), progress=False)
    low = run(load_config(PAPER, ["sim.duration_s=15", "valves.supply_pressure_pa=300000"]), progress=False)
    blown = base.pieces.gangue & (base.air_on_us >= 0)
    assert np.median(low.flight.jet_dv_mps[blown]) < 0.7 * np.median(base.flight.jet_dv_mps[blown])
    assert low.air_nl < base.air_nl  # less air through the same open time at lower pressure


def test_feed_matches_its_config():
    c = load_config(PAPER, ["sim.duration_s=300"])
    p = feeder.generate(c, np.random.default_rng(3))
    rate = len(p) / c.belt.lanes / 300
    assert rate == pytest.approx(c.feeder.rate_per_lane_hz, rel=0.08)
    assert p.gangue.mean() == pytest.approx(c.feeder.gangue_fraction, abs=0.03)
    assert p.size_m.min() >= c.feeder.size_min_m and p.size_m.max() <= c.feeder.size_max_m
    assert np.allclose(np.maximum(np.maximum(p.a_m, p.b_m), p.h_m), p.size_m)
    code, _ = posture(p.a_m, p.b_m, p.h_m)
    assert np.array_equal(code, p.posture)  # Table 1 classifies every piece as the feeder made it
    share = np.bincount(p.posture, minlength=3) / len(p)
    assert share[FLAT] == pytest.approx(c.feeder.flat_fraction, abs=0.03)
    assert share[OBLATE] == pytest.approx(c.feeder.oblate_fraction, abs=0.03)
    assert share[VERTICAL] > 0.05
    for lane in range(c.belt.lanes):  # pieces of a lane never overlap: the clear gap holds
        s = p.lane == lane
        x, a = p.s_cam_m[s], p.a_m[s]
        gap = np.diff(x) - (a[1:] + a[:-1]) / 2
        assert gap.min() >= c.feeder.min_gap_m - 1e-9
    assert port_force(c) > 0


def test_flexible_through_the_real_fusion_path_loses_nothing():
    """Depth frames rendered from the fed pieces and NIR lines through host.fusion's Fuser give the
    same figures as the direct camera emulation, every NIR line meets its depth piece."""
    sets = ["sim.duration_s=40", "feeder.gangue_fraction=0.5"]
    fused = run(load_config(PAPER, sets), progress=False)
    direct = run(load_config(PAPER, sets + ["vision.depth_frames=false"]), progress=False)
    f, d = metrics(fused), metrics(direct)
    st = fused.counters["fusion"]
    assert "fusion" not in direct.counters
    assert st["frames"] == st["frames_rendered"] > 40 and st["frame_errors"] == 0 and st["errors"] == 0
    assert st["nir"] == len(fused.pieces) and st["matched"] >= 0.99 * st["nir"]
    assert f["gangue"] == d["gangue"] > 150
    assert f["sorting_performance"] >= d["sorting_performance"] - 0.02
    assert f["sorting_accuracy"] >= d["sorting_accuracy"] - 0.02
    assert f["sorting_performance"] >= 0.97 and f["late_plans"] == 0
    # the fused heights drive the plans: they differ from the direct emulation's, piece by piece
    both = (fused.plans.seq >= 0) & (direct.plans.seq >= 0)
    assert both.sum() > 150 and not np.array_equal(fused.plans.blow_s[both], direct.plans.blow_s[both])
    assert np.median(np.abs(fused.plans.blow_s[both] - direct.plans.blow_s[both])) < 0.003
