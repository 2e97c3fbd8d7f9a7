"""The faults of the HIL (README "HIL", "Faults"): every piece gets one fate, the fates add up, no
plan fires twice, and each kind of fault has the effect it should, recovered by the product's
own download core and function block."""
from __future__ import annotations

import csv
import tomllib

import numpy as np
import pytest

from foundation.config import REPO_CONFIG, ConfigError, load_config
from hil.belt import US
from hil.fates import FATES
from hil.fault_table import KINDS
from hil.harness import Run, run
from hil.metrics import hit_of, metrics
from hil.report import write_pieces_csv
from tests.flexsort_cli import assert_user_error, flexsort_here

SCENARIO = REPO_CONFIG / "scenarios" / "faults.toml"
BLOWN = ("fired", "resent")


def faults_run(faults: str | None = None, duration_s: float = 8.0) -> Run:
    """The faults scenario's line (plc.timeout_s and all), with `faults` instead of its own."""
    sets = [] if faults is None else [f"sim.faults=[{faults}]", f"sim.duration_s={duration_s}"]
    return run(load_config(SCENARIO, sets), "faults", progress=False)


def fire_time_us(r: Run, i: int) -> float:
    """When the belt reaches piece i's planned fire pulse."""
    return r.belt.time_at_count(int(r.plans.fire_pulse[i]))


def air_between(r: Run, a_s: float, b_s: float, lane: int | None = None) -> np.ndarray:
    """Blows whose air came on within [a, b) s."""
    sel = (r.blows.on_us >= a_s * US) & (r.blows.on_us < b_s * US)
    if lane is not None:
        sel &= r.blows.lane == lane
    return np.flatnonzero(sel)


@pytest.fixture(scope="module")
def scenario() -> Run:
    return faults_run()


@pytest.fixture(scope="module")
def base() -> Run:
    """The same feed without faults."""
    return faults_run("", 8.0)


def while_pending(r: Run, after_s: float = 2.0) -> float:
    """An instant (s) after `after_s` at which a published plan is 0.7 s or more from its pulse."""
    for i in np.flatnonzero(r.plans.published_us > after_s * US):
        if fire_time_us(r, i) - r.plans.published_us[i] > 0.75 * US:
            return round(r.plans.published_us[i] / US + 0.02, 3)
    raise AssertionError("no plan far enough ahead")


def test_the_scenario_exercises_every_kind():
    data = tomllib.loads(SCENARIO.read_text(encoding="utf-8"))
    assert {f["kind"] for f in data["faults"]} == set(KINDS)
    cfg = load_config(SCENARIO)
    assert cfg.sim.duration_s <= 25


def test_every_piece_has_one_fate_and_they_add_up(scenario, tmp_path):
    r = scenario
    assert set(r.fate.tolist()) <= set(FATES)
    m = metrics(r)
    assert sum(m["fates"].values()) == m["pieces"] == len(r.pieces)
    assert m["fired_twice"] == 0
    write_pieces_csv(r, tmp_path / "pieces.csv")
    rows = list(csv.DictReader(open(tmp_path / "pieces.csv", encoding="utf-8")))
    assert [row["fate"] for row in rows] == r.fate.tolist()
    # the fates agree with what the PLC logged and the host planned
    planned = r.plans.lane >= 0
    blown = np.isin(r.fate, BLOWN)
    assert np.all(planned[blown]) and np.all(r.fire_flags[blown] >= 0)
    assert np.all((r.fire_flags[blown] & 0x10) == 0)  # not_fired clear
    assert np.all(~planned[np.isin(r.fate, ("not planned", "missed", "refused"))])
    # the scenario shows the faults: something resent, cancelled, missed, late
    for fate in ("resent", "cancelled", "missed", "late"):
        assert m["fates"][fate] > 0, (fate, m["fates"])
    assert r.counters["watchdog_trips"] >= 2 and r.counters["host_sessions"] == 2


def test_no_plan_fires_twice_under_restarts_and_resends(scenario):
    r = scenario
    assert r.fired_twice == 0
    # each blown piece opened the valves once: one air onset per (lane, scan) it fired in
    blown = np.flatnonzero(np.isin(r.fate, BLOWN))
    assert len(set(zip(r.plans.lane[blown].tolist(), r.on_scan_us[blown].tolist()))) == len(blown)


