"""The data-block layout: S7 standard-access offsets, ownership, identity, JSON, codec."""
from __future__ import annotations

import json
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexsort_cli import assert_user_error, flexsort
from foundation.errors import ConfigError
from foundation.config import load_config
from plc_logic.codec import Codec, FireRecord, PlanEntry, wrap_i32
from plc_logic.layout import HOST, PLC, S7_TYPES, Layout

CFG = load_config()
LAYOUT = Layout.from_config(CFG)
REQUIRED_HEADER = {"write_index": HOST, "read_index": PLC, "host_heartbeat": HOST, "plc_heartbeat": PLC,
                   "encoder": PLC, "fire_index": PLC, "executed": PLC, "late": PLC, "overflow": PLC,
                   "clamped": PLC, "watchdog_trips": PLC, "magic": PLC, "layout_version": PLC, "layout_hash": PLC,
                   "boot_epoch": PLC, "stale_writes": PLC}


def layout_json() -> dict:
    proc = flexsort("plc", "layout", "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_layout_json_names_types_owners_and_identity():
    doc = layout_json()
    assert doc["byte_order"] == "big" and doc["size"] == LAYOUT.size
    fields = {f["name"]: f for f in doc["fields"]}
    for name, owner in REQUIRED_HEADER.items():
        assert fields[name]["owner"] == owner, name
    assert fields["write_index"]["type"] == "UDINT" and fields["read_index"]["type"] == "UDINT"
    assert fields["encoder"]["type"] == "DINT"
    assert fields["magic"]["value"] == 0x46534F52
    assert fields["layout_hash"]["value"] == doc["layout_hash"] == LAYOUT.layout_hash
    ring = doc["plan_ring"]
    assert ring["capacity"] == CFG.plc.ring_capacity and ring["owner"] == HOST
    types = {f["name"]: f["type"] for f in ring["fields"]}
    assert {k: types[k] for k in ("seq", "lane", "fire_pulse", "port_mask", "duration_us")} == {
        "seq": "UDINT", "lane": "UINT", "fire_pulse": "DINT", "port_mask": "DWORD", "duration_us": "UDINT"}
    log = doc["fire_log"]
    assert {"seq", "lane", "port_mask", "on_pulse", "off_pulse", "flags"} <= {f["name"] for f in log["fields"]}
    assert log["index"] == "fire_index" and log["owner"] == PLC
    assert log["flags"]["late"]["bit"] and log["flags"]["watchdog"]["bit"] and log["flags"]["restart"]["bit"]
    assert fields["boot_epoch"]["type"] == fields["stale_writes"]["type"] == "UDINT" and doc["version"] == 2
    pend = doc["pending_table"]  # the FB's pending table, after the fire log, PLC-owned
    assert pend["capacity"] == CFG.plc.pending_capacity and pend["owner"] == PLC
    assert pend["offset"] >= log["offset"] + log["size"] and pend["offset"] + pend["size"] == doc["size"]
    assert {"state", "seq", "fire_pulse", "port_mask", "duration_us", "on_us"} <= {f["name"] for f in pend["fields"]}


def test_every_byte_has_one_owner_and_fields_follow_s7_standard_offsets():
    doc = layout_json()
    owner = [None] * doc["size"]
    for span in doc["owners"]:
        for b in range(span["offset"], span["offset"] + span["size"]):
            assert owner[b] is None, f"byte {b} owned twice"
            owner[b] = span["owner"]
    assert None not in owner
    spans = [(f["offset"], f["size"], f["type"], f["owner"]) for f in doc["fields"]]
    spans += [(doc["valves"]["offset"] + 4 * k, 4, "DWORD", PLC) for k in range(doc["valves"]["count"])]
    for region in ("plan_ring", "fire_log"):
        r = doc[region]
        assert r["offset"] % 2 == 0 and r["stride"] % 2 == 0, "S7: arrays and structs start even, even size"
        for f in r["fields"]:
            for k in (0, r["capacity"] - 1):
                spans.append((r["offset"] + k * r["stride"] + f["offset"], f["size"], f["type"], r["owner"]))
    for off, size, type_name, who in spans:
        assert size == S7_TYPES[type_name][0]
        assert size == 1 or off % 2 == 0, f"S7 standard access: {type_name} at odd byte {off}"
        assert all(owner[b] == who for b in range(off, off + size)), (off, who)
    header = sorted(spans[:len(doc["fields"])])
    assert all(a[0] + a[1] <= b[0] for a, b in zip(header, header[1:])), "header fields overlap"


def test_the_hash_covers_structure_and_capacities():
    other = Layout.from_config(CFG.with_values({"plc.ring_capacity": CFG.plc.ring_capacity + 1}))
    assert other.layout_hash != LAYOUT.layout_hash
    assert other.ring.offset == LAYOUT.ring.offset and other.fire_log.offset == LAYOUT.fire_log.offset + 20
    lanes = Layout.from_config(CFG.with_values({"belt.lanes": 6}))
    assert lanes.layout_hash != LAYOUT.layout_hash and lanes.ring.offset == LAYOUT.ring.offset + 8
    assert Layout.from_config(CFG).layout_hash == LAYOUT.layout_hash  # deterministic


def test_a_data_block_too_large_is_a_config_error():
    with pytest.raises(ConfigError, match="plc.ring_capacity"):
        CFG.with_values({"plc.ring_capacity": 2048, "plc.fire_log_capacity": 2048})
    assert_user_error(flexsort("plc", "layout", "--set", "plc.ring_capacity=2048", "--set",
                               "plc.fire_log_capacity=2048"), "plc.ring_capacity")
    assert_user_error(flexsort("plc", "layout", "--set", "plc.heartbeat_s=0.4"), "plc.heartbeat_s")


def test_the_table_form_lists_every_field():
    proc = flexsort("plc", "layout")
    assert proc.returncode == 0
    for f in LAYOUT.header:
        assert f" {f.name}" in proc.stdout
    assert "pending_table[0.." in proc.stdout


entries = st.builds(PlanEntry, st.integers(0, 2 ** 32 - 1), st.integers(0, 65535),
                    st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 32 - 1))


