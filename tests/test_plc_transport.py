"""Transports and the download handshake against real servers on 127.0.0.1 holding a passive
data block: python-snap7's Server, pymodbus's TCP server, RTU over a pty link."""
from __future__ import annotations

import json
import struct
import threading
import time

import pytest

from flexsort_cli import assert_user_error, flexsort
from foundation.config import load_config
from host.download import Downloader, DownloadError, RingFullError
from host.transport import TransportError, UrlError, open_transport, parse_url
from plc_logic.codec import Codec
from plc_logic.layout import HOST, PLC, S7_TYPES, Layout
from support.pty_link import PtyLink
from plc_servers import CuttingRelay, modbus_db, plc_image, s7_db

CFG = load_config().with_values({"plc.ring_capacity": 40, "plc.ring_full_timeout_s": 0.3,
                                 "plc.reconnect_timeout_s": 3.0})
LAYOUT = Layout.from_config(CFG)
SETS = ["--set", "plc.ring_capacity=40"]


def plans(n: int, start: int = 0) -> list[tuple]:
    """(lane, fire_pulse, port_mask, duration_us, id): varied, with negative pulses and high bits."""
    return [((k * 7) % LAYOUT.lanes, -2 ** 31 + 977 * k if k % 3 == 0 else 1000 + 331 * k,
             (0x80000001 ^ (k * 0x01010101)) & 0xFFFFFFFF or 1, 5000 + 17 * k, f"p{start + k}")
            for k in range(start, start + n)]


def decode_by_layout_json(image: bytes, doc: dict) -> list[dict]:
    """The published entries, using nothing but `flexsort plc layout --json` and the bytes."""
    fields = {f["name"]: f for f in doc["fields"]}

    def get(f, base=0):
        return struct.unpack_from(">" + S7_TYPES[f["type"]][1], image, base + f["offset"])[0]

    ring = doc["plan_ring"]
    wi = get(fields["write_index"])
    count = min(wi, ring["capacity"])
    out = []
    for index in range(wi - count, wi):
        base = ring["offset"] + (index % ring["capacity"]) * ring["stride"]
        out.append({f["name"]: get(f, base) for f in ring["fields"]})
    return out


def assert_plc_bytes_untouched(image: bytes) -> None:
    want = plc_image(LAYOUT)
    for a, b in LAYOUT.owned_ranges(PLC):
        assert image[a:b] == want[a:b], f"PLC-owned bytes {a}..{b} were written"


def assert_downloaded(image: bytes, sent: list[tuple]) -> None:
    got = decode_by_layout_json(image, LAYOUT.to_json())
    assert [(e["seq"], e["lane"], e["fire_pulse"], e["port_mask"], e["duration_us"]) for e in got] == \
        [(k, lane, pulse, mask, dur) for k, (lane, pulse, mask, dur, _) in enumerate(sent)][-len(got):]
    assert_plc_bytes_untouched(image)


def test_urls_parse_with_defaults_and_errors_name_the_problem():
    u = parse_url("s7://10.0.0.5?db=7")
    assert (u.host, u.port, u.get("rack"), u.get("slot"), u.get("db")) == ("10.0.0.5", 102, 0, 1, 7)
    assert parse_url("s7://h:1102", default_db=42).get("db") == 42
    m = parse_url("modbus+tcp://plc:5020?unit=3&base=4096")
    assert (m.port, m.get("unit"), m.get("base")) == (5020, 3, 4096)
    r = parse_url("modbus+rtu:///dev/ttyUSB0?baud=9600&unit=2&parity=E")
    assert (r.host, r.get("baud"), r.get("parity"), r.get("unit")) == ("/dev/ttyUSB0", 9600, "E", 2)
    assert parse_url("modbus+rtu://dev/ttyS1").host == "/dev/ttyS1" and parse_url("modbus+rtu://COM4").host == "COM4"
    assert parse_url(str(r)) == r
    for bad, word in [("http://x", "scheme"), ("s7://h?dbx=1", "dbx"), ("s7://h?db=0", "db"),
                      ("modbus+tcp://h?unit=x", "unit"), ("modbus+rtu://?baud=9600", "device"),
                      ("s7://h:77777", "port"), ("modbus+rtu:///dev/x?parity=Q", "parity")]:
        with pytest.raises(UrlError, match=word):
            parse_url(bad)