@pytest.mark.parametrize("retain", [False, True])
def test_plc_restart_loses_nothing_that_could_still_be_blown(retain, base):
    at, off = while_pending(base), 0.3
    r = faults_run(f'{{kind = "plc_restart", at_s = {at}, for_s = {off}, retain = {str(retain).lower()}}}')
    published = np.flatnonzero(r.plans.seq >= 0)
    # the host learns of the restart within a request timeout and a retry of the PLC's return
    learnt = (at + off + r.cfg.plc.timeout_s + 0.1) * US
    for i in published:
        t = fire_time_us(r, i)
        if t > learnt + r.cfg.plc.late_tolerance_s * US:
            assert r.fate[i] in BLOWN, (i, r.fate[i], t / US)
        elif r.fate[i] not in BLOWN:
            assert at * US <= t, (i, r.fate[i], t / US)  # only what was due while it was down or waking
    assert "resent" in r.fate.tolist()  # what the restart took was published again
    assert not len(air_between(r, at + 0.001, at + off))  # off: no air
    assert r.fired_twice == 0


def test_link_down_trips_the_watchdog_and_the_host_resends(base):
    at, down = while_pending(base), 1.0
    r = faults_run(f'{{kind = "link_down", at_s = {at}, for_s = {down}}}')
    assert r.counters["watchdog_trips"] >= 1
    wd = r.cfg.plc.watchdog_s + r.cfg.plc.scan_s
    assert not len(air_between(r, at + wd, at + down)), "valves open after the watchdog"
    cancelled = np.flatnonzero(r.fate == "cancelled")
    assert all(at * US <= fire_time_us(r, i) <= (at + down + 0.5) * US for i in cancelled)
    later = [i for i in np.flatnonzero(r.plans.lane >= 0) if fire_time_us(r, i) > (at + down + 0.5) * US]
    assert later and all(r.fate[i] in BLOWN for i in later)


def test_link_delay_makes_plans_late_or_trips_the_watchdog(base):
    r = faults_run('{kind = "link_delay", at_s = 3.0, for_s = 1.0, delay_s = 0.4}')
    assert r.counters["watchdog_trips"] > base.counters["watchdog_trips"]
    assert np.sum(np.isin(r.fate, BLOWN)) < np.sum(np.isin(base.fate, BLOWN))


def test_host_restart_misses_what_came_meanwhile_and_starts_clean():
    at, dead = 3.0, 1.0
    r = faults_run(f'{{kind = "host_restart", at_s = {at}, for_s = {dead}}}')
    assert r.counters["host_sessions"] == 2
    came = (r.det.deliver_us >= at * US) & (r.det.deliver_us < (at + dead) * US)
    assert came.any() and np.all(r.fate[came] == "missed")
    assert np.all(r.fate[~came] != "missed")
    wd = r.cfg.plc.watchdog_s + r.cfg.plc.scan_s
    assert not len(air_between(r, at + wd, at + dead)), "a dead host's plan blew after the watchdog"
    after = r.det.deliver_us > (at + dead + 0.1) * US
    assert np.any(np.isin(r.fate[after], BLOWN))  # the new session plans and fires


def test_valve_stuck_closed_ejects_none_of_its_lane_open_blows_all_the_time(base):
    lane0 = np.flatnonzero((base.plans.lane == 0) & (base.air_on_us > 2.5 * US))
    a = round(base.air_on_us[lane0[0]] / US - 0.2, 3)
    b = a + 2.0
    r = faults_run(f'{{kind = "valve_stuck", at_s = {a}, for_s = {b - a}, lane = 0, port = "all", state = "closed"}}, '
                   f'{{kind = "valve_stuck", at_s = {a}, for_s = {b - a}, lane = 2, port = 5, state = "open"}}')
    hit = hit_of(r)
    lane0 = np.flatnonzero((r.plans.lane == 0) & (r.air_on_us >= a * US) & (r.air_on_us < b * US - 50_000))
    assert len(lane0) and not np.any(hit[lane0]), "a stuck-closed lane's gangue were hit"
    on, off = r.blows.on_us, r.blows.off_us
    assert not np.any((r.blows.lane == 0) & (on < b * US) & (off > a * US))
    stuck = (r.blows.lane == 2) & ((r.blows.mask >> 5) & 1 == 1) & (on <= a * US) & (off >= b * US)
    assert stuck.any(), "the stuck-open port did not blow over the window"
    assert r.air_nl > base.air_nl