@settings(max_examples=60, deadline=None)
@given(entries, st.integers(0, 2 ** 33))
def test_codec_puts_an_entry_where_the_json_says(entry, index):
    """Decoding by the layout JSON alone (offsets, types, big-endian) gives back the entry."""
    c = Codec(LAYOUT)
    image = bytearray(LAYOUT.size)
    off = LAYOUT.ring_offset(index)
    image[off:off + LAYOUT.ring.stride] = c.encode_entry(entry)
    ring = LAYOUT.to_json()["plan_ring"]
    base = ring["offset"] + (index % ring["capacity"]) * ring["stride"]
    got = {f["name"]: struct.unpack_from(">" + S7_TYPES[f["type"]][1], image, base + f["offset"])[0]
           for f in ring["fields"]}
    assert got["seq"] == entry.seq and got["lane"] == entry.lane and got["fire_pulse"] == entry.fire_pulse
    assert got["port_mask"] == entry.port_mask and got["duration_us"] == entry.duration_us
    assert c.ring_entry(image, index) == entry
    assert not any(image[:LAYOUT.ring.offset]) and not any(image[LAYOUT.ring.end:])


@settings(max_examples=40, deadline=None)
@given(st.tuples(st.integers(0, 2 ** 32 - 1), st.integers(0, 65535), st.integers(0, 65535),
                 st.integers(0, 2 ** 32 - 1), *[st.integers(-2 ** 31, 2 ** 31 - 1)] * 3, st.integers(0, 2 ** 32 - 1)),
       st.integers(0, 2 ** 32 - 1))
def test_codec_fire_records_round_trip(fields, index):
    c = Codec(LAYOUT)
    image = bytearray(LAYOUT.size)
    rec = FireRecord(*fields)
    c.write_record(image, index, rec)
    assert c.fire_record(image, index) == rec
    assert c.encode_record(rec) == bytes(image[LAYOUT.fire_offset(index):LAYOUT.fire_offset(index) + 28])


def test_identity_check_names_what_differs():
    c = Codec(LAYOUT)
    image = c.new_image()
    assert c.identity_problems(image) == []
    c.set(image, "lanes", 5)
    c.set(image, "magic", 0)
    problems = c.identity_problems(image)
    assert any("lanes is 5, expected 4" in p for p in problems) and any("magic is 0x0" in p for p in problems)


def test_wrap_i32():
    assert wrap_i32(2 ** 31) == -2 ** 31 and wrap_i32(-2 ** 31 - 1) == 2 ** 31 - 1 and wrap_i32(5) == 5
