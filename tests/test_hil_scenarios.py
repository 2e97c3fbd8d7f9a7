"""Every shipped scenario (config/scenarios/*.toml), run short, against its figure in README
"Scenarios and figures" (parsed from the README table, so the two cannot drift apart), plus the
independent audit (tests/support/audit_pieces.py) of a `--report` and the CLI's commissioning loop."""
from __future__ import annotations

import json
import re

import pytest

from tests.support.audit_pieces import audit
from tests.support.flexsort_cli import ROOT, flexsort
from foundation.config import REPO_CONFIG, load_config
from hil.harness import run
from hil.metrics import metrics

# the faults scenario is judged by its fates, not by sorting figures: tests/test_hil_faults.py
OWN_TESTS = {"faults"}
SCENARIOS = sorted(p.stem for p in (REPO_CONFIG / "scenarios").glob("*.toml") if p.stem not in OWN_TESTS)
SHORT_S = 80  # simulated seconds of feed: ~190 gangue; README's figures are 200 s runs
# a short run's sorting figures scatter around the 200 s ones: ~190 gangue give a binomial 1 sigma
# of 0.010 at 0.98; the tolerance is about three of them
TOLERANCE = 0.03


def readme_figures() -> dict[str, dict]:
    """README's table of `flexsort hil run SCENARIO`: scenario -> performance, accuracy, late plans."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("### Scenarios and figures"):]
    section = section[:section.index("\n### ", 5)]
    out = {}
    for m in re.finditer(r"^\| `([\w.-]+)` \|[^|]*\| (0\.\d+) \| (0\.\d+|1\.000) \| (\d+) \|", section, re.M):
        out[m.group(1)] = {"performance": float(m.group(2)), "accuracy": float(m.group(3)), "late": int(m.group(4))}
    return out


FIGURES = readme_figures()


def test_every_scenario_has_a_readme_figure():
    assert set(FIGURES) - OWN_TESTS == set(SCENARIOS)  # faults has its row too, judged by its own tests


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_against_its_readme_figure(name):
    path = REPO_CONFIG / "scenarios" / f"{name}.toml"
    short = min(SHORT_S, load_config(path).sim.duration_s)  # host-stall, faults: their own 40 s, 21 s
    cfg = load_config(path, [f"sim.duration_s={short}"])
    m = metrics(run(cfg, name, progress=False))
    want = FIGURES[name]
    assert m["gangue"] > 40
    assert m["sorting_performance"] == pytest.approx(want["performance"], abs=TOLERANCE), m
    assert m["sorting_accuracy"] == pytest.approx(want["accuracy"], abs=TOLERANCE), m
    assert m["late_plans"] == want["late"]
    matched = (cfg.nozzles.open_latency_s, cfg.nozzles.close_latency_s) == \
        (cfg.valves.open_latency_s, cfg.valves.close_latency_s)
    if matched:  # the planner knows its valves: onsets within the floor, air on for the planned time
        assert m["blow_onset_error_mm"]["max"] <= m["blow_onset_floor_mm"]
        assert abs(m["air_time_error_ms"]["mean"]) <= 0.25
    else:  # latency-mismatch: a slower valve than planned shows as a late onset and short air
        assert m["blow_onset_bias_mm"] > 0.5 and m["air_time_error_ms"]["mean"] < -0.25


def test_paper_keeps_table5_order_and_its_figures():
    rows = {}
    for s in ("nir-fixed", "depth-fixed", "flexible"):
        cfg = load_config(REPO_CONFIG / "scenarios" / "paper.toml", [f"host.strategy={s}"])
        rows[s] = metrics(run(cfg, "paper", progress=False))
    n, d, f = rows["nir-fixed"], rows["depth-fixed"], rows["flexible"]
    assert n["sorting_performance"] < d["sorting_performance"] < f["sorting_performance"]
    assert n["sorting_accuracy"] < d["sorting_accuracy"] < f["sorting_accuracy"]
    assert f["sorting_performance"] >= 0.98 and f["sorting_accuracy"] >= 0.97


def test_independent_audit_of_a_report(tmp_path):
    out = tmp_path / "rep"
    proc = flexsort("hil", "run", "paper", "--set", "sim.duration_s=40", "--report", out, "--no-progress")
    assert proc.returncode == 0, proc.stderr
    a = audit(out)
    assert a["bookkeeping"] == [] and a["free_flight"] == [] and a["impulse"] == [] and a["timing"] == []
    assert a["free_pieces"] > 100 and a["blows"] > 50
    assert a["free_flight_worst_mm"] <= 2.0 and a["impulse_worst_ratio"] <= 1 + 1e-6
    # the audit is not blind: a piece given more Δv than its blow could deliver is caught
    rows = (out / "pieces.csv").read_text().splitlines()
    head = rows[0].split(",")
    k = next(i for i, r in enumerate(rows[1:], 1) if r.split(",")[head.index("hit")] == "1")
    cells = rows[k].split(",")
    cells[head.index("jet_dv_mps")] = "40.000000"
    cells[head.index("landing_m")] = "9.9"
    rows[k] = ",".join(cells)
    (out / "pieces.csv").write_text("\n".join(rows) + "\n")
    b = audit(out)
    assert b["impulse"] and b["bookkeeping"]


def test_commissioning_loop_through_the_cli(tmp_path):
    """README "Calibration loop" on the 2.5 m/s line: trials at its speed, calibrate --write, run;
    `hil run FILE` and `plan --config FILE` both use what was written."""
    line = tmp_path / "line.toml"
    scenario = REPO_CONFIG / "scenarios" / "belt-2.5.toml"
    line.write_text(f'include = "{scenario}"\n[sim]\nduration_s = {SHORT_S}\n')
    before = json.loads(flexsort("hil", "run", line, "--json", "--no-progress").stdout)
    trials = tmp_path / "t.csv"
    assert flexsort("hil", "trials", line, "--speed", "2.5", "--per-cell", "4", "--out", trials).returncode == 0
    proc = flexsort("calibrate", trials, "--write", line)
    assert proc.returncode == 0, proc.stderr
    fit = json.loads(proc.stdout)
    assert set(fit) == {"k1", "k2", "b1", "x0_offset_m"}
    assert load_config(line).model.x0_offset_m == fit["x0_offset_m"]
    after = json.loads(flexsort("hil", "run", line, "--json", "--no-progress").stdout)
    assert after["sorting_performance"] >= before["sorting_performance"] + 0.05
    assert after["sorting_performance"] >= 0.97 and after["sorting_accuracy"] >= 0.95
    assert after["late_plans"] == 0
    # the planner uses the file: `plan --config` fires the same gangue elsewhere than before
    det = '{"id": 1, "lane": 0, "class": "gangue", "a_m": 0.08, "b_m": 0.08, "h_m": 0.05, "x_m": 0.0, "encoder": 0}\n'
    new = json.loads(flexsort("plan", "--config", line, stdin=det).stdout)
    old = json.loads(flexsort("plan", "--config", scenario, stdin=det).stdout)
    assert abs(new["fire_pulse"] - old["fire_pulse"]) > 100  # > 1 cm of belt


def _nir_only_gangue(report) -> tuple[int, int]:
    """(gangue planned from NIR alone, all gangue) of a `--report` DIR's pieces.csv."""
    rows = (report / "pieces.csv").read_text().splitlines()
    head = rows[0].split(",")
    cls, src = head.index("class"), head.index("plan_from")
    gangue = [r.split(",") for r in rows[1:] if r.split(",")[cls] == "gangue"]
    return sum(g[src] == "fused nir-only" for g in gangue), len(gangue)


