"""Line configuration: loading, typing of --set, load-time geometry checks, `flexsort config`."""
from __future__ import annotations

import json
import tomllib

import pytest

from tests.support.flexsort_cli import ROOT, assert_user_error, flexsort, flexsort_here
from foundation.errors import ConfigError
from foundation.config import DEFAULT_CONFIG, load_config, schema

SHIPPED_KEYS = {
    "belt": ["speed_mps", "lanes"],
    "encoder": ["pulses_per_m"],
    "geometry": ["camera_to_discharge_m", "nozzle_axis_below_belt_m", "nozzle_length_m",
                 "fall_height_m", "target_m"],
    "nozzles": ["angle_deg", "angle_base_deg", "angle_slope_deg_per_mps", "bore_m", "pressure_pa",
                "max_ports", "min_blow_s", "max_blow_s", "default_blow_s", "open_latency_s"],
    "material": ["gangue_density", "volume_factor", "max_size_m"],
    "model": ["k1", "k2", "b1"],
}


def test_line_toml_ships_every_design_key_with_its_default():
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    cfg = load_config()
    for section, names in SHIPPED_KEYS.items():
        for name in names:
            if name == "angle_deg":
                assert name not in data["nozzles"]  # unset: eq. (4) applies
                assert "# angle_deg" in DEFAULT_CONFIG.read_text()
                assert cfg.nozzles.angle_deg is None
                continue
            assert name in data[section], f"{section}.{name}"
    assert (cfg.nozzles.angle_base_deg, cfg.nozzles.angle_slope_deg_per_mps) == (30.0, 35.0)
    assert cfg.material.max_size_m == 0.3
    assert (cfg.model.k1, cfg.model.k2, cfg.model.b1) == (0.85, 0.764, 0.00487)
    # every line key in the file has the schema's default (the file documents the defaults)
    for key in schema().values():
        if key.name in data.get(key.section, {}):
            assert data[key.section][key.name] == key.default, key.path


def test_set_is_typed_by_the_key():
    cfg = load_config(None, ["belt.lanes=3", "belt.speed_mps=2", "nozzles.angle_deg=45",
                             "geometry.target_m=1.2"])
    assert cfg.belt.lanes == 3 and isinstance(cfg.belt.lanes, int)
    assert cfg.belt.speed_mps == 2.0 and isinstance(cfg.belt.speed_mps, float)
    assert cfg.nozzles.angle_deg == 45.0
    assert load_config(None, ["nozzles.angle_deg=none"]).nozzles.angle_deg is None


@pytest.mark.parametrize("item,words", [
    ("belt.lanes=2.5", ["belt.lanes", "integer"]),
    ("belt.speed_mps=fast", ["belt.speed_mps", "number"]),
    ("belt.speed_mps=-1", ["belt.speed_mps", "> 0"]),
    ("belt.speed_mps=nan", ["belt.speed_mps", "finite"]),
    ("belt.nosuch=1", ["belt.nosuch", "unknown key"]),
    ("belt.speed_mps", ["belt.speed_mps", "section.key=value"]),
])
def test_bad_set_values(item, words):
    with pytest.raises(ConfigError) as e:
        load_config(None, [item])
    for w in words:
        assert w in str(e.value)