def test_s7_download_chunks_to_the_pdu_publishes_last_and_decodes_by_the_json():
    sent = plans(37)
    with s7_db(LAYOUT) as db:
        dl = Downloader(open_transport(db.url), LAYOUT, CFG)
        dl.connect()
        assert dl.transport.max_write == 445
        dl.run_batch(sent[:3])
        dl.run_batch(sent[3:])
        dl.close()
        assert_downloaded(bytes(db.image), sent)
    wi_off = LAYOUT.field("write_index").offset
    publishes = [k for k, (off, size) in enumerate(db.writes) if off == wi_off]
    assert len(publishes) == 2 and all(db.writes[k][1] == 8 for k in publishes)
    for off, size in db.writes:
        assert size <= 445 and LAYOUT.owner_of(off) == HOST and LAYOUT.owner_of(off + size - 1) == HOST
        if off != wi_off:
            assert (off - LAYOUT.ring.offset) % LAYOUT.ring.stride == 0 and size % LAYOUT.ring.stride == 0
    codec = Codec(LAYOUT)
    for k in publishes:  # when write_index changed, every entry below it was already in place
        snap = db.snapshots[k]
        wi = codec.get(snap, "write_index")
        assert [codec.ring_entry(snap, i).seq for i in range(wi)] == list(range(wi))
    assert db.writes[-1][0] == wi_off


def test_a_full_ring_is_backpressure_then_a_clear_error():
    with s7_db(LAYOUT) as db:
        dl = Downloader(open_transport(db.url), LAYOUT, CFG)
        dl.connect()
        t0 = time.monotonic()
        with pytest.raises(RingFullError, match="ring full.*read_index stuck at 0.*5 plans not published"):
            dl.run_batch(plans(45))
        assert 0.3 <= time.monotonic() - t0 < 2.0
        codec = Codec(LAYOUT)
        assert codec.get(db.image, "write_index") == 40  # nothing overwritten
        assert codec.get(db.image, "host_heartbeat") > 1  # the heartbeat went on while waiting
        assert_downloaded(bytes(db.image), plans(40))
        # the PLC takes 10 entries 0.1 s into the next wait: the rest goes out, nothing lost
        threading.Timer(0.1, lambda: codec.set(db.image, "read_index", 10)).start()
        dl.publish()
        assert codec.get(db.image, "write_index") == 45 and dl.pending == 0
        assert codec.ring_entry(db.image, 44).seq == 44 and codec.ring_entry(db.image, 0).seq == 40
        dl.close()


def test_a_foreign_data_block_is_refused_by_identity():
    with s7_db(LAYOUT, image=bytearray(LAYOUT.size)) as db:
        with pytest.raises(DownloadError, match="magic is 0x0, expected 0x46534f52"):
            Downloader(open_transport(db.url), LAYOUT, CFG).connect()
        other = Layout.from_config(CFG.with_values({"belt.lanes": 3}))
        db.image[:] = plc_image(other)[:LAYOUT.size]
        with pytest.raises(DownloadError, match="lanes is 3, expected 4"):
            Downloader(open_transport(db.url), LAYOUT, CFG).connect()
        assert db.writes == []


def test_modbus_tcp_download_with_a_base_register():
    sent = plans(30)
    with modbus_db(LAYOUT, "modbus+tcp://127.0.0.1:0?unit=7&base=1000") as db:
        with open_transport(db.url) as t:
            dl = Downloader(t, LAYOUT, CFG)
            dl.connect()
            dl.run_batch(sent)
        image = db.read()
    assert_downloaded(image, sent)
    assert db.writes and all(size <= 246 and off % 2 == 0 for off, size in db.writes)
    assert db.writes[-1] == (LAYOUT.field("write_index").offset, 8)


def test_modbus_rtu_over_a_pty_link():
    sent = plans(12)
    with PtyLink() as link:
        with modbus_db(LAYOUT, f"modbus+rtu://{link.a}?baud=115200&unit=2"):
            with open_transport(f"modbus+rtu://{link.b}?baud=115200&unit=2", timeout_s=2.0) as t:
                dl = Downloader(t, LAYOUT, CFG)
                dl.connect()
                dl.run_batch(sent)
                image = t.read(0, LAYOUT.size)
    assert_downloaded(image, sent)


def test_after_a_server_restart_the_rest_is_resent_without_duplicates():
    sent = plans(10)
    with s7_db(LAYOUT) as db:
        image, port = db.image, db.port
        dl = Downloader(open_transport(db.url), LAYOUT, CFG, note=lambda m: None)
        dl.connect()
        dl.run_batch(sent[:5])
    for p in sent[5:]:
        dl.submit(*p)
    restarted: list = []

    def restart() -> None:
        with s7_db(LAYOUT, image=image, port=port) as db2:
            restarted.append(db2)
            done.wait(5)

    done = threading.Event()
    threading.Timer(0.3, lambda: threading.Thread(target=restart, daemon=True).start()).start()
    dl.publish()  # fails, reconnects once the server is back, resends by seq
    done.set()
    assert_downloaded(bytes(image), sent)
    ring_writes = [(off - LAYOUT.ring.offset) // LAYOUT.ring.stride for off, _ in restarted[0].writes
                   if off >= LAYOUT.ring.offset]
    assert ring_writes == [5], "only the unpublished entries are written again"
    dl.close()


