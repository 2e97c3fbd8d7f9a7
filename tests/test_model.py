"""The model (host.model) pinned equation by equation to values worked out by hand, plus the
properties README "Planner" promises (monotone in the impulse, inverse = forward).

Hand-worked case A (default line.toml): v0 = 1.4 m/s, a = b = h = 0.1 m.
  θ = 30 + 35·0.4 = 44°; sin θ = 0.694658, cos θ = 0.719340
  l = 0.1/2 + 0.150·1.4 − 0.080 = 0.18 m                       (eq. 8)
  h0 = 0.40 + 0.05 − 0.18·0.694658 = 0.3249615 m                (eq. 7)
  t0 = √(2·0.3249615/9.80665) = 0.2574368 s; x0 = 1.4·t0 = 0.3604115 m (eqs. 5, 6)
  m = 1800·0.524·0.001 = 0.9432 kg
  one port: P·M_q = 6e5·π·0.005²/4 = 11.780972 N                (eq. 9)
  F = 100 N for t = 0.02 s: u = F·t/m = 2.1204411 m/s
  v_p = 1.4 + 2.1204411·0.719340 = 2.9253176 m/s                (eq. 12)
  v_q = −√(2g·0.3249615) + (100·0.694658 − 0.9432·g)·0.02/0.9432
      = −2.5245925 + 1.2768491 = −1.2477434 m/s                (eq. 13)
  H = 1 − 0.3249615 = 0.6750385 m; T = (v_q + √(v_q² + 2gH))/g = 0.2650131 s (eq. 15)
  x_q = v_p·T = 0.7752476 m                                     (eq. 16)
  x_r = 0.85·0.3604115 + 0.764·0.7752476 + 0.00487 = 0.9035089 m (eq. 28)
  F = 400 N: v_p = 7.5012706, v_q = +3.1712030 (upward), T = 0.8155510 s, x_q = 6.1176686 m
      (rise v_q/g = 0.3233725 s, then fall from H + v_q²/2g: √(2·1.1878...) ... = 0.4921785 s,
       the two pieces of eqs. 17-19 sum to the same T)
  unblown (F = 0, t = 0): x_q = 1.4·(−2.5245925 + √(2g·1))/g = 0.2718296 m, x_r = 0.5188976 m;
      at h_g = 0: h0 = 0.2749615 m, x_r = 0.5164135 m
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from foundation.errors import ConfigError
from foundation.config import load_config
from host.model import (FLAT, OBLATE, VERTICAL, G, Model, blow_angle_deg, mass, optimum_angle_deg,
                        port_force, posture)

CFG = load_config()
MODEL = Model(CFG)
A = np.array([0.1])


def approx(v, rel=1e-6):
    return pytest.approx(v, rel=rel)


def test_gravity_is_standard():
    assert G == 9.80665


def test_table1_postures_and_aspect():
    a = np.array([0.2, 0.1, 0.05, 0.65, 0.3, 0.29])
    b = np.array([0.1, 0.1, 0.1, 0.7, 0.4, 0.4])
    h = np.array([0.05, 0.1, 0.2, 0.5, 0.5, 0.5])
    # q = 2 flat; 1 oblate; 0.25 vertical; 1.3 exactly oblate; 0.6 exactly oblate; 0.58 vertical
    code, n = posture(a, b, h)
    assert code.tolist() == [FLAT, OBLATE, VERTICAL, OBLATE, OBLATE, VERTICAL]
    assert n.tolist() == approx([2.0, 1.0, 2.0, 0.65 / 0.7, 0.75, 0.5 / 0.4])


def test_mass_is_density_volume_factor_box():
    assert mass(CFG, A, A, A)[0] == approx(0.9432)  # 1800 · 0.524 · 0.1³
    assert mass(CFG, np.array([0.2]), np.array([0.1]), np.array([0.05]))[0] == approx(0.9432)


def test_eq4_blow_angle():
    assert blow_angle_deg(CFG) == approx(44.0)
    assert blow_angle_deg(CFG, 1.0) == approx(30.0)
    assert blow_angle_deg(CFG, 2.0) == approx(65.0)
    cfg = CFG.with_values({"nozzles.angle_base_deg": 29.5, "nozzles.angle_slope_deg_per_mps": 20.0})
    assert blow_angle_deg(cfg, 1.5) == approx(39.5)


def test_fixed_angle_overrides_eq4_at_any_speed():
    cfg = CFG.with_values({"nozzles.angle_deg": 37.5})
    assert blow_angle_deg(cfg, 1.4) == 37.5
    assert blow_angle_deg(cfg, 3.5) == 37.5  # eq. (4)'s range does not apply


@pytest.mark.parametrize("v0", [0.99, 2.8, 3.2])
def test_eq4_outside_its_range_is_a_config_error(v0):
    with pytest.raises(ConfigError, match="belt.speed_mps"):
        blow_angle_deg(CFG, v0)


def test_eqs_5_to_8_entry_height_and_pre_blow_throw():
    assert MODEL.theta_deg == approx(44.0)
    assert MODEL.h0(A)[0] == approx(0.3249615, 1e-6)
    assert MODEL.h0_base == approx(0.2749615, 1e-6)
    assert MODEL.x0(A)[0] == approx(0.3604115, 1e-6)


def test_eq9_port_force():
    assert port_force(CFG) == approx(11.780972, 1e-7)


def test_eqs_12_to_16_downward_exit():
    m = np.array([0.9432])
    assert MODEL.xq(A, m, np.array([100.0]), np.array([0.02]))[0] == approx(0.7752476, 1e-6)


def test_eqs_17_to_20_upward_exit():
    m = np.array([0.9432])
    assert MODEL.xq(A, m, np.array([400.0]), np.array([0.02]))[0] == approx(6.1176686, 1e-6)


def test_eq28_compensated_distance():
    m = np.array([0.9432])
    assert MODEL.xr(A, m, np.array([100.0]), np.array([0.02]))[0] == approx(0.9035089, 1e-6)
    cfg = CFG.with_values({"model.k1": 1.0, "model.k2": 1.0, "model.b1": 0.0})
    # k = 1, b = 0: x_r is the uncompensated x_c = x0 + x_q (eqs. 24, 25)
    assert Model(cfg).xr(A, m, np.array([100.0]), np.array([0.02]))[0] == approx(0.3604115 + 0.7752476, 1e-6)


def test_unblown_throw():
    assert MODEL.xr_unblown(A)[0] == approx(0.5188976, 1e-6)
    assert float(MODEL.xr_unblown(np.array(0.0))) == approx(0.5164135, 1e-6)


def test_inverse_force_of_hand_case():
    # forward: F = 100 N for 0.02 s lands at x_r = 0.9035089 m; the inverse must give 100 N back
    f = MODEL.force_for(A, np.array([0.9432]), 0.02, 0.9035089406495079)
    assert f[0] == approx(100.0, 1e-9)


def test_inverse_blow_time_of_hand_case():
    t = MODEL.blow_time_for(A, np.array([0.9432]), np.array([100.0]), 0.9035089406495079)
    assert t[0] == approx(0.02, 1e-9)


def test_inverse_is_nan_below_the_unblown_throw():
    f = MODEL.force_for(A, np.array([0.9432]), 0.02, 0.50)
    assert np.isnan(f[0])


# -- eqs. (1)-(3): the theoretical optimum angle ----------------------------------------------

def test_eqs_1_to_3_by_construction():
    # v0 = 1: the parabola point at t = 0.2 s is (0.2, g·0.02) and its normal rises at
    # atan(v0/(g·t)) = 27.0151°; a nozzle 0.1 m back along that normal (inside the curvature
    # radius, ≈1.1 m) sees that point nearest: (0.2 − 0.1·cos φ, 0.196133 + 0.1·sin φ)
    assert optimum_angle_deg(1.0, 0.11091134, 0.24155558) == approx(27.0151, 1e-5)


def _optimum_by_search(v0: float, x1: float, y1: float) -> float:
    def dist2(t):
        return (v0 * t - x1) ** 2 + (G * t * t / 2 - y1) ** 2

    best = min((minimize_scalar(dist2, bounds=(lo, lo + 0.2), method="bounded",
                                options={"xatol": 1e-12}) for lo in np.arange(0, 2, 0.2)),
               key=lambda r: r.fun)
    t = best.x
    return math.degrees(math.atan2(y1 - G * t * t / 2, v0 * t - x1))


@settings(max_examples=40, deadline=None)
@given(v0=st.floats(1.0, 2.8), x1=st.floats(0.01, 0.6), dy=st.floats(0.05, 0.6))
def test_eqs_1_to_3_match_a_direct_search(v0, x1, dy):
    y1 = G * x1 ** 2 / (2 * v0 ** 2) + dy  # the nozzle lies below the trajectory
    # the bounded search resolves t only as far as the flat distance minimum lets it: with the
    # nozzle ~1 cm from the curve that is ~1e-4 deg of angle (seen: 1.3e-4), hence 1e-3
    assert optimum_angle_deg(v0, x1, y1) == pytest.approx(_optimum_by_search(v0, x1, y1), abs=1e-3)


def test_eqs_1_to_3_reproduce_table2_theoretical_row():
    # Table 2's theoretical optimum angles 27/34/41/49° at 1.0/1.2/1.4/1.6 m/s are met to
    # within 0.25° by one nozzle position (found by a least-squares fit of this position)
    got = [optimum_angle_deg(v, 0.1008, 0.2437) for v in (1.0, 1.2, 1.4, 1.6)]
    assert got == pytest.approx([27, 34, 41, 49], abs=0.3)


def test_eqs_1_to_3_nozzle_above_the_trajectory_has_no_optimum():
    # at 1 m/s the piece passes x = 0.3 m at y = 0.441 m, below a nozzle at y = 0.4 m
    with pytest.raises(ValueError):
        optimum_angle_deg(1.0, 0.3, 0.4)


# -- properties ---------------------------------------------------------------------------------

SIZES = st.floats(0.02, 0.3)


@settings(max_examples=60, deadline=None)
@given(h=SIZES, m=st.floats(0.01, 30.0), t=st.floats(0.001, 0.2),
       f1=st.floats(0.0, 3000.0), extra=st.floats(1e-3, 3000.0))
def test_xq_grows_with_the_impulse(h, m, t, f1, extra):
    hh, mm = np.array([h]), np.array([m])
    lo = MODEL.xq(hh, mm, np.array([f1]), np.array([t]))[0]
    hi = MODEL.xq(hh, mm, np.array([f1 + extra]), np.array([t]))[0]
    assert hi > lo


@settings(max_examples=60, deadline=None)
@given(h=SIZES, m=st.floats(0.05, 30.0), t=st.floats(0.002, 0.1), target=st.floats(0.55, 3.0))
def test_inverse_force_and_forward_agree(h, m, t, target):
    hh, mm = np.array([h]), np.array([m])
    f = MODEL.force_for(hh, mm, t, target)
    if MODEL.xr_unblown(hh)[0] >= target:
        assert np.isnan(f[0])
        return
    assert f[0] > 0
    assert MODEL.xr(hh, mm, f, np.array([t]))[0] == pytest.approx(target, rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(h=SIZES, m=st.floats(0.05, 30.0), force=st.floats(5.0, 3000.0), target=st.floats(0.55, 3.0))
def test_inverse_blow_time_and_forward_agree(h, m, force, target):
    hh, mm, ff = np.array([h]), np.array([m]), np.array([force])
    t = MODEL.blow_time_for(hh, mm, ff, target)[0]
    if np.isnan(t):
        # no blow time reaches the target: the flight with this force stays short of it
        ts = np.linspace(0, 5, 2001)
        assert (MODEL.xr(np.full_like(ts, h), np.full_like(ts, m), np.full_like(ts, force), ts) < target).all()
        return
    assert t > 0
    assert MODEL.xr(hh, mm, ff, np.array([t]))[0] == pytest.approx(target, rel=1e-9)
    # and it is the first time the flight reaches the target
    ts = np.linspace(0, t, 200)[:-1]
    assert (MODEL.xr(np.full_like(ts, h), np.full_like(ts, m), np.full_like(ts, force), ts) < target * (1 + 1e-9)).all()
