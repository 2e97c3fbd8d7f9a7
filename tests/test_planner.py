"""The batch planner (host.planner) against the independent scalar reference of README "Planner"
(tests/reference_planner.py: scipy root finding, one gangue at a time), plus its properties."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from foundation.config import load_config
from host.planner import Planner, coil_offset_s, mask_table, port_order, wrap_int32
from reference_planner import RefLine, Unplannable, port_mask

INT_FIELDS = ("ports", "ports_vertical", "ports_horizontal", "port_mask")


def random_line(rng: np.random.Generator, v0: float, fixed_angle: bool):
    """A random but valid line at belt speed v0, its target somewhere beyond the unblown throw."""
    sets = [f"belt.speed_mps={v0}", "geometry.target_m=3.0",
            f"nozzles.pressure_pa={rng.uniform(2e5, 8e5)}",
            f"nozzles.bore_m={rng.uniform(0.003, 0.008)}",
            f"nozzles.max_ports={rng.integers(4, 25)}",
            f"nozzles.min_blow_s={rng.uniform(0.002, 0.01)}",
            f"nozzles.max_blow_s={rng.uniform(0.03, 0.15)}",
            f"nozzles.default_blow_s={rng.uniform(0.01, 0.03)}",
            f"nozzles.open_latency_s={rng.uniform(0, 0.01)}",
            f"nozzles.close_latency_s={rng.uniform(0, 0.008)}",
            f"plc.scan_s={rng.uniform(0.0005, 0.004)}",
            f"model.k1={rng.uniform(0.7, 1.0)}", f"model.k2={rng.uniform(0.6, 1.0)}",
            f"model.b1={rng.uniform(-0.01, 0.01)}", f"model.x0_offset_m={rng.uniform(-0.05, 0.05)}",
            f"encoder.pulses_per_m={rng.uniform(2000, 20000)}"]
    if fixed_angle:
        sets.append(f"nozzles.angle_deg={rng.uniform(20, 75)}")
    if rng.random() < 0.5:  # a per-speed table around v0 (or beyond it: held at its end)
        rows = ", ".join(f"{{speed_mps = {v}, k1 = {rng.uniform(0.7, 1.0)}, k2 = {rng.uniform(0.6, 1.0)}, "
                         f"b1 = {rng.uniform(-0.01, 0.01)}, x0_offset_m = {rng.uniform(-0.05, 0.05)}}}" for v in sorted(rng.uniform(0.8, 3.0, 3)))
        sets.append(f"model.compensation=[{rows}]")
    cfg = load_config(None, sets)
    unblown = RefLine.from_config(cfg).xr(0.0, 1.0, 0.0, 0.0)
    return cfg.with_values({"geometry.target_m": unblown + rng.uniform(0.05, 0.6)})


def compare(cfg, a, b, h, x, enc) -> list[dict]:
    """Plan a batch with the planner and each gangue with the reference; assert agreement."""
    ref = RefLine.from_config(cfg)
    plans = Planner(cfg).plan(a, b, h, x, enc)
    out = []
    for k in range(len(a)):
        try:
            want = ref.plan(float(a[k]), float(b[k]), float(h[k]), float(x[k]), int(enc[k]))
        except Unplannable:
            assert plans.error[k] is not None and "without a blow" in plans.error[k]
            out.append({"error": True})
            continue
        assert plans.error[k] is None
        got = plans.record(k)
        assert set(got) == set(want)
        for key, value in want.items():
            if key == "fire_pulse":
                assert (got[key] - value + 1) % 2 ** 32 <= 2, (key, got[key], value)
            elif key in INT_FIELDS or isinstance(value, (bool, str)):
                assert got[key] == value, (k, key, got[key], value)
            else:
                assert got[key] == pytest.approx(value, rel=1e-5), (k, key)
        out.append(want)
    return out


@pytest.mark.parametrize("fixed_angle", [False, True], ids=["eq4-angle", "fixed-angle"])
@pytest.mark.parametrize("seed", range(6))
def test_planner_matches_independent_reference(seed, fixed_angle):
    rng = np.random.default_rng(1000 + seed + 100 * fixed_angle)
    kinds = {"unsaturated": 0, "saturated": 0}
    for v0 in rng.uniform(1.0, 2.6, 4):
        cfg = random_line(rng, float(v0), fixed_angle)
        n = 40
        a, b, h = (rng.uniform(0.02, 0.3, n) for _ in range(3))
        x = rng.uniform(-0.15, 0.15, n)
        enc = rng.integers(-2 ** 31, 2 ** 31, n)
        for want in compare(cfg, a, b, h, x, enc):
            if "saturated" in want:
                kinds["saturated" if want["saturated"] else "unsaturated"] += 1
    assert kinds["saturated"] > 0 and kinds["unsaturated"] > 0, kinds


def test_saturated_both_ways_match_the_reference():
    cfg = load_config(None, ["nozzles.min_blow_s=0.015", "nozzles.max_blow_s=0.03"])
    # a tiny piece needs less than the shortest blow with one port; a 0.3 m block more than
    # the longest with every port (and 0.28 m at 2e5 Pa: no blow time reaches the target)
    a = np.array([0.02, 0.3, 0.1])
    out = compare(cfg, a, a, a, np.zeros(3), np.zeros(3, dtype=np.int64))
    coil = coil_offset_s(cfg)  # blow_s is the coil time: the air time plus open − close − half a scan
    assert coil == pytest.approx(0.004 - 0.003 - 0.0005)
    assert [o["saturated"] for o in out] == [True, True, False]
    assert out[0]["blow_s"] == pytest.approx(0.015 + coil) and out[0]["predicted_x_m"] > 0.85
    assert out[1]["blow_s"] == pytest.approx(0.03 + coil) and out[1]["predicted_x_m"] < 0.85
    weak = load_config(None, ["nozzles.pressure_pa=2e5"])
    big = np.array([0.28])
    out = compare(weak, big, big, big, np.zeros(1), np.zeros(1, dtype=np.int64))
    assert out[0]["saturated"] and out[0]["blow_s"] == pytest.approx(0.1 + coil)


def test_unreachable_gangue_gets_an_error_not_a_plan():
    cfg = load_config()
    ref = RefLine.from_config(cfg)
    # a target just past the unblown throw of a flat piece is already reached by a tall one
    target = ref.xr(0.0, 1.0, 0.0, 0.0) + 0.002
    cfg = cfg.with_values({"geometry.target_m": target})
    a = np.array([0.1, 0.2])
    h = np.array([0.02, 0.25])
    plans = Planner(cfg).plan(a, a, h, np.zeros(2), np.zeros(2, dtype=np.int64))
    assert plans.error[0] is None
    assert "reached without a blow" in plans.error[1]


def test_force_is_eq26_and_ports_are_its_ceiling():
    cfg = load_config()
    p = Planner(cfg).plan(*(np.array([0.1])for _ in range(3)), np.zeros(1), np.zeros(1, dtype=np.int64))
    port = 6e5 * np.pi * 0.005 ** 2 / 4
    assert p.ports_exact[0] == pytest.approx(p.force_n[0] / port)
    assert p.ports[0] == int(np.ceil(p.ports_exact[0]))


# -- properties -------------------------------------------------------------------------------

CFG = load_config()
PLANNER = Planner(CFG)
SIZE = st.floats(0.02, 0.3)


@settings(max_examples=80, deadline=None)
@given(a=SIZE, b=SIZE, h=SIZE, x=st.floats(-0.2, 0.2))
def test_unsaturated_plan_lands_on_the_target(a, b, h, x):
    p = PLANNER.plan(np.array([a]), np.array([b]), np.array([h]), np.array([x]), np.array([0]))
    if p.error[0] is not None:
        return
    assert p.blow_s[0] == pytest.approx(p.air_s[0] + coil_offset_s(CFG))  # the coil time delivers the air time
    if p.saturated[0]:
        assert p.air_s[0] in (CFG.nozzles.min_blow_s, CFG.nozzles.max_blow_s)
        return
    assert CFG.nozzles.min_blow_s <= p.air_s[0] <= CFG.nozzles.max_blow_s
    assert p.predicted_x_m[0] == pytest.approx(CFG.geometry.target_m, rel=1e-9)
    # the blow as issued, run through the forward model, lands there too
    m = PLANNER.model
    fwd = m.xr(np.array([h]), p.mass_kg, p.ports * m.port_force, p.air_s)
    assert fwd[0] == pytest.approx(CFG.geometry.target_m, rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(rows=st.integers(1, 8), cols=st.integers(1, 8), data=st.data())
def test_port_mask_popcount_and_grid(rows, cols, data):
    if rows * cols > 32:
        cols = 32 // rows
    cells = rows * cols
    table = mask_table(rows, cols, cells)
    i = data.draw(st.integers(0, cells))
    j = data.draw(st.integers(0, cells - i))
    mask = int(table[i, j])
    assert bin(mask).count("1") == i + j
    assert 0 <= mask < 2 ** cells
    assert mask == port_mask(rows, cols, i, j)  # the documented fill order
    vertical, horizontal = port_order(rows, cols)
    assert sorted(vertical) == sorted(horizontal) == list(range(cells))


def test_port_mask_of_the_default_grid_by_hand():
    # 4 rows × 6 columns, bit = row·6 + col; centre column 2, middle row 1
    t = mask_table(4, 6, 24)
    assert t[2, 0] == (1 << 2) | (1 << 8)  # column 2, rows 0 and 1
    assert t[0, 3] == (1 << 8) | (1 << 9) | (1 << 7)  # row 1, columns 2, 3, 1
    assert t[1, 1] == (1 << 2) | (1 << 8)
    assert t[2, 1] == (1 << 2) | (1 << 8) | (1 << 9)  # bit 8 is vertical's: horizontal takes 9
    assert t[4, 0] == (1 << 2) | (1 << 8) | (1 << 14) | (1 << 20)
    assert t[5, 0] == t[4, 0] | (1 << 3)  # then column 3 (right of the centre), bottom-up


def test_plan_masks_have_popcount_ports():
    rng = np.random.default_rng(7)
    n = 300
    a, b, h = (rng.uniform(0.02, 0.3, n) for _ in range(3))
    p = PLANNER.plan(a, b, h, np.zeros(n), np.zeros(n, dtype=np.int64))
    for k in range(n):
        assert bin(int(p.port_mask[k])).count("1") == p.ports[k] == p.ports_vertical[k] + p.ports_horizontal[k]
        assert 0 <= p.port_mask[k] < 2 ** 24


def test_fire_pulse_by_hand_and_its_wrap():
    # default line: lead = 1.5 − x_m + k1·x0 − 1.4·(0.004 + 0.001/2) m; a = b = h = 0.1 →
    # x0 = 0.3604115 m, k1 = 0.85; x_m = 0.1: (1.4 + 0.3063498 − 0.0063)·10000 = 17000.5 → 17000
    one = np.array([0.1])
    for enc, want in [(0, 17000), (1000, 18000), (2 ** 31 - 10000, -2 ** 31 + 7000),
                      (-2 ** 31, -2 ** 31 + 17000), (2 ** 40 + 5, 17005)]:
        p = PLANNER.plan(one, one, one, one, np.array([enc], dtype=np.int64))
        assert int(p.fire_pulse[0]) == want, enc


@settings(max_examples=60, deadline=None)
@given(v=st.integers(-2 ** 62, 2 ** 62))
def test_wrap_int32_is_twos_complement(v):
    w = int(wrap_int32(np.array([v]))[0])
    assert -2 ** 31 <= w < 2 ** 31 and (w - v) % 2 ** 32 == 0


def test_fire_pulse_beyond_32_bits_is_an_error():
    # 10000 pulses/m: x_m = −300 km is 3e9 counts ahead, past what a DINT can say
    one = np.array([0.1])
    with np.errstate(all="raise"):
        p = PLANNER.plan(np.full(3, 0.1), np.full(3, 0.1), np.full(3, 0.1),
                         np.array([0.1, -3e5, 1e20]), np.zeros(3, dtype=np.int64))
    assert p.error[0] is None
    assert "x_m" in p.error[1] and "32-bit" in p.error[1]
    assert "x_m" in p.error[2]
    # x_m = −200 km: (1.5 + 200000 + 0.3063498 − 0.0063)·10000 = 2000018000 counts, still a DINT
    near = PLANNER.plan(one, one, one, np.array([-2.0e5]), np.array([0]))
    assert near.error[0] is None and int(near.fire_pulse[0]) == 2000018000