def test_a_publish_whose_answer_is_lost_is_not_sent_twice():
    sent = plans(6)
    with s7_db(LAYOUT) as db:
        relay = CuttingRelay(("127.0.0.1", db.port))
        notes: list[str] = []
        dl = Downloader(open_transport(f"s7://127.0.0.1:{relay.port}?db=100"), LAYOUT, CFG, note=notes.append)
        relay.cut_at = 5  # COTP connect, setup, identity read, entries, publish: cut at the publish
        dl.connect()
        dl.run_batch(sent[:3])
        assert relay.cuts == 1 and any("reconnected" in n for n in notes)
        dl.run_batch(sent[3:])
        dl.close()
        relay.close()
        assert_downloaded(bytes(db.image), sent)
        entry_writes = [off for off, _ in db.writes if off >= LAYOUT.ring.offset]
        assert len(entry_writes) == 2  # one write per batch: the first batch was not resent
        assert sorted(dl.inflight) == list(range(6))


def test_an_unreachable_plc_is_one_line_exit_1():
    with s7_db(LAYOUT) as db:
        port = db.port
    proc = flexsort("plc", "download", "--plc", f"s7://127.0.0.1:{port}?db=100", "--set",
                    "plc.reconnect_timeout_s=0.5", stdin="")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "cannot connect" in proc.stderr
    assert_user_error(flexsort("plc", "download", "--plc", "s7://h?rack=9", stdin=""), "rack")
    with pytest.raises(TransportError, match="cannot connect"):
        open_transport(f"modbus+tcp://127.0.0.1:{port}").connect()


def test_blow_usage_errors_say_what_to_type():
    proc = flexsort("plc", "blow", "--plc", "s7://127.0.0.1:1", "--lane", "0", "--ports", "zz")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--ports: 'zz' is not a port mask (e.g. 0x3F" in proc.stderr.strip().splitlines()[-1]
    assert_user_error(flexsort("plc", "blow", "--plc", "s7://127.0.0.1:1", "--lane", "9", "--ports", "0x3"),
                      "--lane 9", "0..3")
    assert_user_error(flexsort("plc", "blow", "--plc", "s7://127.0.0.1:1", "--lane", "0", "--ports", "0"),
                      "--ports")


def test_download_command_skips_coal_and_error_lines_with_notes():
    lines = [json.dumps({"id": "a", "lane": 1, "fire_pulse": 5000, "port_mask": 7, "blow_s": 0.02,
                         "saturated": False}),
             json.dumps({"id": "c", "lane": 0, "class": "coal"}),
             json.dumps({"id": "e", "line": 3, "error": "missing field 'h_m'"}),
             "not json",
             json.dumps({"id": "x", "lane": 9, "fire_pulse": 1, "port_mask": 1, "blow_s": 0.01}),
             json.dumps({"id": "b", "lane": 3, "fire_pulse": -7, "port_mask": 2 ** 32 - 1, "blow_s": 0.0125})]
    with s7_db(LAYOUT) as db:
        proc = flexsort("plc", "download", "--plc", db.url, *SETS, "-", stdin="\n".join(lines) + "\n")
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout == ""
        err = proc.stderr
        assert "line 3: skipped an error line" in err and "line 4: skipped" in err and "line 5: skipped" in err
        assert "lane: 9 is outside" in err and "published 2 plans (seq 0..1)" in err
        assert "skipped 1 coal, 1 error and 2 bad lines" in err
        got = decode_by_layout_json(bytes(db.image), LAYOUT.to_json())
        assert [(e["lane"], e["fire_pulse"], e["port_mask"], e["duration_us"]) for e in got] == [
            (1, 5000, 7, 20000), (3, -7, 2 ** 32 - 1, 12500)]
        assert_plc_bytes_untouched(bytes(db.image))


def test_status_reads_without_writing_and_names_identity_problems():
    with s7_db(LAYOUT) as db:
        proc = flexsort("plc", "status", "--plc", db.url, *SETS, "--json")
        assert proc.returncode == 0, proc.stderr
        doc = json.loads(proc.stdout)
        assert doc["identity"] == "ok" and doc["plc_scanning"] is False and doc["ring_used"] == 0
        Codec(LAYOUT).set(db.image, "lanes", 2)
        proc = flexsort("plc", "status", "--plc", db.url, *SETS)
        assert proc.returncode == 0 and "lanes is 2, expected 4" in proc.stdout and "NOT scanning" in proc.stdout
        assert db.writes == []
