"""`flexsort hil run | compare | trials` end to end: the metrics JSON keys, the report files, the
calibration loop, and one-line errors."""
from __future__ import annotations

import csv
import json

from flexsort_cli import assert_user_error, flexsort, flexsort_here
from foundation.config import REPO_CONFIG

SCENARIOS = REPO_CONFIG / "scenarios"

KEYS = {"scenario", "strategy", "belt_speed_mps", "sim_seconds", "wall_seconds", "gangue", "gangue_hit",
        "gangue_sorted", "sorting_performance", "sorting_accuracy", "coal", "coal_ejected", "late_plans",
        "blow_onset_error_mm", "air_nl"}


def test_run_json_has_the_issue_keys(capsys):
    p = flexsort_here(capsys, "hil", "run", "paper", "--set", "sim.duration_s=8", "--json", "--no-progress")
    assert p.returncode == 0, p.stderr
    m = json.loads(p.stdout)
    assert KEYS <= set(m)
    assert set(m["blow_onset_error_mm"]) == {"p50", "p99", "max"}
    assert m["scenario"] == "paper" and m["strategy"] == "flexible" and m["belt_speed_mps"] == 1.4
    assert m["gangue_sorted"] <= m["gangue_hit"] <= m["gangue"]
    assert m["sorting_performance"] == round(m["gangue_hit"] / m["gangue"], 4)
    assert m["sim_seconds"] > 8 and m["air_nl"] > 0


def test_run_table_and_report(tmp_path):
    out = tmp_path / "rep"
    p = flexsort("hil", "run", str(REPO_CONFIG / "scenarios" / "paper.toml"), "--set", "sim.duration_s=6",
                 "--set", "host.strategy=depth-fixed", "--report", out)
    assert p.returncode == 0, p.stderr
    assert "sorting performance" in p.stdout and "depth-fixed" in p.stdout
    assert "\r" not in p.stderr  # no progress bar when stderr is not a terminal
    for name in ("metrics.json", "pieces.csv", "trajectories.png", "landing.png", "onset_error.png", "valves.png"):
        assert (out / name).stat().st_size > 0, name
    m = json.loads((out / "metrics.json").read_text())
    rows = list(csv.DictReader(open(out / "pieces.csv", encoding="utf-8")))
    assert len(rows) == m["pieces"]
    gangue = [r for r in rows if r["class"] == "gangue"]
    assert len(gangue) == m["gangue"]
    assert sum(r["hit"] == "1" for r in gangue) == m["gangue_hit"]
    assert sum(r["hit"] == "1" and r["bin"] == "gangue" for r in gangue) == m["gangue_sorted"]
    fired = [r for r in rows if r["fire_outcome"] == "fired"]
    assert fired and all(r["valve_open_s"] and float(r["valve_close_s"]) > float(r["valve_open_s"]) for r in fired)
    assert all(int(r["ports"]) == 4 for r in rows if r["plan_seq"])  # depth-fixed: the fixed ports


def test_calibration_loop_raises_accuracy_on_worn_nozzles(tmp_path, capsys):
    # the worn line, planned with the paper rig's own coefficients (config/line.toml's)
    line = tmp_path / "worn.toml"
    line.write_text(f'include = "{SCENARIOS / "worn-nozzles.toml"}"\n[model]\nk1 = 0.85\nk2 = 0.764\n'
                    'b1 = 0.00487\nx0_offset_m = 0.0\n')
    short = ["--set", "sim.duration_s=60", "--set", "feeder.gangue_fraction=0.6", "--no-progress", "--json"]
    before = json.loads(flexsort_here(capsys, "hil", "run", line, *short).stdout)
    trials = tmp_path / "trials.csv"
    p = flexsort_here(capsys, "hil", "trials", line, "--out", trials)  # the paper's 1.0-1.6 m/s
    assert p.returncode == 0, p.stderr
    rows = list(csv.DictReader(open(trials, encoding="utf-8")))
    assert len(rows) > 50 and {r["speed_mps"] for r in rows} == {"1.0", "1.2", "1.4", "1.6"}
    p = flexsort_here(capsys, "calibrate", trials, "--write", line)
    assert p.returncode == 0, p.stderr
    table = json.loads(p.stdout)["compensation"]
    assert [r["speed_mps"] for r in table] == [1.0, 1.2, 1.4, 1.6]
    assert all(r["k2"] < 0.764 for r in table)  # weaker jets: the fitted x_q coefficient drops
    after = json.loads(flexsort_here(capsys, "hil", "run", line, *short).stdout)
    assert after["sorting_accuracy"] > before["sorting_accuracy"] + 0.02


def test_trials_speed_option(tmp_path, capsys):
    out = tmp_path / "t.csv"
    p = flexsort_here(capsys, "hil", "trials", "paper", "--speed", "2.0", "--speed", "1.2", "--per-cell", "1",
                      "--out", out)
    assert p.returncode == 0, p.stderr
    assert {r["speed_mps"] for r in csv.DictReader(open(out, encoding="utf-8"))} == {"2.0", "1.2"}
    assert_user_error(flexsort_here(capsys, "hil", "trials", "paper", "--speed", "-1", "--out", out), "--speed")
    # eq. (4) holds below 2.8 m/s: one line naming the speed and the key
    assert_user_error(flexsort_here(capsys, "hil", "trials", "paper", "--speed", "3.0", "--out", out),
                      "3 m/s", "nozzles.angle_deg")


def test_compare_prints_the_three_strategies_beside_the_paper(capsys):
    p = flexsort_here(capsys, "hil", "compare", "paper", "--set", "sim.duration_s=5", "--no-progress")
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    for s, ref in (("nir-fixed", "0.8467 / 0.8058"), ("depth-fixed", "0.9356 / 0.8646"), ("flexible", "0.9578 / 0.9466")):
        assert any(line.startswith(s) and line.endswith(ref) for line in lines), (s, p.stdout)


def test_user_errors_are_one_line(capsys, tmp_path):
    assert_user_error(flexsort_here(capsys, "hil", "run", "no-such-scenario"), "no-such-scenario", "paper")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--set", "feeder.rate_per_lane_hz=-1"),
                      "feeder.rate_per_lane_hz")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--set", "host.strategy=magic"), "host.strategy")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--set", "bins.gangue_max_m=0.5"), "bins.gangue_max_m")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--config", "paper"), "SCENARIO")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--listen", "s7://127.0.0.1:0"), "--realtime")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--realtime", "--listen", "ftp://x"), "ftp")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--set", "feeder.rate_per_lane_hz=40",
                                    "--set", "sim.duration_s=1"), "feeder.rate_per_lane_hz")
    blocked = tmp_path / "file"
    blocked.write_text("x")
    assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--set", "sim.duration_s=1", "--report",
                                    blocked / "sub"), "report")
    bad = tmp_path / "bad.toml"
    bad.write_text('include = "%s"\n[plant]\njet_efficiency = 2.0\n' % (REPO_CONFIG / "scenarios" / "paper.toml"))
    assert_user_error(flexsort_here(capsys, "hil", "run", bad), "plant.jet_efficiency")
    assert_user_error(flexsort_here(capsys, "hil", "trials", "paper", "--out", tmp_path / "x.csv", "--per-cell", "0"),
                      "--per-cell")


def test_help_tells_what_to_type():
    p = flexsort("hil", "run", "--help")
    assert p.returncode == 0 and "flexsort hil run paper" in p.stdout and "--report" in p.stdout
