"""`flexsort calibrate`: eqs. (29)-(31), eq. (4) by least squares, --write, bad CSVs."""
from __future__ import annotations

import json
import shutil
import tomllib

import pytest

from flexsort_cli import ROOT, assert_user_error, flexsort, flexsort_here
from host.calibrate import CalibrationError, fit_compensation, read_columns, update_section
from foundation.config import load_config

# Three trials, worked by hand:
#   C/A = 0.30/0.36 = 0.833333, 0.34/0.40 = 0.85, 0.27/0.30 = 0.9   → k1 = 2.583333/3 = 0.8611111
#   D/B = 0.40/0.50 = 0.8,      0.30/0.40 = 0.75, 0.42/0.60 = 0.7   → k2 = 2.25/3 = 0.75
#   f − k1·A − k2·B = 0.71 − 0.31 − 0.375 = 0.025
#                     0.65 − 0.3444444 − 0.3 = 0.0055556
#                     0.78 − 0.2583333 − 0.45 = 0.0716667       → b1 = 0.1022222/3 = 0.0340741
TRIALS = """n,speed_mps,posture,theory_x0_m,theory_xq_m,actual_x0_m,actual_xq_m,actual_x_m
1,1.4,flat,0.36,0.50,0.30,0.40,0.71
2,1.4,oblate,0.40,0.40,0.34,0.30,0.65
3,1.6,vertical,0.30,0.60,0.27,0.42,0.78
"""
HAND = {"k1": 0.8611111, "k2": 0.75, "b1": 0.0340741}
TABLE2 = "/work/shared/paper/table2_angles.csv"


@pytest.fixture
def trials(tmp_path):
    p = tmp_path / "trials.csv"
    p.write_text(TRIALS)
    return p


def test_eqs_29_to_31_by_hand(trials):
    proc = flexsort("calibrate", trials, "--pooled")
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert list(got) == ["k1", "k2", "b1", "x0_offset_m"]  # the paper's eq. (29): no offset
    assert got == pytest.approx(HAND | {"x0_offset_m": 0.0}, rel=1e-6)


def test_several_speeds_fit_one_row_each(trials):
    # 1.4 m/s: trials 1, 2 → k1 = (0.833333 + 0.85)/2, k2 = (0.8 + 0.75)/2, b1 = (0.025 + b)/2 with
    # b = 0.65 − k1·0.40 − k2·0.40; 1.6 m/s: trial 3 alone → k1 = 0.9, k2 = 0.7, b1 = 0.78 − 0.27 − 0.42
    proc = flexsort("calibrate", trials)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)["compensation"]
    k1, k2 = (0.8333333 + 0.85) / 2, 0.775
    b1 = ((0.71 - k1 * 0.36 - k2 * 0.50) + (0.65 - k1 * 0.40 - k2 * 0.40)) / 2
    # (two and one trials: too few for the least-squares offset, so the ratios of eq. (29))
    assert rows == [pytest.approx({"speed_mps": 1.4, "k1": k1, "k2": k2, "b1": b1, "x0_offset_m": 0}, rel=1e-6),
                    pytest.approx({"speed_mps": 1.6, "k1": 0.9, "k2": 0.7, "b1": 0.09, "x0_offset_m": 0}, rel=1e-6)]


def test_fit_reproduces_known_coefficients():
    # trials made with k1 = 0.85, k2 = 0.764, b1 = 0.00487 exactly: the fit gives them back
    import numpy as np

    A = np.array([0.30, 0.35, 0.42, 0.38])
    B = np.array([0.40, 0.55, 0.61, 0.70])
    fit = fit_compensation(A, B, 0.85 * A, 0.764 * B, 0.85 * A + 0.764 * B + 0.00487)
    assert fit == pytest.approx({"k1": 0.85, "k2": 0.764, "b1": 0.00487, "x0_offset_m": 0.0}, rel=1e-12)
    # beyond the paper: an entry into the jet that does not scale with x0 is an offset, found exactly
    aff = fit_compensation(A, B, 0.4 * A + 0.2, 0.764 * B, 0.4 * A + 0.2 + 0.764 * B + 0.00487, affine=True)
    assert aff == pytest.approx({"k1": 0.4, "k2": 0.764, "b1": 0.00487, "x0_offset_m": 0.2}, rel=1e-9)