def test_slow_nir_is_followed_by_the_fuser(tmp_path):
    """README "A slow NIR camera": at 2.3 m/s with a 150 ms NIR the default fusion.nir_wait_m is
    too short, but the fuser lengthens its wait to the lag it sees: about as few nir-only plans as
    with the README's wait set by hand (only the first pieces, before the lag is known, may miss)."""
    line = tmp_path / "line.toml"
    scenario = REPO_CONFIG / "scenarios" / "belt-2.2.toml"
    line.write_text(f'include = "{scenario}"\n[sim]\nduration_s = 40\n[belt]\nspeed_mps = 2.3\n'
                    '[vision]\nlatency_s = 0.15\n')
    cfg = load_config(line)
    v = cfg.vision
    wait = cfg.belt.speed_mps * (v.latency_s - v.depth_latency_s + 2 * v.latency_jitter_s + v.frame_s)
    counts = {}
    for name, extra in (("default", ()), ("wait", ("--set", f"fusion.nir_wait_m={wait:.4f}"))):
        out = tmp_path / name
        proc = flexsort("hil", "run", line, "--report", out, "--no-progress", *extra)
        assert proc.returncode == 0, proc.stderr
        counts[name] = _nir_only_gangue(out)
    (alone, gangue), (alone_w, gangue_w) = counts["default"], counts["wait"]
    assert gangue == gangue_w > 50
    assert cfg.fusion.nir_wait_m < wait  # the configured wait alone would give depth pieces up
    assert alone_w <= 0.02 * gangue
    assert alone <= 0.02 * gangue + 2