@pytest.mark.parametrize("sets,key", [
    # θ = 44°, l = 0.18 m: h0 = 0.1 − 0.18·sin 44° = −0.025 m at h_g = 0
    (["geometry.nozzle_axis_below_belt_m=0.1"], "geometry.nozzle_axis_below_belt_m"),
    # the unblown throw at h_g = 0 is x_r = 0.5164 m (worked in test_model.py)
    (["geometry.target_m=0.5"], "geometry.target_m"),
    # at 2.4 m/s the unblown throw (0.8586 m) passes the default target 0.85 m
    (["belt.speed_mps=2.4"], "geometry.target_m"),
    (["belt.speed_mps=2.9"], "belt.speed_mps"),  # outside eq. (4), no fixed angle
    (["nozzles.max_ports=30"], "nozzles.max_ports"),
    (["nozzles.min_blow_s=0.2"], "nozzles.max_blow_s"),
])
def test_geometry_checks_at_load(sets, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(None, sets)


def test_geometry_boundaries_by_hand():
    # h0 = h_q − 0.18·sin 44° = h_q − 0.1250385 at h_g = 0: just above passes, just below fails
    assert load_config(None, ["geometry.nozzle_axis_below_belt_m=0.1251", "geometry.target_m=0.6"])
    with pytest.raises(ConfigError, match="nozzle_axis_below_belt_m"):
        load_config(None, ["geometry.nozzle_axis_below_belt_m=0.1250"])
    assert load_config(None, ["geometry.target_m=0.5165"])
    with pytest.raises(ConfigError, match="target_m"):
        load_config(None, ["geometry.target_m=0.5164"])


def test_high_speed_works_with_a_raised_target():
    cfg = load_config(None, ["belt.speed_mps=2.6", "geometry.target_m=1.2"])
    assert cfg.belt.speed_mps == 2.6


# -- over the command line ---------------------------------------------------------------------

def test_bad_file_not_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[belt\nspeed_mps = 1\n")
    assert_user_error(flexsort("config", "show", "--config", p), "bad.toml", "not valid TOML")


def test_missing_file(tmp_path):
    assert_user_error(flexsort("plan", "--config", tmp_path / "none.toml", stdin=""),
                      "none.toml", "no such config file")


def test_unknown_key_in_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("[belt]\nspeed_mps = 1.4\nsped_mps = 1.5\n")
    assert_user_error(flexsort("config", "show", "--config", p), "belt.sped_mps", "unknown key")


def test_unknown_section_in_file(tmp_path, capsys):
    p = tmp_path / "x.toml"
    p.write_text("[bealt]\nspeed_mps = 1.4\n")
    assert_user_error(flexsort_here(capsys, "config", "show", "--config", p), "bealt.speed_mps", "unknown key")


def test_wrong_type_in_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('[belt]\nspeed_mps = "fast"\n')
    assert_user_error(flexsort("config", "show", "--config", p), "belt.speed_mps", "number")
    p.write_text("[nozzles]\nmax_ports = 2.5\n")
    assert_user_error(flexsort("plan", "--config", p, stdin=""), "nozzles.max_ports", "integer")


@pytest.mark.parametrize("item,key", [
    ("geometry.nozzle_axis_below_belt_m=0.1", "geometry.nozzle_axis_below_belt_m"),
    ("geometry.target_m=0.5", "geometry.target_m"),
    ("belt.lanes=two", "belt.lanes"),
])
def test_bad_config_on_the_command_line(item, key, capsys):
    # each command that reads the config reports it the same way; one over a real process
    assert_user_error(flexsort("plan", "--set", item, stdin=""), key)
    for cmd in (["config", "show"], ["angle"]):
        assert_user_error(flexsort_here(capsys, *cmd, "--set", item), key)


def test_config_show_json_is_the_effective_configuration():
    proc = flexsort("config", "show", "--json", "--set", "belt.speed_mps=2.2",
                    "--set", "geometry.target_m=1.2", "--set", "belt.lanes=6")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["belt"]["speed_mps"] == 2.2 and data["belt"]["lanes"] == 6
    assert data["geometry"]["target_m"] == 1.2
    assert data["nozzles"]["angle_deg"] is None
    assert data["model"] == {"k1": 0.85, "k2": 0.764, "b1": 0.00487, "x0_offset_m": 0.0, "compensation": []}


def test_config_show_text_loads_back(tmp_path):
    proc = flexsort("config", "show", "--set", "belt.speed_mps=1.6", "--set", "nozzles.angle_deg=40")
    assert proc.returncode == 0, proc.stderr
    p = tmp_path / "shown.toml"
    p.write_text(proc.stdout)
    assert json.loads(flexsort("config", "show", "--json", "--config", p).stdout) == \
        json.loads(flexsort("config", "show", "--json", "--set", "belt.speed_mps=1.6",
                            "--set", "nozzles.angle_deg=40").stdout)


def test_include_and_override(tmp_path):
    p = tmp_path / "fast.toml"
    p.write_text(f'include = "{ROOT / "config" / "line.toml"}"\n[belt]\nspeed_mps = 2.0\n'
                 "[geometry]\ntarget_m = 1.0\n")
    cfg = load_config(p)
    assert cfg.belt.speed_mps == 2.0 and cfg.geometry.target_m == 1.0
    assert cfg.encoder.pulses_per_m == 10000.0


def test_with_values_refuses_an_unknown_key():
    cfg = load_config()
    assert cfg.with_values({"belt.speed_mps": 1.6}).belt.speed_mps == 1.6
    with pytest.raises(ConfigError, match=r"belt\.speed: unknown key"):
        cfg.with_values({"belt.speed": 1.6})  # a typo used to be dropped silently
