"""End to end: `flexsort plc emulate` (the soft PLC) driven by the host's download and by a bare
S7 client that knows nothing but `flexsort plc layout --json`."""
from __future__ import annotations

import json
import signal
import struct
import subprocess
import time
from contextlib import contextmanager

import snap7

from flexsort_cli import COMMAND, ROOT, flexsort
from foundation.config import load_config
from host.download import Downloader
from host.transport import open_transport
from plc_logic.layout import S7_TYPES, Layout
from support.pty_link import PtyLink

CFG = load_config()
LAYOUT = Layout.from_config(CFG)
DOC = LAYOUT.to_json()
FIELDS = {f["name"]: f for f in DOC["fields"]}
RATE = CFG.belt.speed_mps * CFG.encoder.pulses_per_m  # pulses/s
PER_SCAN = RATE * CFG.plc.scan_s


@contextmanager
def emulator(listen: str, *args: str):
    proc = subprocess.Popen(COMMAND + ["plc", "emulate", "--listen", listen, "--duration", "30", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    line = proc.stderr.readline()
    assert "listening on " in line, line + proc.stderr.read()
    out = {"url": line.split("listening on ", 1)[1].strip()}
    try:
        yield out
    finally:
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=10)
        out["stdout"], out["stderr"], out["rc"] = stdout, line + stderr, proc.returncode


class BareS7:
    """An S7 client using only the layout JSON: field offsets, types, big-endian."""

    def __init__(self, url: str):
        host, rest = url[len("s7://"):].split("?")
        ip, port = host.split(":")
        self.db = int(dict(kv.split("=") for kv in rest.split("&"))["db"])
        self.c = snap7.Client()
        self.c.connect(ip, 0, 1, int(port))

    def get(self, name: str) -> int:
        f = FIELDS[name]
        return struct.unpack(">" + S7_TYPES[f["type"]][1], self.c.db_read(self.db, f["offset"], f["size"]))[0]

    def put(self, name: str, value: int) -> None:
        f = FIELDS[name]
        self.c.db_write(self.db, f["offset"], bytearray(struct.pack(">" + S7_TYPES[f["type"]][1], value)))

    def write_entry(self, index: int, **values: int) -> None:
        ring = DOC["plan_ring"]
        data = bytearray(ring["stride"])
        for f in ring["fields"]:
            struct.pack_into(">" + S7_TYPES[f["type"]][1], data, f["offset"], values.get(f["name"], 0))
        self.c.db_write(self.db, ring["offset"] + (index % ring["capacity"]) * ring["stride"], data)

    def records(self) -> list[dict]:
        log = DOC["fire_log"]
        n = self.get("fire_index")
        out = []
        for k in range(n):
            raw = self.c.db_read(self.db, log["offset"] + (k % log["capacity"]) * log["stride"], log["stride"])
            out.append({f["name"]: struct.unpack_from(">" + S7_TYPES[f["type"]][1], raw, f["offset"])[0]
                        for f in log["fields"]})
        return out

    def valves(self) -> list[int]:
        v = DOC["valves"]
        return list(struct.unpack(f">{v['count']}I", self.c.db_read(self.db, v["offset"], 4 * v["count"])))


def detections(encoder, lead_s: float) -> list[dict]:
    """Gangue (and one coal) lines whose plans fire about `lead_s` after `encoder` (a count, or a
    function giving it, called as late as possible)."""
    probe = {"id": "probe", "class": "gangue", "encoder": 0, "lane": 0, "x_m": 0.0,
             "a_m": 0.1, "b_m": 0.1, "h_m": 0.08}
    lead0 = json.loads(flexsort("plan", "-", stdin=json.dumps(probe) + "\n").stdout)["fire_pulse"]
    encoder = encoder() if callable(encoder) else encoder
    x_m = (lead0 - lead_s * RATE) / CFG.encoder.pulses_per_m
    sizes = [(0.10, 0.12, 0.08), (0.15, 0.09, 0.12), (0.07, 0.08, 0.05), (0.12, 0.12, 0.14)]
    dets = [{"id": f"g{k}", "class": "gangue", "encoder": encoder, "lane": k % LAYOUT.lanes,
             "x_m": x_m - 0.02 * k, "a_m": a, "b_m": b, "h_m": h} for k, (a, b, h) in enumerate(sizes)]
    dets.insert(2, {"id": "c0", "class": "coal", "encoder": encoder, "lane": 1, "x_m": x_m,
                    "a_m": 0.1, "b_m": 0.1, "h_m": 0.1})
    return dets


def test_host_to_s7_to_emulator_fires_each_blow_at_its_planned_pulse():
    with emulator("s7://127.0.0.1:0?db=100") as em:
        bare = BareS7(em["url"])
        # flexsort plan | flexsort plc download --wait, both started before the detections exist
        plan = subprocess.Popen(COMMAND + ["plan", "-"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=ROOT)
        down = subprocess.Popen(COMMAND + ["plc", "download", "--plc", em["url"], "--wait", "-"], stdin=plan.stdout,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        plan.stdout.close()
        dets = detections(lambda: bare.get("encoder"), lead_s=3.0)  # room for the CLI start-ups
        text = "".join(json.dumps(d) + "\n" for d in dets)
        plan.communicate(text.encode(), timeout=30)
        stdout, stderr = down.communicate(timeout=30)
        assert down.returncode == 0, stderr
        records = bare.records()
    plans = [json.loads(line) for line in flexsort("plan", "-", stdin=text).stdout.splitlines()]
    outcomes = [json.loads(line) for line in stdout.splitlines()]
    gangue = [p for p in plans if "fire_pulse" in p]
    assert len(gangue) == 4 and sorted(o["id"] for o in outcomes) == sorted(p["id"] for p in gangue)
    by_id = {o["id"]: o for o in outcomes}
    for p in gangue:
        o = by_id[p["id"]]
        assert o["outcome"] == "fired" and o["flags"] == [] and o["lane"] == p["lane"]
        assert o["port_mask"] == p["port_mask"] and o["fire_pulse"] == p["fire_pulse"]
        assert 0 <= o["on_pulse"] - p["fire_pulse"] < PER_SCAN + 1, "opened at the first scan at its pulse"
        want_us = round(p["blow_s"] * 1e6)
        assert want_us <= o["duration_us"] <= want_us + 1000 * CFG.plc.scan_s * 1e3
    # a bare client, by the layout JSON alone, sees the same in the fire log
    assert sorted((r["seq"], r["fire_pulse"], r["on_pulse"], r["duration_us"]) for r in records) == \
        sorted((o["seq"], o["fire_pulse"], o["on_pulse"], o["duration_us"]) for o in outcomes)
    printed = [json.loads(line) for line in em["stdout"].splitlines()]
    assert sorted(r["seq"] for r in printed) == sorted(o["seq"] for o in outcomes)
    assert "0 refused writes" in em["stderr"]


def test_a_bare_s7_client_sees_a_blow_and_then_nothing_once_its_heartbeat_stops():
    with emulator("s7://127.0.0.1:0?db=100", "--valves") as em:
        bare = BareS7(em["url"])
        enc = bare.get("encoder")
        hb = bare.get("host_heartbeat")
        bare.write_entry(0, seq=0, lane=2, fire_pulse=enc + int(0.2 * RATE), port_mask=0b1001, duration_us=30000)
        bare.write_entry(1, seq=1, lane=3, fire_pulse=enc + int(1.3 * RATE), port_mask=0b0110, duration_us=30000)
        bare.put("write_index", 2)
        seen_open = []
        t_end = time.monotonic() + 0.45
        while time.monotonic() < t_end:  # heartbeat for 0.45 s: the first entry fires in this time
            hb += 1
            bare.put("host_heartbeat", hb)
            seen_open.append(bare.valves())
            time.sleep(0.01)
        after = []
        t_end = time.monotonic() + 1.3  # silence: the watchdog (0.5 s) trips before the second is due
        while time.monotonic() < t_end:
            after.append(bare.valves())
            time.sleep(0.01)
        records = bare.records()
        trips = bare.get("watchdog_trips")
    assert [0, 0, 0b1001, 0] in seen_open
    assert all(v[3] == 0 for v in after) and after[-1] == [0, 0, 0, 0]
    first, second = records
    assert first["flags"] == 0 and 30000 <= first["duration_us"] <= 31000
    assert second["seq"] == 1 and second["flags"] == 0x0014 and second["duration_us"] == 0  # watchdog, not fired
    assert trips == 1
    valve_events = [json.loads(line) for line in em["stdout"].splitlines() if '"valves"' in line]
    assert [(e["lane"], e["on"], e["off"]) for e in valve_events] == [(2, 0b1001, 0), (2, 0, 0b1001)]


def test_the_emulator_refuses_writes_to_plc_owned_bytes():
    with emulator("s7://127.0.0.1:0?db=100") as em:
        bare = BareS7(em["url"])
        try:
            bare.put("read_index", 5)
            raised = False
        except Exception:  # snap7 reports the PLC's refusal
            raised = True
        assert bare.get("read_index") == 0
    assert raised and "refused an S7 write of DB100.DBB26 (4 bytes)" in em["stderr"]


def test_status_and_a_test_blow_on_a_running_emulator():
    with emulator("s7://127.0.0.1:0?db=100") as em:
        proc = flexsort("plc", "status", "--plc", em["url"], "--json")
        blow = flexsort("plc", "blow", "--plc", em["url"], "--lane", "3", "--ports", "0x30", "--duration", "0.04")
        after = json.loads(flexsort("plc", "status", "--plc", em["url"], "--json", "--records", "1").stdout)
    doc = json.loads(proc.stdout)
    assert doc["identity"] == "ok" and doc["plc_scanning"] and doc["status"] == ["running", "tripped"]
    assert abs(doc["encoder_pulses_per_s"] / doc["expected_pulses_per_s"] - 1) < 0.25
    assert blow.returncode == 0, blow.stderr
    rec = json.loads(blow.stdout)
    assert rec["outcome"] == "fired" and rec["lane"] == 3 and rec["port_mask"] == 0x30
    assert 40_000 <= rec["duration_us"] <= 41_000 and 0 <= rec["on_pulse"] - rec["fire_pulse"] < PER_SCAN + 1
    assert after["records"][0]["seq"] == rec["seq"] and after["header"]["executed"] == 1


def _download_and_wait(url: str) -> list:
    with open_transport(url, timeout_s=2.0) as t:
        dl = Downloader(t, LAYOUT, CFG)
        dl.connect()
        enc = dl.codec.get(t.read(0, dl.codec.header_size), "encoder")
        sent = {}
        for k in range(8):
            pulse = enc + int((0.25 + 0.01 * k) * RATE)
            seq = dl.submit(k % LAYOUT.lanes, pulse, 1 << (k * 3), 8000 + 1000 * k, f"m{k}")
            sent[seq] = (pulse, 8000 + 1000 * k)
        dl.publish()
        out = []
        dl.wait_logged(10, lambda rec, ident: out.append((rec, ident)))
    assert len(out) == 8
    for rec, ident in out:
        pulse, dur = sent[rec.seq]
        assert rec.flags == 0 and ident == f"m{rec.seq}" and 0 <= rec.on_pulse - pulse < PER_SCAN + 1
        assert dur <= rec.duration_us <= dur + 1000
    return out


def test_modbus_tcp_emulator():
    with emulator("modbus+tcp://127.0.0.1:0?unit=5&base=256") as em:
        _download_and_wait(em["url"])
    assert em["rc"] == 0 and "0 refused writes" in em["stderr"]


def test_modbus_rtu_emulator_over_a_pty_link():
    with PtyLink() as link:
        with emulator(f"modbus+rtu://{link.a}?baud=115200&unit=9"):
            _download_and_wait(f"modbus+rtu://{link.b}?baud=115200&unit=9")


# --- hardening: every way to write the data block, idle clients, the client limit -----------------
@contextmanager
def soft_plc(listen: str, *sets: str):
    """The soft PLC of `plc emulate` in this process (its real servers on 127.0.0.1), not scanning."""
    from foundation.config import load_config as load
    from host.transport import parse_url
    from plc_logic.soft_plc import SoftPlc

    cfg = load(None, list(sets)) if sets else CFG
    notes: list[str] = []
    plc = SoftPlc(LAYOUT, cfg, parse_url(listen), note=notes.append)
    url = plc.start()
    try:
        yield plc, url, notes
    finally:
        plc.stop()


def test_an_s7_write_of_several_items_is_answered_item_by_item():
    from plc_servers import RawS7

    hb = LAYOUT.field("host_heartbeat").offset
    with soft_plc("s7://127.0.0.1:0?db=100") as (plc, url, notes):
        raw = RawS7(url.port)
        codes = raw.write(100, [(hb, b"\0\0\0\x07"), (0, b"XXXX"), (LAYOUT.ring.offset, b"\1\2\3")])
        raw.close()
        assert codes == [0xFF, 0x03, 0xFF]  # success, access denied, success
        assert plc.codec.get(plc.image, "host_heartbeat") == 7 and plc.image[LAYOUT.ring.offset:][:3] == b"\1\2\3"
        assert plc.codec.identity_problems(plc.image) == []
        assert plc.refused == 1 and "item 2 of 3 of an S7 write of DB100.DBB0 (4 bytes)" in notes[0]


def test_an_s7_block_download_is_refused_and_noted():
    with soft_plc("s7://127.0.0.1:0?db=100") as (plc, url, notes):
        before = bytes(plc.image)
        c = snap7.Client()
        c.connect("127.0.0.1", 0, 1, url.port)
        try:
            c.download(bytearray(b"\xee" * 64), 100)
            raised = False
        except Exception:  # python-snap7 raises its own error class for a refused job
            raised = True
        c.disconnect()
        assert raised and bytes(plc.image) == before
        assert plc.refused >= 1 and any("block download" in n for n in notes)


def test_every_modbus_write_function_passes_the_guard_or_is_refused():
    from pymodbus.client import ModbusTcpClient

    wi = LAYOUT.field("write_index").offset // 2
    with soft_plc("modbus+tcp://127.0.0.1:0?unit=1") as (plc, url, notes):
        c = ModbusTcpClient("127.0.0.1", port=url.port, timeout=2, retries=0)
        assert c.connect()
        calls = {
            5: lambda a: c.write_coil(a, True, device_id=1),
            6: lambda a: c.write_register(a, 7, device_id=1),
            15: lambda a: c.write_coils(a, [True] * 3, device_id=1),
            16: lambda a: c.write_registers(a, [1, 2], device_id=1),
            22: lambda a: c.mask_write_register(address=a, and_mask=0, or_mask=0x00FF, device_id=1),
            23: lambda a: c.readwrite_registers(read_address=a, read_count=2, write_address=a, values=[5, 6],
                                                device_id=1),
        }
        for fc, call in calls.items():
            assert call(0).isError(), fc  # register 0 holds `magic`: PLC-owned
            host = call(wi)
            assert host.isError() == (fc in (5, 15)), fc  # coils never; registers on host bytes
        c.close()
        assert plc.codec.identity_problems(plc.image) == []
        assert plc.refused == 8 and sum("coil" in n for n in notes) == 4
        assert plc.codec.get(plc.image, "write_index") == (5 << 16) | 6  # the FC 23 write, the last


def test_idle_clients_are_closed_and_the_client_limit_is_noted():
    import socket

    from plc_logic.soft_plc import MAX_CLIENTS

    with soft_plc("s7://127.0.0.1:0?db=100", "plc.client_idle_s=0.3") as (plc, url, notes):
        idle = socket.create_connection(("127.0.0.1", url.port))
        idle.settimeout(3.0)
        t0 = time.monotonic()
        assert idle.recv(1) == b""  # closed by the soft PLC
        assert 0.25 <= time.monotonic() - t0 < 3.0 and any("idle for 0.3 s" in n for n in notes)
        idle.close()
    with soft_plc("modbus+tcp://127.0.0.1:0?unit=1") as (plc, url, notes):
        held = [socket.create_connection(("127.0.0.1", url.port)) for _ in range(MAX_CLIENTS)]
        extra = socket.create_connection(("127.0.0.1", url.port))
        extra.settimeout(3.0)
        assert extra.recv(1) == b""
        assert any(f"client limit of {MAX_CLIENTS}" in n for n in notes)
        for s in held + [extra]:
            s.close()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:  # the slots come back once the clients have gone
            with open_transport(str(url)) as t:
                if t.read(0, 4) == b"FSOR":
                    break