def test_angles_table2_actual_row_gives_eq4():
    proc = flexsort("calibrate", "--angles", TABLE2, "--angle-column", "actual_angle_deg")
    assert proc.returncode == 0, proc.stderr
    # mean v = 1.3, mean θ = 40; Σ(v−1.3)(θ−40) = 7.0, Σ(v−1.3)² = 0.2 → slope 35, θ(1) = 29.5
    assert json.loads(proc.stdout) == pytest.approx(
        {"angle_base_deg": 29.5, "angle_slope_deg_per_mps": 35.0}, rel=1e-9)


def test_angles_theoretical_row_and_default_columns(tmp_path):
    # theoretical row 27/34/41/49: Σ(v−1.3)(θ−37.75) = 7.3 → slope 36.5, θ(1) = 37.75 − 10.95 = 26.8
    p = tmp_path / "a.csv"
    p.write_text("speed_mps,angle_deg\n1.0,27\n1.2,34\n1.4,41\n1.6,49\n")
    got = json.loads(flexsort("calibrate", "--angles", p).stdout)
    assert got == pytest.approx({"angle_base_deg": 26.8, "angle_slope_deg_per_mps": 36.5}, rel=1e-9)


def test_angles_missing_default_column_says_how_to_choose():
    line = assert_user_error(flexsort("calibrate", "--angles", TABLE2), "angle_deg", "--angle-column")
    assert "actual_angle_deg" in line  # the header's columns are listed


def test_write_preserves_the_rest_of_the_file(tmp_path, trials):
    cfg = tmp_path / "line.toml"
    shutil.copy(ROOT / "config" / "line.toml", cfg)
    before = cfg.read_text().splitlines()
    proc = flexsort("calibrate", trials, "--pooled", "--write", cfg)
    assert proc.returncode == 0, proc.stderr
    after = cfg.read_text().splitlines()
    assert len(after) == len(before)
    changed = [(b, a) for b, a in zip(before, after) if b != a]
    assert [b.split("=")[0].strip() for b, _ in changed] == ["k1", "k2", "b1"]
    for b, a in changed:  # same key, new value, same trailing comment
        assert a.split("#")[1] == b.split("#")[1]
    loaded = load_config(cfg)
    assert loaded.model.k1 == pytest.approx(HAND["k1"], rel=1e-6)
    assert loaded.model.b1 == pytest.approx(HAND["b1"], rel=1e-6)
    assert loaded.as_dict()["nozzles"] == load_config().as_dict()["nozzles"]


def test_write_angles_into_nozzles(tmp_path):
    cfg = tmp_path / "line.toml"
    shutil.copy(ROOT / "config" / "line.toml", cfg)
    proc = flexsort("calibrate", "--angles", TABLE2, "--angle-column", "actual_angle_deg", "--write", cfg)
    assert proc.returncode == 0, proc.stderr
    n = load_config(cfg).nozzles
    assert (n.angle_base_deg, n.angle_slope_deg_per_mps) == (29.5, 35.0)
    assert "# angle_deg = 45.0" in cfg.read_text()  # the commented-out key stays a comment