def test_encoder_jump_skips_what_it_passed_as_late(base):
    at, jump = while_pending(base), 20000
    r = faults_run(f'{{kind = "encoder_jump", at_s = {at}, pulses = {jump}}}')
    count_before = r.belt.count(round(at * US) - 1)  # the count just before the jump
    late_tol = 1 + r.cfg.plc.late_tolerance_s * r.cfg.belt.speed_mps * r.cfg.encoder.pulses_per_m
    passed = [i for i in np.flatnonzero(r.plans.published_us >= 0)
              if r.plans.published_us[i] < at * US and 0 < r.plans.fire_pulse[i] - count_before < jump - late_tol]
    assert passed and all(r.fate[i] == "late" for i in passed)
    assert r.belt.count(round(at * US)) - count_before >= jump


def test_belt_stop_holds_positions(base):
    a, stop = while_pending(base), 1.0
    r = faults_run(f'{{kind = "belt_stop", at_s = {a}, for_s = {stop}}}')
    assert r.belt.count(round(a * US)) == r.belt.count(round((a + stop) * US) - 1)
    assert not len(air_between(r, a + 0.01, a + stop)), "air while the belt stood"
    across = np.flatnonzero((r.plans.published_us >= 0) & (r.plans.published_us < a * US)
                            & (r.air_on_us > (a + stop) * US))
    assert len(across) and np.all(np.isin(r.fate[across], BLOWN))
    assert np.all(np.abs(r.onset_error_mm[across]) < 5.0), r.onset_error_mm[across]


def test_vision_stall_delays_the_nir_camera_and_the_depth_camera_falls_back(base):
    first = np.flatnonzero((base.plans.published_us >= 0) & (base.det.deliver_us > 2.5 * US))[0]
    a = round(base.det.deliver_us[first] / US - 0.1, 3)
    b = a + 0.6
    r = faults_run(f'{{kind = "vision_stall", at_s = {a}, for_s = {b - a}, camera = "nir"}}')
    came = (r.det.deliver_us >= a * US) & (r.det.deliver_us < b * US)
    assert np.any(came & (base.plans.published_us >= 0))
    assert np.all((r.plans.published_us[came] < 0) | (r.plans.published_us[came] >= b * US))
    d = faults_run(f'{{kind = "vision_stall", at_s = {a}, for_s = 1.0, camera = "depth"}}')
    nir_only = [i for i, s in d.plans.source.items() if "nir-only" in s]
    assert len(nir_only) > sum("nir-only" in s for s in base.plans.source.values())


def test_fault_table_errors_name_the_fault_and_key(capsys, tmp_path):
    bad = [('[{kind = "valve_stuck", at_s = 1, lane = 0, port = 3}]', "faults[0].state"),
           ('[{kind = "belt_stop", at_s = 1}, {kind = "nope", at_s = 2}]', "faults[1].kind"),
           ('[{kind = "link_delay", at_s = 1, for_s = 1, delay_s = "x"}]', "faults[0].delay_s"),
           ('[{kind = "belt_stop", at_s = 1, pulses = 3}]', "faults[0].pulses"),
           ('[{kind = "valve_stuck", at_s = 1, lane = 9, port = 0, state = "open"}]', "faults[0].lane"),
           ('[{kind = "link_down", at_s = -1}]', "faults[0].at_s")]
    for value, words in bad:
        with pytest.raises(ConfigError, match=words.replace("[", r"\[").replace("]", r"\]")):
            load_config(SCENARIO, [f"sim.faults={value}"])
    f = tmp_path / "s.toml"
    f.write_text(f'include = "{SCENARIO}"\n[[faults]]\nkind = "encoder_jump"\nat_s = 1.0\n', encoding="utf-8")
    assert_user_error(flexsort_here(capsys, "hil", "run", "--config", str(f)), "faults[0].pulses")
    f.write_text(f'include = "{SCENARIO}"\n[[fault]]\nkind = "belt_stop"\nat_s = 1.0\n', encoding="utf-8")
    assert_user_error(flexsort_here(capsys, "hil", "run", "--config", str(f)), "[[fault]]")
