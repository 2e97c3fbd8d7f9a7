"""The OpenPLC target against the real OpenPLC v3 runtime (shared/tools/openplc, skipped with the
reason when absent): `plc export --lang openplc` compiles with plain iec2c, runs in the runtime,
and plans downloaded by `flexsort plc download --wait` over Modbus TCP fire at their pulse, each
with one fire-log record, while the host writes nothing outside its own registers. The program's
clock and simulated encoder count scans, so in encoder terms a late wake-up of the runtime shows
no jitter: a blow opens at the first scan at or past its pulse."""
from __future__ import annotations

import json
import socket

import pytest

from flexsort_cli import flexsort
from foundation.config import load_config
from plc_logic.codec import wrap_i32
from plc_logic.function_block import FBParams
from plc_logic.generate import FILES, GENERATED, OPENPLC_PROFILE, openplc
from plc_logic.layout import HOST, Layout
from plc_tools import ModbusWrites, build_matiec, iec2c, openplc_runtime, stop, tool

PROFILE = str(OPENPLC_PROFILE)
CFG = load_config(OPENPLC_PROFILE).with_values({"plc.simulate_encoder": True})
LAYOUT = Layout.from_config(CFG)
BASE = 1024  # %MW0 = holding register 1024
RATE = CFG.belt.speed_mps * CFG.encoder.pulses_per_m  # pulses/s of the simulated encoder


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_export_writes_the_openplc_program_and_it_compiles_with_plain_iec2c(tmp_path):
    proc = flexsort("plc", "export", "--config", PROFILE, "--set", "plc.simulate_encoder=true",
                    "--lang", "openplc", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / FILES["openplc"]).read_text()
    assert text == openplc(LAYOUT, FBParams.from_config(CFG))
    assert text.count(" AT %MW") == LAYOUT.size // 2 and "CONFIGURATION Config0" in text
    matiec = build_matiec()
    for source in (tmp_path / FILES["openplc"], GENERATED / FILES["openplc"]):
        out = iec2c(matiec, source, tmp_path / source.parent.name)
        assert out.returncode == 0, out.stdout + out.stderr
        assert (tmp_path / source.parent.name / "Config0.c").exists()


def test_a_data_block_too_big_for_openplc_is_a_configuration_error(tmp_path):
    proc = flexsort("plc", "export", "--lang", "openplc", "--out", tmp_path)  # config/line.toml: 6920 words
    assert proc.returncode == 2 and "config/profiles/openplc.toml" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


@pytest.fixture(scope="module")
def runtime(tmp_path_factory):
    tool("openplc")
    work = tmp_path_factory.mktemp("openplc")
    program = work / FILES["openplc"]
    program.write_text(openplc(LAYOUT, FBParams.from_config(CFG)))
    port = _free_port()
    proc = openplc_runtime(program, port, work / "run.log")
    relay = ModbusWrites(("127.0.0.1", port))
    try:
        yield f"modbus+tcp://127.0.0.1:{relay.port}?base={BASE}", relay
    finally:
        relay.close()
        stop(proc)


def test_plans_downloaded_over_modbus_fire_at_their_pulse_in_the_runtime(runtime, tmp_path):
    url, relay = runtime
    status = flexsort("plc", "status", "--config", PROFILE, "--plc", url, "--json")
    assert status.returncode == 0, status.stderr
    head = json.loads(status.stdout)["header"]
    enc = head["encoder"]
    assert head["plc_heartbeat"] > 0 and enc > 0  # scanning, the simulated encoder runs
    lead = int(6.0 * RATE)  # the download starts a Python process: keep the first plan well ahead
    plans = [{"id": f"g{k}", "lane": k % LAYOUT.lanes, "fire_pulse": wrap_i32(enc + lead + int(0.03 * RATE) * k),
              "port_mask": (0x80000001 >> (k % 3)) | (1 << (k % 24)), "blow_s": 0.005 + 0.001 * (k % 7)}
             for k in range(LAYOUT.ring_capacity + LAYOUT.pending_capacity - 2)]  # all in the PLC at once
    path = tmp_path / "plans.jsonl"
    path.write_text("".join(json.dumps(p) + "\n" for p in plans))
    relay.registers.clear()
    proc = flexsort("plc", "download", "--config", PROFILE, "--plc", url, "--wait", "--wait-timeout", "30", path,
                    timeout=90)
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stdout.splitlines()]
    assert sorted(r["id"] for r in records) == sorted(p["id"] for p in plans)  # one record each
    by_id = {p["id"]: p for p in plans}
    per_scan = RATE * CFG.plc.scan_s  # the simulated encoder advances exactly this much a scan
    for r in records:
        p = by_id[r["id"]]
        assert r["outcome"] == "fired", r
        assert r["fire_pulse"] == p["fire_pulse"] and r["port_mask"] == p["port_mask"] and r["lane"] == p["lane"]
        assert 0 <= wrap_i32(r["on_pulse"] - p["fire_pulse"]) < per_scan, r  # the first scan at its pulse
        dur = round(p["blow_s"] * 1e6)
        assert dur <= r["duration_us"] < dur + 1000, r  # the clock counts scans
    host = {BASE + w for a, b in LAYOUT.owned_ranges(HOST) for w in range(a // 2, b // 2)}
    assert relay.registers and relay.registers <= host, sorted(relay.registers - host)[:10]
    assert not relay.coils