def test_write_creates_a_file_or_a_section(tmp_path, trials):
    new = tmp_path / "new.toml"
    assert flexsort("calibrate", trials, "--pooled", "--write", new).returncode == 0
    assert tomllib.loads(new.read_text())["model"] == pytest.approx(HAND | {"x0_offset_m": 0.0}, rel=1e-6)
    other = tmp_path / "other.toml"
    other.write_text("# my line\n[belt]\nspeed_mps = 1.2  # slow\n")
    assert flexsort("calibrate", trials, "--pooled", "--write", other).returncode == 0
    text = other.read_text()
    assert text.startswith("# my line\n[belt]\nspeed_mps = 1.2  # slow\n")
    data = tomllib.loads(text)
    assert data["belt"] == {"speed_mps": 1.2}
    assert data["model"] == pytest.approx(HAND | {"x0_offset_m": 0.0}, rel=1e-6)


def test_update_section_inserts_missing_keys_inside_the_section():
    text = "[model]\nk2 = 0.7 # kept\n\n[plc]\nscan_s = 0.001\n"
    new = update_section(text, "model", {"k1": 0.9, "k2": 0.8, "b1": 0.001})
    assert new == "[model]\nk2 = 0.8 # kept\nk1 = 0.9\nb1 = 0.001\n\n[plc]\nscan_s = 0.001\n"


def test_write_refuses_a_fit_the_config_rejects(tmp_path):
    # a negative actual throw gives k1 < 0, which model.k1 does not accept: the file stays
    bad = tmp_path / "t.csv"
    bad.write_text(TRIALS.replace("0.36,0.50,0.30", "0.36,0.50,-3.0"))
    cfg = tmp_path / "line.toml"
    shutil.copy(ROOT / "config" / "line.toml", cfg)
    before = cfg.read_text()
    line = assert_user_error(flexsort("calibrate", bad, "--pooled", "--write", cfg), "model.k1", "unchanged")
    assert str(tmp_path / ".line") not in line  # names the real file, not the temporary one
    assert cfg.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["line.toml", "t.csv"]  # no temporary left


def test_write_into_a_missing_folder_is_one_line(tmp_path, trials, capsys):
    target = tmp_path / "no-such-folder" / "line.toml"
    assert_user_error(flexsort_here(capsys, "calibrate", trials, "--write", target), str(target), "cannot write")
    assert not target.parent.exists()


def test_write_refuses_a_file_that_is_not_toml(tmp_path, trials):
    cfg = tmp_path / "broken.toml"
    cfg.write_text("[model\nk1 = 1\n")
    assert_user_error(flexsort("calibrate", trials, "--pooled", "--write", cfg), "broken.toml", "TOML")
    assert cfg.read_text() == "[model\nk1 = 1\n"


HEADER = "theory_x0_m,theory_xq_m,actual_x0_m,actual_xq_m,actual_x_m\n"


@pytest.mark.parametrize("content,words", [
    ("theory_x0_m,theory_xq_m,actual_x0_m,actual_xq_m\n1,1,1,1\n", ["missing column", "actual_x_m"]),
    (HEADER + "0.3,0.4,0.3,abc,0.7\n", ["line 2", "actual_xq_m", "abc", "not a number"]),
    (HEADER + "0.3,0.4,0.3,0.3,0.7\n0.3,0.4,nan,0.3,0.7\n", ["line 3", "actual_x0_m", "not finite"]),
    (HEADER + "0.3,0.4,0.3,0.3,inf\n", ["line 2", "actual_x_m", "not finite"]),
    (HEADER + "0,0.4,0.3,0.3,0.7\n", ["line 2", "theory_x0_m", "> 0"]),
    (HEADER + "0.3,,0.3,0.3,0.7\n", ["line 2", "theory_xq_m", "not a number"]),
    (HEADER + "0.3,0.4,0.3\n", ["line 2", "3 fields"]),
    (HEADER, ["no data"]),
    ("", ["empty"]),
])
def test_bad_trials_csv_is_one_line_exit_2(tmp_path, capsys, content, words):
    p = tmp_path / "trials.csv"
    p.write_text(content)
    assert_user_error(flexsort_here(capsys, "calibrate", p), "trials.csv", *words)


def test_bad_csv_over_a_subprocess(tmp_path):
    p = tmp_path / "trials.csv"
    p.write_text(HEADER + "0.3,0.4,0.3,abc,0.7\n")
    assert_user_error(flexsort("calibrate", p), "trials.csv", "line 2", "actual_xq_m")


def test_bad_angles_csv(tmp_path, capsys):
    p = tmp_path / "a.csv"
    p.write_text("speed_mps,angle_deg\n1.4,40\n1.4,41\n")
    assert_user_error(flexsort_here(capsys, "calibrate", "--angles", p), "two or more different belt speeds")
    p.write_text("speed_mps,angle_deg\n1.4,40\n-1,41\n")
    assert_user_error(flexsort_here(capsys, "calibrate", "--angles", p), "line 3", "speed_mps", "> 0")


def test_usage_errors(tmp_path, trials, capsys):
    assert_user_error(flexsort("calibrate"), "TRIALS.csv", "--angles")
    assert_user_error(flexsort_here(capsys, "calibrate", trials, "--angles", TABLE2), "either")
    assert_user_error(flexsort_here(capsys, "calibrate", tmp_path / "none.csv"), "none.csv", "no such file")


def test_read_columns_ignores_other_columns_and_a_bom(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("\ufeffspeed, note ,angle_deg\n1.0,first,30\n\n1.5,\"a, b\",47\n", encoding="utf-8")
    cols = read_columns(p, ("speed", "angle_deg"))
    assert cols["speed"].tolist() == [1.0, 1.5] and cols["angle_deg"].tolist() == [30.0, 47.0]
    with pytest.raises(CalibrationError, match="missing column 'nope'"):
        read_columns(p, ("nope",))


def test_write_per_speed_table_then_scalars(tmp_path, trials):
    # a scenario including another: the table goes in as [[model.compensation]] and the planner
    # reads it at its speed; writing scalars later removes it again (and masks an included one)
    base = tmp_path / "base.toml"
    base.write_text(f'include = "{ROOT / "config" / "line.toml"}"\n')
    line = tmp_path / "line.toml"
    line.write_text('include = "base.toml"\n# my line\n[belt]\nspeed_mps = 1.5\n')
    proc = flexsort("calibrate", trials, "--write", line)
    assert proc.returncode == 0, proc.stderr
    text = line.read_text()
    assert text.startswith('include = "base.toml"\n# my line\n[belt]\nspeed_mps = 1.5\n')
    assert text.count("[[model.compensation]]") == 2
    cfg = load_config(line)
    from host.model import Model

    rows = json.loads(proc.stdout)["compensation"]
    m = Model(cfg)  # 1.5 m/s: halfway between the rows of 1.4 and 1.6
    assert m.k1 == pytest.approx((rows[0]["k1"] + rows[1]["k1"]) / 2)
    assert m.b1 == pytest.approx((rows[0]["b1"] + rows[1]["b1"]) / 2)
    assert Model(cfg, 2.5).k2 == pytest.approx(rows[1]["k2"])  # held beyond the last row
    # moving the table into the included file, then writing scalars into the scenario
    base.write_text(base.read_text() + text[text.index("[[model.compensation]]"):])
    line.write_text('include = "base.toml"\n[belt]\nspeed_mps = 1.5\n')
    assert load_config(line).model.compensation
    assert flexsort("calibrate", trials, "--pooled", "--write", line).returncode == 0
    cfg = load_config(line)
    assert cfg.model.compensation == () and Model(cfg).k1 == pytest.approx(HAND["k1"], rel=1e-6)


def test_bad_compensation_table_is_one_line(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[[model.compensation]]\nspeed_mps = 1.4\nk1 = 0.9\nk2 = 0.6\n")
    with pytest.raises(Exception, match=r"model.compensation\[0\]: missing b1"):
        load_config(p)
    line = assert_user_error(flexsort("config", "show", "--set", "model.compensation=[{speed_mps = 1, k1 = 1}"),
                             "model.compensation")
    assert "TOML" in line
